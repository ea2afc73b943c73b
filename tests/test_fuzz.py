"""Fuzzing the FMI interface of every FMU of the project with hypothesis.

A rule-based state machine drives one FMU through random sequences of FMI
calls: setup/enter/exit initialization, doStep, get/set of every type,
terminate, reset, get/set/free/(de)serialize FMU state, with NaN, Inf, huge
and tiny values, bad parameter values, zero, negative and huge step sizes,
and calls out of order. It keeps a model of what the FMU must do:

* no call ever returns fmi2Fatal, and the host process never crashes (the
  machine runs in a child process, so a crash fails the test instead of
  killing pytest);
* every illegal call returns fmi2Error, logs an error message, and is not
  applied (the values read back are the ones set before);
* a legal call returns fmi2OK, except after inputs or parameters that may
  make the model diverge, where fmi2Error is allowed if a message says why;
* after fmi2Reset the FMU runs a normal simulation again, bit-identical to a
  fresh instance's.

The machine runs on every FMU of the project, on a robot's plant FMU (the UR5's,
six joints, Pinocchio), and, in a machine of FMI 3.0 calls (life cycle, doStep,
get/set of Float64 values, FMU state), on the FMI 3.0 FMUs. Each run draws a new
seed and prints it (``fuzz seed: N``); ``FLEXCOSIM_FUZZ_SEED=N pytest
tests/test_fuzz.py`` replays that run's examples.
"""
from __future__ import annotations

import json
import math
import os
import random
import struct
from ctypes import byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p, create_string_buffer

import pytest

from childproc import run_body
from cosim.fmi.specs import FMUS, adapter_class

#: The seed of this session's examples: FLEXCOSIM_FUZZ_SEED, or a new one each session.
SEED_VARIABLE = "FLEXCOSIM_FUZZ_SEED"

OK, WARNING, ERROR, FATAL = 0, 1, 3, 4
NAN, INF = float("nan"), float("inf")

#: Examples per FMU and steps per example: >= 1000 FMI calls per FMU, in seconds.
EXAMPLES = 60
STEPS_PER_EXAMPLE = 60
#: FMI calls each FMU must have taken in one test run.
MIN_CALLS = 1000

REALS = (0.0, -0.0, 0.5, -1.5, 3.0, 1e6, -1e6, 1e300, -1e300, 5e-324, NAN, INF, -INF)
INTEGERS = (0, 1, -1, 2, 7, 2 ** 31 - 1, -2 ** 31)
STEP_SIZES = (1e-3, 1e-3, 2e-3, 0.05, 0.0, -0.0, -1e-3, NAN, INF, -INF, 1e6, 1e300, 5e-324)
#: Magnitudes beyond which a legal input may make the model diverge.
SANE = 1e3

def fuzz_seed() -> int:
    """The seed of this run's examples: ``FLEXCOSIM_FUZZ_SEED`` if set, else a fresh one."""
    given = os.environ.get(SEED_VARIABLE)
    if given is not None:
        try:
            return int(given)
        except ValueError:
            raise ValueError(f"{SEED_VARIABLE}={given!r} is not an integer") from None
    return random.SystemRandom().randrange(2 ** 32)


SEED = fuzz_seed()


def in_child(body: str, *args, timeout=300):
    """Run ``body(*args)`` of this module in a new interpreter; return its last stdout line as JSON."""
    return json.loads(run_body(__file__, body, *args, timeout=timeout).strip().splitlines()[-1])


def _bits(x) -> bytes:
    return struct.pack("<d", float(x))


