"""Fuzzing the FMI 3.0 interface of every FMI 3.0 FMU of the project with hypothesis.

The FMI 3.0 counterpart of tests/test_fuzz.py, on the calls an FMI 3.0 host makes: enter/exit
initialization mode, doStep from any point with any step size, get/set of Float64 values (array
variables whole, with NaN, Inf and huge values, unknown value references, the independent variable
``time``, value counts that do not match the references), terminate, reset, get/set (a NULL state
included)/free and (de)serialize of the FMU state. The model it keeps is that of
tests/test_fuzz.py: never fmi3Fatal; an illegal call returns fmi3Error with a message and changes
nothing read back; a legal one returns fmi3OK unless an input made the model risky; after
fmi3Reset a normal run equals a fresh instance's, bit for bit. Besides: a value count that is not
the references' is fmi3Error with a message naming it, whatever else the call is; a get of ``time``
alone is fmi3OK and reads the FMU's time. Seeded as there (``FLEXCOSIM_FUZZ_SEED``, printed).
"""
from __future__ import annotations

import json
import math
from ctypes import byref, c_bool, c_double, c_size_t, c_ubyte, c_uint32

import pytest

from childproc import run_body
from test_fuzz import (ERROR, EXAMPLES, FATAL, INF, NAN, OK, REALS, SANE, SEED, STEP_SIZES, STEPS_PER_EXAMPLE,
                       WARNING, _bits, _check_stats, _run_machine, state_rules)
from cosim.fmi.specs import FMUS, adapter_class


def in_child(body: str, *args, timeout=300):
    """Run ``body(*args)`` of this module in a new interpreter; return its last stdout line as JSON."""
    return json.loads(run_body(__file__, body, *args, timeout=timeout).strip().splitlines()[-1])

# ----------------------------------------------------------- child side
class Harness3:
    """One loaded FMI 3.0 binary whose instances the machine creates and frees (raw C calls)."""

    def __init__(self, fmu_path: str):
        import os

        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave, fmi3IntermediateUpdateCallback, fmi3LogMessageCallback

        self.unzipdir = extract(fmu_path)
        self.md = read_model_description(self.unzipdir)
        self.messages = []

        def on_log(env, status, category, message):
            self.messages.append((status, message.decode("utf-8", "replace") if message else ""))

        self._logger = fmi3LogMessageCallback(on_log)
        self._no_update = fmi3IntermediateUpdateCallback()   # NULL: no intermediate update
        self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="fuzz3")
        self.f = self.slave._functions
        self.resources = (os.path.join(self.unzipdir, "resources") + os.sep).encode()
        self.calls = 0
        self.statuses = {}
        self.sizes = {v.valueReference: _size(self.md, v) for v in self.md.modelVariables}
        self.floats = {v.valueReference: v for v in self.md.modelVariables if v.type == "Float64"}
        self.time_vrs = {v.valueReference for v in self.md.modelVariables if v.causality == "independent"}
        # how often the calls that once went wrong were made: the parent asserts each was tried
        self.tried = {"count mismatch": 0, "time": 0, "null state": 0}

    def instantiate(self):
        inst = self.f["fmi3InstantiateCoSimulation"](
            b"fuzz3", self.md.guid.encode(), self.resources, c_bool(False), c_bool(False), c_bool(False),
            c_bool(False), None, c_size_t(0), None, self._logger, self._no_update)
        self.calls += 1
        return inst

    def free(self, inst):
        self.f["fmi3FreeInstance"](inst)
        self.calls += 1

    def call(self, name, *args):
        """Call ``name``; return (status, messages logged during the call)."""
        seen = len(self.messages)
        status = self.f[name](*args)
        self.calls += 1
        if name == "fmi3SetFMUState" and not args[1]:
            self.tried["null state"] += 1
        key = f"{name}:{status}"
        self.statuses[key] = self.statuses.get(key, 0) + 1
        return status, self.messages[seen:]

    def start(self, inst):
        for call in (("fmi3EnterInitializationMode", inst, c_bool(False), c_double(0.0), c_double(0.0),
                      c_bool(False), c_double(0.0)), ("fmi3ExitInitializationMode", inst)):
            status, msgs = self.call(*call)
            assert status == OK, f"{call[0]} returned {status}: {msgs}"

    def step(self, inst, t, h):
        flags = [c_bool(), c_bool(), c_bool()]
        last = c_double()
        return self.call("fmi3DoStep", inst, c_double(t), c_double(h), c_bool(True), byref(flags[0]),
                         byref(flags[1]), byref(flags[2]), byref(last))

    def set_floats(self, inst, vrs, values):
        return self.call("fmi3SetFloat64", inst, (c_uint32 * len(vrs))(*vrs), c_size_t(len(vrs)),
                         (c_double * len(values))(*values), c_size_t(len(values)))

    def get_floats(self, inst, vrs, n):
        """fmi3GetFloat64 of ``vrs`` into ``n`` values; (status, messages, the values)."""
        out = (c_double * max(n, 1))()
        status, msgs = self.call("fmi3GetFloat64", inst, (c_uint32 * len(vrs))(*vrs), c_size_t(len(vrs)), out,
                                 c_size_t(n))
        return status, msgs, list(out)[:n]