# ----------------------------------------------------------- child side
class Harness:
    """One loaded FMU binary whose instances the machine creates and frees.

    Calls go to the raw C functions (fmpy's wrappers raise on errors and hide
    the status); every status is counted.
    """

    def __init__(self, fmu_path: str):
        from fmpy import calloc, extract, free
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        from cosim.tools.check import read_info

        self.info = read_info(fmu_path)
        self.unzipdir = extract(fmu_path)
        self.messages = []

        def on_log(env, instance, status, category, message):
            self.messages.append((status, message.decode("utf-8", "replace") if message else ""))

        # One logger for the whole child: fmpy's proxy keeps a raw pointer to it.
        self._logger = fmi2CallbackLoggerTYPE(on_log)
        cb = fmi2CallbackFunctions()
        cb.logger = self._logger
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = None
        addLoggerProxy(byref(cb))
        self.callbacks = cb
        self.slave = FMU2Slave(guid=self.info.guid, unzipDirectory=self.unzipdir,
                               modelIdentifier=self.info.model_identifier, instanceName="fuzz")
        self.f = self.slave._functions
        self.calls = 0
        self.statuses = {}

    def instantiate(self):
        self.slave.instantiate(callbacks=self.callbacks, loggingOn=False)
        self.calls += 1
        return self.slave.component

    def free(self, c):
        self.f["fmi2FreeInstance"](c)
        self.calls += 1

    def start(self, c, last="fmi2ExitInitializationMode"):
        """setupExperiment at t = 0, enterInitializationMode, then ``last``; each must return OK."""
        for call in (("fmi2SetupExperiment", c, 0, c_double(0.0), c_double(0.0), 0, c_double(0.0)),
                     ("fmi2EnterInitializationMode", c), (last, c)):
            status, msgs = self.call(*call)
            assert status == OK, f"{call[0]} returned {status}: {msgs}"

    def call(self, name, *args):
        """Call ``name``; return (status, messages logged during the call)."""
        seen = len(self.messages)
        status = self.f[name](*args)
        self.calls += 1
        key = f"{name}:{status}"
        self.statuses[key] = self.statuses.get(key, 0) + 1
        return status, self.messages[seen:]


def _vr_array(vrs):
    return (c_uint * len(vrs))(*vrs)


#: The FMU-state functions of FMI 2.0 (their names differ from FMI 3.0's in case only).
FMI2_STATE_CALLS = {"get": "fmi2GetFMUstate", "set": "fmi2SetFMUstate", "free": "fmi2FreeFMUstate",
                    "size": "fmi2SerializedFMUstateSize", "serialize": "fmi2SerializeFMUstate",
                    "deserialize": "fmi2DeSerializeFMUstate"}


def state_rules(harness, calls, buffer):
    """A state machine of the FMU-state rules, for a machine to extend (built in the child).

    ``calls`` names the C functions (:data:`FMI2_STATE_CALLS` or FMI 3.0's; ``"null state": False``
    leaves out setting a NULL state), ``buffer(n)`` or
    ``buffer(data, n)`` makes the byte buffer they take. The extending machine has ``c`` (its
    instance), ``states`` (``(handle, snapshot)``, snapshot None for a state made from garbage),
    ``expect``, ``snapshot()`` and ``restore(snapshot)``.
    """
    from hypothesis import strategies as st
    from hypothesis.stateful import RuleBasedStateMachine, precondition, rule

    class StateRules(RuleBasedStateMachine):
        @rule()
        def get_state(self):
            handle = c_void_p()
            status, msgs = harness.call(calls["get"], self.c, byref(handle))
            if self.expect(f"{calls['get']} in {self.mode}", status, msgs, True):
                self.states.append((handle, self.snapshot()))

        @precondition(lambda self: self.states)
        @rule(i=st.integers(0, 10))
        def set_state(self, i):
            handle, snap = self.states[i % len(self.states)]
            status, msgs = harness.call(calls["set"], self.c, handle)
            # A state deserialized from garbage must be refused here.
            if self.expect(f"{calls['set']} in {self.mode}", status, msgs, snap is not None) and snap is not None:
                self.restore(snap)

        if calls.get("null state", True):
            @rule()
            def set_null_state(self):
                status, msgs = harness.call(calls["set"], self.c, c_void_p())
                self.expect(f"{calls['set']}(NULL)", status, msgs, False)

        @precondition(lambda self: self.states)
        @rule(i=st.integers(0, 10))
        def free_state(self, i):
            handle, _ = self.states.pop(i % len(self.states))
            status, msgs = harness.call(calls["free"], self.c, byref(handle))
            self.expect(calls["free"], status, msgs, True)

        @precondition(lambda self: self.states)
        @rule(i=st.integers(0, 10))
        def serialize_round_trip(self, i):
            handle, snap = self.states[i % len(self.states)]
            size = c_size_t()
            status, msgs = harness.call(calls["size"], self.c, handle, byref(size))
            if not self.expect(calls["size"], status, msgs, snap is not None or None):
                return
            data = buffer(size.value)
            status, msgs = harness.call(calls["serialize"], self.c, handle, data, size)
            if not self.expect(calls["serialize"], status, msgs, snap is not None or None):
                return
            copy = c_void_p()
            status, msgs = harness.call(calls["deserialize"], self.c, data, size, byref(copy))
            if self.expect(calls["deserialize"], status, msgs, snap is not None or None):
                self.states.append((copy, snap))

        @rule(data=st.binary(min_size=0, max_size=40))
        def deserialize_garbage(self, data):
            buf = buffer(data, len(data)) if data else buffer(1)
            handle = c_void_p()
            status, msgs = harness.call(calls["deserialize"], self.c, buf, c_size_t(len(data)), byref(handle))
            # Bytes that are not a state may be refused now or when set (snapshot None).
            if self.expect(f"{calls['deserialize']}(garbage)", status, msgs, None) and handle.value:
                self.states.append((handle, None))

    return StateRules


def make_machine(harness: Harness, max_step: float, reference_rows):
    """The hypothesis state machine for one FMU (built in the child)."""
    from hypothesis import strategies as st
    from hypothesis.stateful import invariant, rule

    info = harness.info
    variables = info.variables
    by_vr = {v.vr: v for v in variables}
    inputs = [v for v in variables if v.causality == "input"]
    invalid_vrs = [max(by_vr) + 7, 2 ** 31]
    vr_choices = [v.vr for v in variables] + [v.vr for v in inputs] * 2 + invalid_vrs

    def admissible(var, value) -> bool:
        if var.type == "Real" and not math.isfinite(value):
            return False
        if var.min is not None and value < var.min:
            return False
        if var.max is not None and value > var.max:
            return False
        # The adapter's strict minimum is declared as min and checked as ">" (masses, stiffness).
        return True

    class FmiMachine(state_rules(harness, FMI2_STATE_CALLS, create_string_buffer)):
        def __init__(self):
            super().__init__()
            self.c = harness.instantiate()
            assert self.c, "fmi2Instantiate returned NULL"
            self.mode = "instantiated"
            self.t = 0.0
            self.risky = False
            self.values = {v.vr: v.start for v in variables if v.causality in ("input", "parameter")}
            self.states = []   # (handle, snapshot) of saved FMU states

        # ---------------------------------------------------- expectations
        def expect(self, what, status, messages, legal):
            assert status != FATAL, f"{what} returned fmi2Fatal: {messages}"
            assert status in (OK, WARNING, ERROR), f"{what} returned status {status}"
            errors = [m for s, m in messages if s >= ERROR]
            if status == ERROR:
                assert errors, f"{what} returned fmi2Error without logging why"
            if legal is False:
                assert status == ERROR, f"{what} is illegal but returned {status}: {messages}"
            elif legal is True and not self.risky:
                assert status in (OK, WARNING), f"{what} is legal but returned {status}: {errors}"
            return status in (OK, WARNING)

        def snapshot(self):
            return (self.mode, self.t, self.risky, dict(self.values))

        # ------------------------------------------------------ life cycle
        @rule(start=st.sampled_from((0.0, 0.0, 1.5, -2.0, 1e300, NAN, INF)))
        def setup_experiment(self, start):
            status, msgs = harness.call("fmi2SetupExperiment", self.c, 0, c_double(0.0), c_double(start),
                                        0, c_double(0.0))
            legal = self.mode == "instantiated" and math.isfinite(start)
            if self.expect(f"fmi2SetupExperiment({start!r}) in {self.mode}", status, msgs, legal):
                self.t = start
                self.risky |= abs(start) > SANE

        @rule()
        def initialize(self):
            """setup, enter and exit initialization in a row, so runs reach step mode often."""
            self.setup_experiment(0.0)
            self.enter_initialization_mode()
            self.exit_initialization_mode()

        @rule()
        def enter_initialization_mode(self):
            status, msgs = harness.call("fmi2EnterInitializationMode", self.c)
            if self.expect(f"fmi2EnterInitializationMode in {self.mode}", status, msgs,
                           self.mode == "instantiated"):
                self.mode = "init"

        @rule()
        def exit_initialization_mode(self):
            status, msgs = harness.call("fmi2ExitInitializationMode", self.c)
            if self.expect(f"fmi2ExitInitializationMode in {self.mode}", status, msgs, self.mode == "init"):
                self.mode = "step"

        @rule(h=st.sampled_from(STEP_SIZES))
        def step_now(self, h):
            """doStep from the FMU's own time with any step size."""
            self.do_step("now", h)

        @rule(when=st.sampled_from(("ahead", "behind", "nan")), h=st.sampled_from(STEP_SIZES))
        def step_elsewhere(self, when, h):
            """doStep from a communication point that is not the FMU's time."""
            self.do_step(when, h)

        def do_step(self, when, h):
            t = {"now": self.t, "ahead": self.t + 1.0, "behind": self.t - 0.5, "nan": NAN}[when]
            status, msgs = harness.call("fmi2DoStep", self.c, c_double(t), c_double(h), 1)
            legal = (self.mode == "step" and when == "now" and math.isfinite(h) and 0.0 < h <= max_step)
            if self.expect(f"fmi2DoStep({t!r}, {h!r}) in {self.mode} at t = {self.t!r}", status, msgs, legal):
                self.t = t + h

        @rule()
        def sane_step(self):
            """A normal communication step: sane inputs, then doStep (keeps runs going)."""
            if self.mode != "step":
                return
            vrs = [v.vr for v in inputs if v.type == "Real"]
            vals = [0.3 * math.sin(self.t + i) for i in range(len(vrs))]
            if vrs:
                status, msgs = harness.call("fmi2SetReal", self.c, _vr_array(vrs), len(vrs),
                                            (c_double * len(vrs))(*vals))
                if self.expect("fmi2SetReal(sane inputs)", status, msgs, True):
                    self.values.update(zip(vrs, vals))
            self.do_step("now", 1e-3)

        @rule()
        def terminate(self):
            status, msgs = harness.call("fmi2Terminate", self.c)
            # Tolerated: the adapter also terminates from initialization mode.
            legal = True if self.mode == "step" else (None if self.mode == "init" else False)
            if self.expect(f"fmi2Terminate in {self.mode}", status, msgs, legal):
                self.mode = "terminated"

        @rule()
        def reset(self):
            status, msgs = harness.call("fmi2Reset", self.c)
            assert status == OK, f"fmi2Reset in {self.mode} returned {status}: {msgs}"
            self.mode, self.t, self.risky = "instantiated", 0.0, False
            self.values = {v.vr: v.start for v in variables if v.causality in ("input", "parameter")}

        # ------------------------------------------------------ variables
        @rule(kind=st.sampled_from(("Real", "Integer", "Boolean", "String")),
              picks=st.lists(st.tuples(st.sampled_from(vr_choices), st.integers(0, 100)), min_size=1,
                             max_size=3))
        def set_values(self, kind, picks):
            vrs, vals, legal, risky = [], [], True, False
            for vr, i in picks:
                if kind == "Real":
                    value = REALS[i % len(REALS)]
                elif kind == "Integer":
                    value = INTEGERS[i % len(INTEGERS)]
                elif kind == "Boolean":
                    value = bool(i % 2)
                else:
                    value = ("", "x", "%s%n")[i % 3]
                var = by_vr.get(vr)
                vrs.append(vr)
                vals.append(value)
                if var is None or var.type != kind or var.causality not in ("input", "parameter"):
                    legal = False
                elif self.mode not in ("instantiated", "init", "step"):
                    legal = False
                elif var.causality == "parameter" and var.variability == "fixed" and self.mode == "step":
                    legal = False
                elif kind in ("Real", "Integer") and not admissible(var, value):
                    legal = False
                elif kind == "Real" and var.min is not None and value == var.min and self._strict(var):
                    legal = False
                else:
                    risky |= var.causality == "parameter" or (kind in ("Real", "Integer") and abs(value) > SANE)
            n = len(vrs)
            if kind == "Real":
                arr = (c_double * n)(*vals)
            elif kind in ("Integer", "Boolean"):
                arr = (c_int * n)(*[int(v) for v in vals])
            else:
                arr = (c_char_p * n)(*[v.encode() for v in vals])
            # A legal set of a tunable parameter while stepping may be refused by the model.
            may = legal and any(by_vr[vr].causality == "parameter" for vr in vrs) and self.mode == "step"
            status, msgs = harness.call(f"fmi2Set{kind}", self.c, _vr_array(vrs), n, arr)
            if self.expect(f"fmi2Set{kind}({vrs}, {vals}) in {self.mode}", status, msgs,
                           None if may else legal):
                # Tracked before risk: a value is applied even if later calls may fail on it.
                for vr, value in zip(vrs, vals):
                    self.values[vr] = float(value) if kind == "Real" else (bool(value) if kind == "Boolean"
                                                                           else value)
                self.risky |= risky

        def _strict(self, var):
            # Variables with a strict minimum are those the adapter declares strict_min.
            return var.name in harness.strict

        @rule(kind=st.sampled_from(("Real", "Integer", "Boolean", "String")),
              vrs=st.lists(st.sampled_from(vr_choices), min_size=1, max_size=4))
        def get_values(self, kind, vrs):
            n = len(vrs)
            buf = {"Real": c_double, "Integer": c_int, "Boolean": c_int, "String": c_char_p}[kind] * n
            out = buf()
            status, msgs = harness.call(f"fmi2Get{kind}", self.c, _vr_array(vrs), n, out)
            legal = all(vr in by_vr and by_vr[vr].type == kind for vr in vrs)
            if self.expect(f"fmi2Get{kind}({vrs}) in {self.mode}", status, msgs, legal):
                for vr, got in zip(vrs, out):
                    if vr in self.values and kind != "String":
                        want = self.values[vr]
                        if kind == "Real":
                            assert _bits(got) == _bits(want), f"{by_vr[vr].name} reads {got!r}, set {want!r}"
                        else:
                            assert int(got) == int(want), f"{by_vr[vr].name} reads {got!r}, set {want!r}"

        # ------------------------------------------------------- FMU state
        def restore(self, snap):
            self.mode, self.t, self.risky, values = snap
            self.values = dict(values)

        @invariant()
        def never_fatal(self):
            assert not any(k.endswith(":4") for k in harness.statuses), harness.statuses

        # -------------------------------------------------------- teardown
        def teardown(self):
            # fmi2Reset, then a normal simulation equal to a fresh instance's.
            status, msgs = harness.call("fmi2Reset", self.c)
            assert status == OK, f"fmi2Reset returned {status}: {msgs}"
            rows = normal_run(harness, self.c)
            assert rows == reference_rows, "the run after fmi2Reset differs from a fresh instance's"
            for handle, _ in self.states:
                harness.call("fmi2FreeFMUstate", self.c, byref(handle))
            harness.free(self.c)

    return FmiMachine