#: The FMU-state functions of FMI 3.0 (fmi3SetFMUState(NULL) included: fmi3Error, as in FMI 2.0).
FMI3_STATE_CALLS = {"get": "fmi3GetFMUState", "set": "fmi3SetFMUState", "free": "fmi3FreeFMUState",
                    "size": "fmi3SerializedFMUStateSize", "serialize": "fmi3SerializeFMUState",
                    "deserialize": "fmi3DeserializeFMUState"}

#: What is added to the right number of values of a get or set: mostly nothing, else too few or too many.
COUNT_ERRORS = (0, 0, 0, 0, -1, 1, 2)


def _bytes(size_or_data, size=None):
    """The fmi3Byte buffer of ``size`` zero bytes, or of the bytes ``data`` (as ``buffer(data, n)``)."""
    if size is None:
        return (c_ubyte * size_or_data)()
    return (c_ubyte * max(size, 1)).from_buffer_copy(size_or_data or b"\0")


def _size(md, var) -> int:
    """The number of values of ``var`` (the product of its dimensions)."""
    n = 1
    for dim in getattr(var, "dimensions", None) or ():
        if dim.start is not None:
            n *= int(dim.start)
        else:
            structural = next(v for v in md.modelVariables if v.valueReference == dim.valueReference)
            n *= int(structural.start)
    return n


def _inputs(harness):
    return [v for v in harness.floats.values() if v.causality == "input"]


def normal_run3(harness: Harness3, inst, steps=10):
    """Initialise, ``steps`` steps with sane inputs; the Float64 outputs as bit patterns per step."""
    ins = [v.valueReference for v in _inputs(harness)]
    outs = [vr for vr, v in harness.floats.items() if v.causality == "output"]
    n_in = sum(harness.sizes[vr] for vr in ins)
    n_out = sum(harness.sizes[vr] for vr in outs)
    harness.start(inst)
    rows = []
    for k in range(steps):
        if ins:
            status, msgs = harness.set_floats(inst, ins, [0.2 * math.cos(0.1 * k + i) for i in range(n_in)])
            assert status == OK, msgs
        status, msgs, values = harness.get_floats(inst, outs, n_out)
        assert status == OK, msgs
        rows.append(b"".join(_bits(x) for x in values))
        status, msgs = harness.step(inst, k * 1e-3, 1e-3)
        assert status == OK, f"doStep {k} of a normal run returned {status}: {msgs}"
    return rows


def make_machine3(harness: Harness3, max_step: float, reference_rows):
    """The hypothesis state machine of FMI 3.0 calls for one FMU (built in the child)."""
    from hypothesis import strategies as st
    from hypothesis.stateful import invariant, rule

    inputs = _inputs(harness)
    invalid_vrs = [max(harness.sizes) + 7, 2 ** 31]
    vr_choices = list(harness.floats) + [v.valueReference for v in inputs] * 3 + sorted(harness.time_vrs) * 2 \
        + invalid_vrs

    class Fmi3Machine(state_rules(harness, FMI3_STATE_CALLS, _bytes)):
        def __init__(self):
            super().__init__()
            self.c = harness.instantiate()
            assert self.c, "fmi3InstantiateCoSimulation returned NULL"
            self.mode, self.t, self.risky = "instantiated", 0.0, False
            self.values = {}   # value reference -> the values set (inputs)
            self.states = []   # (handle, snapshot)

        def expect(self, what, status, messages, legal, miscount=0):
            assert status != FATAL, f"{what} returned fmi3Fatal: {messages}"
            if miscount:
                assert status == ERROR and any(s >= ERROR and "nValues" in m for s, m in messages), \
                    f"{what}: a count {miscount:+d} off the references' returned {status}: {messages}"
                harness.tried["count mismatch"] += 1
                return False
            assert status in (OK, WARNING, ERROR), f"{what} returned status {status}"
            if status == ERROR:
                assert any(s >= ERROR for s, _ in messages), f"{what} returned fmi3Error without logging why"
            if legal is False:
                assert status == ERROR, f"{what} is illegal but returned {status}: {messages}"
            elif legal is True and not self.risky:
                assert status in (OK, WARNING), f"{what} is legal but returned {status}: {messages}"
            return status in (OK, WARNING)

        # ------------------------------------------------------ life cycle
        @rule(start=st.sampled_from((0.0, 0.0, 1.5, NAN, INF)))
        def enter_initialization_mode(self, start):
            status, msgs = harness.call("fmi3EnterInitializationMode", self.c, c_bool(False), c_double(0.0),
                                        c_double(start), c_bool(False), c_double(0.0))
            legal = self.mode == "instantiated" and math.isfinite(start)
            if self.expect(f"fmi3EnterInitializationMode({start!r}) in {self.mode}", status, msgs, legal):
                self.mode, self.t = "init", start

        @rule()
        def exit_initialization_mode(self):
            status, msgs = harness.call("fmi3ExitInitializationMode", self.c)
            if self.expect(f"fmi3ExitInitializationMode in {self.mode}", status, msgs, self.mode == "init"):
                self.mode = "step"

        @rule()
        def initialize(self):
            self.enter_initialization_mode(0.0)
            self.exit_initialization_mode()

        @rule(when=st.sampled_from(("now", "now", "ahead", "behind", "nan")), h=st.sampled_from(STEP_SIZES))
        def do_step(self, when, h):
            t = {"now": self.t, "ahead": self.t + 1.0, "behind": self.t - 0.5, "nan": NAN}[when]
            status, msgs = harness.step(self.c, t, h)
            legal = self.mode == "step" and when == "now" and math.isfinite(h) and 0.0 < h <= max_step
            if self.expect(f"fmi3DoStep({t!r}, {h!r}) in {self.mode} at t = {self.t!r}", status, msgs, legal):
                self.t = t + h

        @rule()
        def sane_step(self):
            if self.mode != "step":
                return
            vrs = [v.valueReference for v in inputs]
            values = [0.3 * math.sin(self.t + i) for i in range(sum(harness.sizes[vr] for vr in vrs))]
            if vrs:
                status, msgs = harness.set_floats(self.c, vrs, values)
                if self.expect("fmi3SetFloat64(sane inputs)", status, msgs, True):
                    self._note(vrs, values)
            self.do_step("now", 1e-3)

        @rule()
        def terminate(self):
            status, msgs = harness.call("fmi3Terminate", self.c)
            legal = True if self.mode == "step" else (None if self.mode == "init" else False)
            if self.expect(f"fmi3Terminate in {self.mode}", status, msgs, legal):
                self.mode = "terminated"

        @rule()
        def reset(self):
            status, msgs = harness.call("fmi3Reset", self.c)
            assert status == OK, f"fmi3Reset in {self.mode} returned {status}: {msgs}"
            self.mode, self.t, self.risky, self.values = "instantiated", 0.0, False, {}

        # ------------------------------------------------------ variables
        def _note(self, vrs, values):
            k = 0
            for vr in vrs:
                n = harness.sizes[vr]
                self.values[vr] = values[k:k + n]
                k += n

        @rule(picks=st.lists(st.sampled_from(vr_choices), min_size=1, max_size=3), value=st.integers(0, 100),
              miscount=st.sampled_from(COUNT_ERRORS))
        def set_floats(self, picks, value, miscount):
            known = all(vr in harness.floats for vr in picks)
            n = sum(harness.sizes.get(vr, 1) for vr in picks)
            values = [REALS[(value + i) % len(REALS)] for i in range(n + miscount)]
            kinds = {harness.floats[vr].causality for vr in picks} if known else set()
            if not known or self.mode not in ("instantiated", "init", "step") or kinds - {
                    "input", "parameter"}:
                legal = False     # an unknown reference, an output, the wrong state
            elif kinds == {"input"} and not any(harness.floats[vr].min is not None
                                                or harness.floats[vr].max is not None for vr in picks):
                legal = all(math.isfinite(x) for x in values)
            else:
                legal = None      # parameters, bounded inputs: the model's call, not judged here
            status, msgs = harness.set_floats(self.c, picks, values)
            if self.expect(f"fmi3SetFloat64({picks}, {values}) in {self.mode}", status, msgs, legal, miscount):
                self._note(picks, values)
                self.risky |= legal is None or any(abs(x) > SANE for x in values)

        @rule(picks=st.lists(st.sampled_from(vr_choices), min_size=1, max_size=4),
              miscount=st.sampled_from(COUNT_ERRORS))
        def get_floats(self, picks, miscount):
            known = all(vr in harness.floats for vr in picks)
            n = sum(harness.sizes.get(vr, 1) for vr in picks) + miscount
            status, msgs, got = harness.get_floats(self.c, picks, n)
            what = f"fmi3GetFloat64({picks}, {n} values) in {self.mode}"
            if not miscount and set(picks) <= harness.time_vrs:
                assert status == OK, f"{what} returned {status}: {msgs}"   # time, whatever the inputs did
            if self.expect(what, status, msgs, known, miscount):
                k = 0
                for vr in picks:
                    size = harness.sizes[vr]
                    if vr in harness.time_vrs:
                        harness.tried["time"] += 1
                        assert _bits(got[k]) == _bits(self.t), f"time reads {got[k]!r} at t = {self.t!r}"
                    elif vr in self.values and harness.floats[vr].causality == "input":
                        want = self.values[vr]
                        assert [_bits(x) for x in got[k:k + size]] == [_bits(x) for x in want], \
                            f"{harness.floats[vr].name} reads {got[k:k + size]}, set {want}"
                    k += size

        # ------------------------------------------------------- FMU state
        def snapshot(self):
            return (self.mode, self.t, self.risky, {vr: list(v) for vr, v in self.values.items()})

        def restore(self, snap):
            self.mode, self.t, self.risky, values = snap
            self.values = {vr: list(v) for vr, v in values.items()}

        @invariant()
        def never_fatal(self):
            assert not any(k.endswith(":4") for k in harness.statuses), harness.statuses

        def teardown(self):
            status, msgs = harness.call("fmi3Reset", self.c)
            assert status == OK, f"fmi3Reset returned {status}: {msgs}"
            assert normal_run3(harness, self.c) == reference_rows, \
                "the run after fmi3Reset differs from a fresh instance's"
            for handle, _ in self.states:
                harness.call("fmi3FreeFMUState", self.c, byref(handle))
            harness.free(self.c)

    return Fmi3Machine