def normal_run(harness: Harness, c, steps=10):
    """setup, initialise, ``steps`` steps with sane inputs; the outputs as bit patterns per step."""
    info = harness.info
    reals_in = [v.vr for v in info.variables if v.causality == "input" and v.type == "Real"]
    outs = [v.vr for v in info.variables if v.causality == "output" and v.type == "Real"]
    harness.start(c)
    rows = []
    for k in range(steps):
        if reals_in:
            vals = [0.2 * math.cos(0.1 * k + i) for i in range(len(reals_in))]
            status, msgs = harness.call("fmi2SetReal", c, _vr_array(reals_in), len(reals_in),
                                        (c_double * len(reals_in))(*vals))
            assert status == OK, msgs
        out = (c_double * len(outs))()
        status, msgs = harness.call("fmi2GetReal", c, _vr_array(outs), len(outs), out)
        assert status == OK, msgs
        rows.append(b"".join(_bits(x) for x in out))
        status, msgs = harness.call("fmi2DoStep", c, c_double(k * 1e-3), c_double(1e-3), 1)
        assert status == OK, f"doStep {k} of a normal run returned {status}: {msgs}"
    return rows


def _run_machine(machine, examples: int, steps: int, seed: int) -> None:
    """Run the state machine ``machine`` for ``examples`` examples drawn from ``seed``."""
    from hypothesis import HealthCheck, settings
    from hypothesis import seed as start_from
    from hypothesis.stateful import get_state_machine_test

    test = get_state_machine_test(machine, settings=settings(
        max_examples=examples, stateful_step_count=steps, deadline=None, database=None,
        suppress_health_check=list(HealthCheck), print_blob=False))
    start_from(seed)(test)()