def _fuzz3(fmu_path: str, max_step: float, examples: int, steps: int, seed: int):
    """Child body: run the FMI 3.0 state machine; print the call statistics as JSON."""
    harness = Harness3(fmu_path)
    inst = harness.instantiate()
    reference_rows = normal_run3(harness, inst)
    harness.free(inst)
    _run_machine(make_machine3(harness, max_step, reference_rows), examples, steps, seed)
    print(json.dumps({"calls": harness.calls, "statuses": harness.statuses, "tried": harness.tried}))


@pytest.mark.parametrize("spec", FMUS, ids=[s.model_identifier for s in FMUS])
def test_fuzz_fmi3_interface(spec, fmu3_dir):
    fmu = fmu3_dir / f"{spec.model_identifier}.fmu"
    assert fmu.exists(), f"{fmu.name} was not built"
    max_step = getattr(adapter_class(spec), "MAX_STEP_SIZE", math.inf)
    print(f"fuzz seed: {SEED}")   # before the child runs: a crash must still say how to replay it
    stats = in_child("_fuzz3", str(fmu), max_step, EXAMPLES, STEPS_PER_EXAMPLE, SEED)
    _check_stats(f"{spec.model_identifier} (FMI 3.0)", stats)
    print(f"  tried: {stats['tried']}")
    # the calls that once went wrong were made (and each met the expectations above); a get of the
    # time succeeds only with the right count among up to four of the FMU's many variables, which a
    # seed may never draw on a controller: tests/test_fmi3_front.py reads it on every FMU
    assert stats["tried"]["count mismatch"] > 0 and stats["tried"]["null state"] > 0, stats["tried"]