def _fuzz(fmu_path: str, max_step: float, strict: list, examples: int, steps: int, seed: int):
    """Child body: run the FMI 2.0 state machine; print the call statistics as JSON.

    ``max_step`` is the FMU's largest communication step, ``strict`` the names of its variables
    with a strict minimum (from its adapter class, which the parent imports).
    """
    harness = Harness(fmu_path)
    harness.strict = set(strict)
    c = harness.instantiate()
    reference_rows = normal_run(harness, c)
    harness.free(c)
    _run_machine(make_machine(harness, max_step, reference_rows), examples, steps, seed)
    print(json.dumps({"calls": harness.calls, "statuses": harness.statuses}))


def _adapter_facts(spec):
    """``(largest step, names of the strict-minimum variables)`` of ``spec``'s adapter class."""
    adapter = adapter_class(spec)
    return (getattr(adapter, "MAX_STEP_SIZE", math.inf),
            [v.name for v in getattr(adapter, "VARIABLES", ()) if getattr(v, "strict_min", False)])


def _check_stats(name: str, stats) -> None:
    by_status = {}
    for key, n in stats["statuses"].items():
        status = int(key.rsplit(":", 1)[1])
        by_status[status] = by_status.get(status, 0) + n
    print(f"{name}: {stats['calls']} FMI calls (fuzz seed: {SEED}; {SEED_VARIABLE}={SEED} replays them); "
          f"by status {dict(sorted(by_status.items()))}")
    print("  " + ", ".join(f"{k} x{n}" for k, n in sorted(stats["statuses"].items())))
    assert stats["calls"] >= MIN_CALLS
    assert FATAL not in by_status
    # Both outcomes were exercised: legal calls and rejected ones.
    assert by_status.get(OK, 0) > 100 and by_status.get(ERROR, 0) > 50


def test_fuzz_seed_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv(SEED_VARIABLE, "1234")
    assert fuzz_seed() == 1234
    monkeypatch.setenv(SEED_VARIABLE, "abc")
    with pytest.raises(ValueError, match="FLEXCOSIM_FUZZ_SEED='abc'"):
        fuzz_seed()


@pytest.mark.parametrize("spec", FMUS, ids=[s.model_identifier for s in FMUS])
def test_fuzz_fmi_interface(spec, fmu_dir):
    fmu = fmu_dir / f"{spec.model_identifier}.fmu"
    assert fmu.exists(), f"{fmu.name} was not built"
    max_step, strict = _adapter_facts(spec)
    print(f"fuzz seed: {SEED}")   # before the child runs: a crash must still say how to replay it
    stats = in_child("_fuzz", str(fmu), max_step, strict, EXAMPLES, STEPS_PER_EXAMPLE, SEED)
    _check_stats(spec.model_identifier, stats)


@pytest.fixture(scope="module")
def ur5_fmu(tmp_path_factory):
    """The UR5's plant FMU (FMI 2.0), its spec."""
    from cosim.fmi.export import build_all
    from cosim.fmi.specs import robot_fmus
    from cosim.robots import robot_spec, urdf_path

    spec, text = robot_spec("ur5")
    plant = robot_fmus(spec, text, str(urdf_path("ur5")))[0]
    (path,) = build_all(tmp_path_factory.mktemp("ur5_fuzz"), specs=[plant])
    return path, plant


def test_fuzz_a_robots_plant_fmu(ur5_fmu):
    path, spec = ur5_fmu
    max_step, strict = _adapter_facts(spec)
    print(f"fuzz seed: {SEED}")
    stats = in_child("_fuzz", str(path), max_step, strict, EXAMPLES, STEPS_PER_EXAMPLE, SEED)
    _check_stats(f"ur5 {spec.model_identifier}", stats)


# ------------------------------------------- regressions the fuzzer found
def _body_huge_step_is_refused_quickly(fmu_path: str):
    harness = Harness(fmu_path)
    c = harness.instantiate()
    harness.start(c)
    for h in (1e3, 1e6, 1e300):
        # refused before any integration (an accepted 1e300 would never return: the child's
        # timeout catches that); no wall-clock bound, the machines are shared
        status, msgs = harness.call("fmi2DoStep", c, c_double(0.0), c_double(h), 1)
        assert status == ERROR and any("communicationStepSize" in m for _, m in msgs), (h, status, msgs)
    # ... and the instance steps normally afterwards.
    assert harness.call("fmi2DoStep", c, c_double(0.0), c_double(1e-3), 1)[0] == OK
    harness.free(c)
    print(json.dumps({"ok": True}))


def _body_state_after_terminate_in_initialization_mode(fmu_path: str):
    harness = Harness(fmu_path)
    c = harness.instantiate()
    harness.start(c, last="fmi2Terminate")
    # The model was never built: the state must still be taken, serialized and restored.
    handle = c_void_p()
    status, msgs = harness.call("fmi2GetFMUstate", c, byref(handle))
    assert status == OK, msgs
    size = c_size_t()
    assert harness.call("fmi2SerializedFMUstateSize", c, handle, byref(size))[0] == OK
    data = create_string_buffer(size.value)
    assert harness.call("fmi2SerializeFMUstate", c, handle, data, size)[0] == OK
    copy = c_void_p()
    assert harness.call("fmi2DeSerializeFMUstate", c, data, size, byref(copy))[0] == OK
    status, msgs = harness.call("fmi2SetFMUstate", c, copy)
    assert status == OK, msgs
    for h in (handle, copy):
        harness.call("fmi2FreeFMUstate", c, byref(h))
    assert harness.call("fmi2Reset", c)[0] == OK
    normal_run(harness, c)
    harness.free(c)
    print(json.dumps({"ok": True}))


@pytest.mark.parametrize("spec", FMUS, ids=[s.model_identifier for s in FMUS])
def test_huge_step_size_is_refused_quickly(spec, fmu_dir):
    """A step of 1e6 s took the plant ~4e9 RK4 sub-steps (1e300: forever) instead of an fmi2Error."""
    fmu = fmu_dir / f"{spec.model_identifier}.fmu"
    assert fmu.exists(), f"{fmu.name} was not built"
    in_child("_body_huge_step_is_refused_quickly", str(fmu), timeout=120)


@pytest.mark.parametrize("spec", FMUS, ids=[s.model_identifier for s in FMUS])
def test_fmu_state_after_terminate_in_initialization_mode(spec, fmu_dir):
    """fmi2GetFMUstate after enter-initialization + terminate failed: the model did not exist yet."""
    fmu = fmu_dir / f"{spec.model_identifier}.fmu"
    assert fmu.exists(), f"{fmu.name} was not built"
    in_child("_body_state_after_terminate_in_initialization_mode", str(fmu), timeout=120)
