"""``flexcosim check``: FMI 2.0 Co-Simulation compliance checks for any FMU.

For each FMU, :func:`check_fmu` runs

``validate``
    fmpy's :func:`fmpy.validation.validate_fmu` (schema and consistency of
    the modelDescription).
``units``
    every Real variable has a unit (directly or through its declared type)
    and every unit used is defined in ``UnitDefinitions``.
``dependencies``
    the ``ModelStructure`` matches behaviour: at several communication
    points, perturbing one input changes exactly the outputs declared
    dependent on it (the union over runs with each Boolean parameter at its
    start value and flipped, since a switch may disable an input), and
    setting the input back restores the outputs.
``state``
    ``fmi2GetFMUstate``/``fmi2SetFMUstate``: a replay from a saved state is
    bit-exact.
``serialize``
    ``fmi2SerializeFMUstate``/``fmi2DeSerializeFMUstate``: a second instance
    restored from the bytes replays bit-exact.
``reset``
    after ``fmi2Reset`` (of an instance run with a changed parameter) a run
    equals a fresh instance's run bit for bit.
``fmpy``, ``ecos``, ``libcosim``, ``c-host``
    the FMU runs in each FMI host found on this machine, its inputs at their
    start values, and each host's outputs agree with fmpy's run: the Ecos
    C++ engine's command-line program (a process without Python and without
    ``LD_PRELOAD``; to the six decimals it prints), OSP libcosim and a C
    program of ours (bit-exact); see :mod:`cosim.tools.hosts`. A host that
    is not installed is skipped, and :func:`check_fmus` says which were
    found.

FMI 3.0 FMUs get the same checks (:mod:`cosim.tools.check3`: arrays are
checked as their elements); of the other hosts only our C host has an FMI
3.0 program, Ecos and libcosim are skipped for them.

Everything is inferred from the modelDescription (inputs, outputs, their
dependencies, the default experiment, capability flags), so third-party FMUs
are checked the same way. The checks that load the FMU's binary run in a
child process: an FMU that crashes its host is reported, not fatal here.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, TextIO, Tuple
from xml.etree import ElementTree as ET

#: The checks, in table order.
CHECKS = ("validate", "units", "dependencies", "state", "serialize", "reset", "fmpy", "ecos", "libcosim", "c-host")
#: Checks that load the FMU's binary (run in a child process); "fmpy" is the run the hosts are compared with.
DYNAMIC = ("dependencies", "state", "serialize", "reset", "fmpy")
#: The other hosts, run after the child (cosim.tools.hosts).
OTHER_HOSTS = ("ecos", "libcosim", "c-host")

OK, SKIPPED, FAILED, NOT_RUN = "ok", "skipped", "FAIL", "not run"

#: Communication steps of the runs the dynamic checks compare.
WARMUP_STEPS = 300
REPLAY_STEPS = 40
C_HOST_STEPS = 100
#: Boolean parameters flipped, at most, for the dependency check.
MAX_SWITCHES = 4

_CHILD_TAG = "@@check "


@dataclass(frozen=True)
class Problem:
    """One finding of a check.

    Attributes
    ----------
    fmu : str
        File name of the FMU.
    check : str
        One of :data:`CHECKS`.
    message : str
    """

    fmu: str
    check: str
    message: str

    def __str__(self) -> str:
        return f"{self.fmu}: {self.check}: {self.message}"


@dataclass
class Outcome:
    """Result of one check on one FMU: ``status`` is ok, FAIL, skipped or not run."""

    status: str = NOT_RUN
    problems: List[str] = field(default_factory=list)
    note: str = ""


# ------------------------------------------------------- modelDescription
@dataclass
class Var:
    """A scalar variable as the modelDescription declares it."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    start: object = None
    min: Optional[float] = None
    max: Optional[float] = None
    unit: Optional[str] = None


@dataclass
class Info:
    """What the checks need from a modelDescription.

    Attributes
    ----------
    dependencies : dict of str to list of str or None
        Output name -> names of the inputs it is declared to depend on;
        None where the attribute is missing (FMI: depends on everything).
    """

    model_name: str
    guid: str
    model_identifier: Optional[str]
    variables: List[Var]
    dependencies: Dict[str, Optional[List[str]]]
    start_time: float
    step_size: float
    can_get_set_state: bool
    can_serialize: bool
    units_defined: List[str]
    real_units: Dict[str, Optional[str]]
    #: FMI version (3: arrays are listed as their elements, see cosim.tools.check3)
    fmi: int = 2

    @property
    def inputs(self) -> List[Var]:
        return [v for v in self.variables if v.causality == "input" and v.type != "String"]

    @property
    def outputs(self) -> List[Var]:
        return [v for v in self.variables if v.causality == "output" and v.type != "String"]

    @property
    def switches(self) -> List[Var]:
        """Boolean parameters a run can be configured with."""
        return [v for v in self.variables if v.causality == "parameter" and v.type == "Boolean"
                and v.variability in ("fixed", "tunable")][:MAX_SWITCHES]

    def var(self, name: str) -> Var:
        return next(v for v in self.variables if v.name == name)


def _number(text, kind):
    if text is None:
        return None
    if kind == "Real":
        return float(text)
    if kind == "Integer" or kind == "Enumeration":
        return int(text)
    if kind == "Boolean":
        return text in ("true", "1")
    return text


def read_info(path) -> Info:
    """Parse what the checks need from an FMU's modelDescription.xml.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.

    Returns
    -------
    Info

    Raises
    ------
    ValueError
        If the file is not an FMI 2.0 FMU with a readable modelDescription.
    """
    try:
        with zipfile.ZipFile(path) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        raise ValueError(f"cannot read modelDescription.xml: {exc}") from None
    if str(root.get("fmiVersion", "")).startswith("3."):
        from .check3 import read_info3

        return read_info3(root)
    if root.get("fmiVersion") != "2.0":
        raise ValueError(f"fmiVersion is {root.get('fmiVersion')!r}; only FMI 2.0 and 3.0 are checked")
    cs = root.find("CoSimulation")
    type_units = {}
    for simple in root.iter("SimpleType"):
        real = simple.find("Real")
        if real is not None:
            type_units[simple.get("name")] = real.get("unit")
    variables, real_units = [], {}
    scalars = root.find("ModelVariables").findall("ScalarVariable")
    for sv in scalars:
        typed = next(iter(sv))
        kind = typed.tag
        causality = sv.get("causality", "local")
        variability = sv.get("variability", "continuous" if kind == "Real" else "discrete")
        var = Var(sv.get("name"), int(sv.get("valueReference")), kind, causality, variability,
                  _number(typed.get("start"), kind), _number(typed.get("min"), kind),
                  _number(typed.get("max"), kind))
        if kind == "Real":
            var.unit = typed.get("unit") or type_units.get(typed.get("declaredType"))
            real_units[var.name] = var.unit
        variables.append(var)
    deps: Dict[str, Optional[List[str]]] = {}
    outputs_node = root.find("ModelStructure/Outputs")
    for unknown in (outputs_node if outputs_node is not None else []):
        name = scalars[int(unknown.get("index")) - 1].get("name")
        text = unknown.get("dependencies")
        deps[name] = None if text is None else [scalars[int(i) - 1].get("name") for i in text.split()]
    exp = root.find("DefaultExperiment")
    start = float(exp.get("startTime", 0.0)) if exp is not None else 0.0
    step = float(exp.get("stepSize", 0.0)) if exp is not None else 0.0
    if not step > 0.0:
        stop = float(exp.get("stopTime", 0.0)) if exp is not None else 0.0
        step = (stop - start) / 1000.0 if stop > start else 1e-3
    units = [u.get("name") for u in root.iter("Unit")]
    flag = lambda name: cs is not None and cs.get(name) == "true"
    return Info(root.get("modelName", ""), root.get("guid", ""),
                cs.get("modelIdentifier") if cs is not None else None, variables, deps, start, step,
                flag("canGetAndSetFMUstate"), flag("canSerializeFMUstate"), units, real_units)


# ------------------------------------------------------------- static checks
def _check_validate(path) -> Outcome:
    from fmpy.validation import validate_fmu

    try:
        messages = validate_fmu(str(path))
    except Exception as exc:  # fmpy raises on FMUs it cannot open at all
        messages = [f"fmpy cannot validate the FMU: {exc}"]
    return Outcome(FAILED if messages else OK, [str(m).strip() for m in messages])


def _check_units(info: Info) -> Outcome:
    problems = []
    defined = set(info.units_defined)
    for name, unit in info.real_units.items():
        if not unit:
            problems.append(f"Real {name} has no unit")
        elif unit not in defined:
            problems.append(f"Real {name} has unit {unit!r}, which UnitDefinitions does not define")
    return Outcome(FAILED if problems else OK, problems)


# ------------------------------------------------------- driving an instance
# fmpy's logger proxy keeps the last logger registered in a process-wide
# global, so there is one callback object for the process; it files each
# message under its instance through componentEnvironment.
_SINKS: Dict[int, list] = {}
_LOGGER = None


def _logger():
    global _LOGGER
    if _LOGGER is None:
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE

        def dispatch(env, instance, status, category, message):
            sink = _SINKS.get(env)
            if sink is not None:
                sink.append((status, message.decode("utf-8", "replace") if message else ""))

        _LOGGER = fmi2CallbackLoggerTYPE(dispatch)
    return _LOGGER


class FmiCallError(RuntimeError):
    """An FMI call returned a status worse than fmi2Warning."""


class Instance:
    """One co-simulation instance driven through fmpy, with its log captured.

    Parameters
    ----------
    info : Info
    unzipdir : str
        Folder the FMU is extracted to.
    name : str
        Instance name.
    """

    def __init__(self, info: Info, unzipdir: str, name: str):
        from ctypes import byref

        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions)
        from fmpy.logging import addLoggerProxy

        self.info = info
        self.messages: list = []
        key = len(_SINKS) + 1
        _SINKS[key] = self.messages
        cb = fmi2CallbackFunctions()
        cb.logger = _logger()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = key
        addLoggerProxy(byref(cb))
        self._callbacks = cb
        self.slave = FMU2Slave(guid=info.guid, unzipDirectory=unzipdir,
                               modelIdentifier=info.model_identifier, instanceName=name)
        self.slave.instantiate(callbacks=cb, loggingOn=False)
        self._by_name = {v.name: v for v in info.variables}

    def call(self, what: str, fn, *args):
        """Run an fmpy call; raise :class:`FmiCallError` naming the FMU's last message."""
        from fmpy.fmi1 import FMICallException

        seen = len(self.messages)
        try:
            return fn(*args)
        except FMICallException as exc:
            logged = "; ".join(m for _, m in self.messages[seen:]) or "no message logged"
            raise FmiCallError(f"{what} returned status {exc.status}: {logged}") from None

    def init(self, values: Optional[Dict[str, object]] = None) -> None:
        """setupExperiment at the default start time, set ``values`` in initialization mode, exit it."""
        s = self.slave
        self.call("fmi2SetupExperiment", lambda: s.setupExperiment(startTime=self.info.start_time))
        self.call("fmi2EnterInitializationMode", s.enterInitializationMode)
        if values:
            self.set(values)
        self.call("fmi2ExitInitializationMode", s.exitInitializationMode)

    def set(self, values: Dict[str, object]) -> None:
        """Set variables by name, one typed call per type."""
        groups: Dict[str, Tuple[list, list]] = {}
        for name, value in values.items():
            var = self._by_name[name]
            vrs, vals = groups.setdefault(var.type, ([], []))
            vrs.append(var.vr)
            vals.append(value)
        setters = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                   "Enumeration": self.slave.setInteger, "Boolean": self.slave.setBoolean,
                   "String": self.slave.setString}
        for kind, (vrs, vals) in groups.items():
            self.call(f"fmi2Set{kind}({', '.join(values)})", setters[kind], vrs, vals)

    def get(self, names: Sequence[str]) -> List[object]:
        """Read variables by name, in the order given."""
        getters = {"Real": self.slave.getReal, "Integer": self.slave.getInteger,
                   "Enumeration": self.slave.getInteger, "Boolean": self.slave.getBoolean,
                   "String": self.slave.getString}
        out: List[object] = [None] * len(names)
        groups: Dict[str, List[int]] = {}
        for i, name in enumerate(names):
            groups.setdefault(self._by_name[name].type, []).append(i)
        for kind, idx in groups.items():
            vals = self.call(f"fmi2Get{kind}", getters[kind], [self._by_name[names[i]].vr for i in idx])
            for i, v in zip(idx, vals):
                out[i] = bool(v) if kind == "Boolean" else v
        return out

    def step(self, k: int) -> None:
        """doStep from communication point ``k`` (times ``start + k h``, never accumulated)."""
        t, h = point(self.info, k), self.info.step_size
        self.call(f"fmi2DoStep(t = {t!r})", self.slave.doStep, t, h)

    def free(self) -> None:
        from fmpy.fmi1 import FMICallException

        try:
            self.slave.terminate()
        except FMICallException:
            pass
        self.slave.freeInstance()


def point(info: Info, k: int) -> float:
    """Time of communication point ``k``."""
    return info.start_time + k * info.step_size


def signal(info: Info, k: int, amplitude: float = 0.5) -> Dict[str, object]:
    """Deterministic input values at communication point ``k``, within each input's range.

    Reals swing around their start value by ``amplitude * max(1, |start|)``,
    so every input moves at every point; Integer, Enumeration and Boolean
    inputs stay at their start.
    """
    values: Dict[str, object] = {}
    for j, var in enumerate(info.inputs):
        if var.type == "Real":
            start = float(var.start or 0.0)
            u = start + amplitude * max(1.0, abs(start)) * math.sin(0.21 * k + 1.3 * j)
            values[var.name] = _clip(u, var)
        else:
            values[var.name] = var.start if var.start is not None else (False if var.type == "Boolean" else 0)
    return values


def _clip(u, var: Var):
    if var.min is not None:
        u = max(u, var.min)
    if var.max is not None:
        u = min(u, var.max)
    return u


def _perturbed(value, var: Var):
    """A clearly different admissible value for an input, or None."""
    if var.type == "Boolean":
        return not value
    if var.type in ("Integer", "Enumeration"):
        for cand in (value + 1, value - 1):
            if _clip(cand, var) == cand:
                return cand
        return None
    delta = 0.25 * max(1.0, abs(value))
    for cand in (value + delta, value - delta):
        if _clip(cand, var) == cand:
            return cand
    return None


def _bits(rows) -> bytes:
    """Bit pattern of a table of outputs, so ``-0.0`` and NaN payloads count too."""
    flat = []
    for row in rows:
        for v in row:
            flat.append(float(v) if not isinstance(v, str) else float(hash(v)))
    return struct.pack(f"<{len(flat)}d", *flat)


def run_rows(inst: Instance, k0: int, n: int, inputs: bool = True) -> List[list]:
    """Outputs read at points ``k0 .. k0 + n - 1`` (after setting that point's inputs), stepping after each."""
    names = [v.name for v in inst.info.outputs]
    rows = []
    for k in range(k0, k0 + n):
        if inputs and inst.info.inputs:
            inst.set(signal(inst.info, k))
        rows.append(inst.get(names))
        inst.step(k)
    return rows


# ------------------------------------------------------------ dynamic checks
def _first_difference(a: List[list], b: List[list], names: Sequence[str], k0: int, info: Info) -> str:
    for r, (ra, rb) in enumerate(zip(a, b)):
        for name, x, y in zip(names, ra, rb):
            if _bits([[x]]) != _bits([[y]]):
                return f"{name} at t = {point(info, k0 + r)!r}: {x!r} then {y!r}"
    return "row counts differ"


#: Input swings of the dependency probe: the check's signal, then smaller ones for the
#: dependencies it did not see. A model can saturate at large inputs (a sigmoid layer
#: fed with torques gives exactly 1.0), which hides a dependency that holds elsewhere.
PROBE_AMPLITUDES = (0.5, 0.05, 0.005)


def _dependencies(info: Info, unzipdir: str, fresh) -> List[str]:
    inputs = info.inputs
    outputs = [v.name for v in info.outputs]
    if not outputs:
        return []
    problems: List[str] = []
    observed = {o: set() for o in outputs}
    points = sorted({0, 1, WARMUP_STEPS // 2, WARMUP_STEPS - 1})
    configs: List[Dict[str, object]] = [{}]
    configs += [{b.name: not bool(b.start)} for b in info.switches]
    input_names = [v.name for v in inputs]

    def unseen() -> bool:
        for o in outputs:
            declared = info.dependencies.get(o, None)
            if declared is not None and set(declared) & set(input_names) - observed[o]:
                return True
        return False

    for amplitude in PROBE_AMPLITUDES:
        if amplitude != PROBE_AMPLITUDES[0] and not unseen():
            break
        _probe(info, fresh, configs, points, amplitude, observed, problems)
    switches = f" (also with {', '.join(b.name for b in info.switches)} flipped)" if info.switches else ""
    for o in outputs:
        declared = info.dependencies.get(o, None)
        declared_set = set(input_names) if declared is None else set(declared) & set(input_names)
        extra = sorted(observed[o] - declared_set, key=input_names.index)
        if extra:
            problems.append(f"{o} changes when {', '.join(extra)} change at a communication point, "
                            "but ModelStructure does not declare it dependent on them")
        if declared is not None:
            never = sorted(declared_set - observed[o], key=input_names.index)
            if never:
                problems.append(f"{o} is declared dependent on {', '.join(never)}, but perturbing them at "
                                f"{len(points)} communication points{switches}, with input swings of "
                                f"{', '.join(f'{a:g}' for a in PROBE_AMPLITUDES)}, never changed it")
    return problems


def _probe(info: Info, fresh, configs, points, amplitude: float, observed, problems) -> None:
    """Perturb every input at ``points`` of a run with input swing ``amplitude``; add what moves."""
    inputs = info.inputs
    outputs = [v.name for v in info.outputs]
    for config in configs:
        inst = fresh("deps")
        try:
            try:
                inst.init(config)
            except FmiCallError:
                if config:  # this switch setting is not admissible: nothing to learn from it
                    continue
                raise
            for k in range(WARMUP_STEPS):
                u = signal(info, k, amplitude)
                if inputs:
                    inst.set(u)
                if k in points:
                    y0 = inst.get(outputs)
                    for var in inputs:
                        other = _perturbed(u[var.name], var)
                        if other is None:
                            continue
                        inst.set({var.name: other})
                        y1 = inst.get(outputs)
                        inst.set({var.name: u[var.name]})
                        y2 = inst.get(outputs)
                        for o, a, b in zip(outputs, y0, y1):
                            if _bits([[a]]) != _bits([[b]]):
                                observed[o].add(var.name)
                        if _bits([y2]) != _bits([y0]):
                            bad = [o for o, a, b in zip(outputs, y0, y2) if _bits([[a]]) != _bits([[b]])]
                            problems.append(f"setting {var.name} back to {u[var.name]!r} at t = "
                                            f"{point(info, k)!r} does not restore {', '.join(bad)}")
                inst.step(k)
        finally:
            inst.free()


@contextlib.contextmanager
def _initialised(fresh, name: str):
    """A fresh instance ``name``, initialised with its start values, freed afterwards."""
    inst = fresh(name)
    try:
        inst.init()
        yield inst
    finally:
        inst.free()


def _state(info: Info, unzipdir: str, fresh) -> List[str]:
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "state") as inst:
        run_rows(inst, 0, WARMUP_STEPS)
        saved = inst.call("fmi2GetFMUstate", inst.slave.getFMUstate)
        first = run_rows(inst, WARMUP_STEPS, REPLAY_STEPS)
        inst.call("fmi2SetFMUstate", inst.slave.setFMUstate, saved)
        again = run_rows(inst, WARMUP_STEPS, REPLAY_STEPS)
        inst.call("fmi2FreeFMUstate", inst.slave.freeFMUstate, saved)
    if _bits(first) != _bits(again):
        return ["the replay after fmi2SetFMUstate differs: " + _first_difference(first, again, names,
                                                                                   WARMUP_STEPS, info)]
    return []


def _serialize(info: Info, unzipdir: str, fresh) -> List[str]:
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "serialize_a") as a:
        run_rows(a, 0, WARMUP_STEPS)
        saved = a.call("fmi2GetFMUstate", a.slave.getFMUstate)
        blob = a.call("fmi2SerializeFMUstate", a.slave.serializeFMUstate, saved)
        a.call("fmi2FreeFMUstate", a.slave.freeFMUstate, saved)
        first = run_rows(a, WARMUP_STEPS, REPLAY_STEPS)
    with _initialised(fresh, "serialize_b") as b:
        restored = b.call("fmi2DeSerializeFMUstate", b.slave.deSerializeFMUstate, blob)
        b.call("fmi2SetFMUstate", b.slave.setFMUstate, restored)
        b.call("fmi2FreeFMUstate", b.slave.freeFMUstate, restored)
        again = run_rows(b, WARMUP_STEPS, REPLAY_STEPS)
    if _bits(first) != _bits(again):
        return [f"a second instance restored from the {len(blob)} serialized bytes replays differently: "
                + _first_difference(first, again, names, WARMUP_STEPS, info)]
    return []


def _changed_parameter(info: Info) -> Dict[str, object]:
    """One admissible non-start value of a Real parameter (to see that fmi2Reset forgets it)."""
    for var in info.variables:
        if var.causality == "parameter" and var.type == "Real" and var.start is not None:
            other = _perturbed(float(var.start), var)
            if other is not None and other != 0.0:
                return {var.name: other}
    return {}


def _reset(info: Info, unzipdir: str, fresh) -> List[str]:
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "reset_reference") as ref:
        expected = run_rows(ref, 0, WARMUP_STEPS)
    inst = fresh("reset")
    note = ""
    try:
        changed = _changed_parameter(info)
        try:
            inst.init(changed)
            note = f" (first run with {', '.join(f'{k} = {v!r}' for k, v in changed.items())})" if changed else ""
        except FmiCallError:
            inst.call("fmi2Reset", inst.slave.reset)
            inst.init()
        run_rows(inst, 0, WARMUP_STEPS // 2)
        inst.call("fmi2Reset", inst.slave.reset)
        inst.init()
        again = run_rows(inst, 0, WARMUP_STEPS)
    finally:
        inst.free()
    if _bits(expected) != _bits(again):
        return [f"a run after fmi2Reset{note} differs from a fresh instance's: "
                + _first_difference(expected, again, names, 0, info)]
    return []


def _host_reference(info: Info, unzipdir: str, fresh) -> List[list]:
    """What every host should give: outputs after initialisation and after each step, inputs at start."""
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "host_reference") as inst:
        rows = [inst.get(names)]
        for k in range(C_HOST_STEPS):
            inst.step(k)
            rows.append(inst.get(names))
    return rows


_DYNAMIC_BODIES = {"dependencies": _dependencies, "state": _state, "serialize": _serialize, "reset": _reset,
                   "fmpy": _host_reference}


def _skip_reason(info: Info, name: str) -> str:
    if name == "state" and not info.can_get_set_state:
        return "canGetAndSetFMUstate is not true"
    if name == "serialize" and not info.can_serialize:
        return "canSerializeFMUstate is not true"
    return ""


def _child_main(path: str) -> None:
    """Run the dynamic checks of one FMU; print one tagged JSON line per check (child process)."""
    from fmpy import extract

    info = read_info(path)
    unzipdir = extract(path, unzipdir=tempfile.mkdtemp(prefix="flexcosim_check_fmu_"))
    made = [0]

    if info.fmi == 3:
        from .check3 import Instance3 as instance_class, dynamic_bodies3

        bodies = dynamic_bodies3()
    else:
        instance_class, bodies = Instance, _DYNAMIC_BODIES

    def fresh(name):
        made[0] += 1
        return instance_class(info, unzipdir, f"{name}_{made[0]}")

    try:
        for name in DYNAMIC:
            print(f"{_CHILD_TAG}{json.dumps({'begin': name})}", flush=True)
            result: Dict[str, object] = {"check": name}
            reason = _skip_reason(info, name)
            if reason:
                result["skipped"] = reason
            else:
                try:
                    value = bodies[name](info, unzipdir, fresh)
                    if name == "fmpy":
                        result["reference"] = [[float(x) for x in row] for row in value]
                    else:
                        result["problems"] = value
                except FmiCallError as exc:
                    result["problems"] = [str(exc)]
                except Exception as exc:  # a broken FMU must not hide the other checks
                    result["problems"] = [f"{type(exc).__name__}: {exc}"]
            print(f"{_CHILD_TAG}{json.dumps(result)}", flush=True)
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)


def _run_child(path: Path, timeout: float) -> Tuple[Dict[str, dict], str]:
    """Run :func:`_child_main` in a new interpreter; return its results by check and a crash note."""
    cmd = [sys.executable, "-m", "cosim.tools.check", "--child", str(path)]
    # The child's own clean-up cannot run when the FMU crashes it or it is
    # killed at the timeout: its temporary files (the unpacked FMU, whatever
    # the FMU writes) go to a folder that is removed here in any case.
    scratch = tempfile.mkdtemp(prefix="flexcosim_check_")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              env=dict(os.environ, TMPDIR=scratch))
    except subprocess.TimeoutExpired as exc:
        out, crash = exc.stdout or "", f"did not finish within {timeout:g} s"
        if isinstance(out, bytes):
            out = out.decode("utf-8", "replace")
    else:
        out = proc.stdout
        crash = "" if proc.returncode == 0 else (
            f"the host process died with {'signal ' + str(-proc.returncode) if proc.returncode < 0 else 'exit code ' + str(proc.returncode)}"
            + (f": {proc.stderr.strip().splitlines()[-1]}" if proc.stderr.strip() else ""))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    results, running = {}, None
    for line in out.splitlines():
        if line.startswith(_CHILD_TAG):
            item = json.loads(line[len(_CHILD_TAG):])
            if "begin" in item:
                running = item["begin"]
            else:
                results[item["check"]] = item
                running = None
    if crash and running is not None:
        results[running] = {"check": running, "problems": [f"{crash} during this check"]}
    return results, crash


def _ecos_env() -> Dict[str, str]:
    # A C host that lends the FMU nothing: no preloaded libpython, no Python
    # home. PYTHONPATH is set by run_ecos_cli to this environment's
    # site-packages, which stands for "the target's Python has the packages".
    return {k: v for k, v in os.environ.items()
            if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "FLEXCOSIM_LIBPYTHON")}


def _check_ecos(path: Path, info: Info, reference: Optional[List[list]], timeout: float) -> Outcome:
    from ..engine.ecos import EcosUnavailableError, read_ecos_csv, run_ecos_cli

    if not sys.platform.startswith("linux"):
        return Outcome(SKIPPED, note="the ecos check runs on Linux only")
    if not _linux_binary(path, info):
        return Outcome(SKIPPED, note="the FMU has no linux64 binary")
    with tempfile.TemporaryDirectory(prefix="flexcosim_ecos_") as out:
        try:
            run = run_ecos_cli(path, step_size=info.step_size, stop_time=C_HOST_STEPS * info.step_size,
                               out_dir=out, env=_ecos_env(), timeout=timeout)
        except EcosUnavailableError as exc:
            return Outcome(SKIPPED, note=f"not found: {exc}")
        except subprocess.TimeoutExpired:
            return Outcome(FAILED, [f"ecos did not finish within {timeout:g} s"])
        if run.returncode != 0 or not run.csv_paths:
            tail = (run.stdout + run.stderr).strip().splitlines()[-3:]
            return Outcome(FAILED, [f"ecos exited with {run.returncode}: {' | '.join(tail)}"])
        data = read_ecos_csv(run.csv_paths[0])
    problems = []
    if len(data) != C_HOST_STEPS + 1:
        problems.append(f"ecos wrote {len(data)} rows, expected {C_HOST_STEPS + 1}")
    for j, var in enumerate(info.outputs):
        column = f"instance::{var.name}"
        if column not in data.dtype.names:
            problems.append(f"ecos wrote no column for output {var.name}")
            continue
        for k, (row, got) in enumerate(zip(reference, data[column])):
            want = row[j]
            # Ecos prints Reals with six decimals ("%f").
            tol = 5e-7 + 1e-12 + 4e-16 * abs(want) if var.type == "Real" else 0.0
            if not (abs(float(got) - want) <= tol or (math.isnan(want) and math.isnan(float(got)))):
                problems.append(f"{var.name} at step {k}: ecos {float(got)!r}, fmpy {want!r}")
                break
    return Outcome(FAILED if problems else OK, problems)


# ---------------------------------------------------------------- front door
def check_fmu(path, *, c_host: bool = True, timeout: float = 600.0,
              outcomes: Optional[Dict[str, Outcome]] = None) -> List[Problem]:
    """Run every check of :data:`CHECKS` on one FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file (ours or a third party's).
    c_host : bool
        Run the FMU in the hosts other than fmpy (Ecos, libcosim, our C
        host; each skipped anyway when it is not installed).
    timeout : float
        Seconds allowed for the child process and for the Ecos run each.
    outcomes : dict, optional
        Filled with one :class:`Outcome` per check (for the table).

    Returns
    -------
    list of Problem
        Empty when the FMU passes; skipped checks are not problems.
    """
    path = Path(path)
    outcomes = {} if outcomes is None else outcomes
    for name in CHECKS:
        outcomes[name] = Outcome()
    outcomes["validate"] = _check_validate(path)
    try:
        info = read_info(path)
    except ValueError as exc:
        # one problem, not one per check: validate already failed on the same file
        if outcomes["validate"].status != FAILED:
            outcomes["validate"] = Outcome(FAILED, [str(exc)])
        for name in ("units",) + DYNAMIC + OTHER_HOSTS:
            outcomes[name] = Outcome(NOT_RUN, note="the modelDescription cannot be read")
        return _problems(path, outcomes)
    outcomes["units"] = _check_units(info)
    if info.model_identifier is None:
        for name in DYNAMIC + OTHER_HOSTS:
            outcomes[name] = Outcome(SKIPPED, note="no Co-Simulation interface")
        return _problems(path, outcomes)

    results, crash = _run_child(path, timeout)
    reference = None
    for name in DYNAMIC:
        item = results.get(name)
        if item is None:
            outcomes[name] = Outcome(NOT_RUN, note=crash or "not run")
        elif "skipped" in item:
            outcomes[name] = Outcome(SKIPPED, note=item["skipped"])
        elif name == "fmpy" and "reference" in item:
            reference = item["reference"]
            outcomes[name] = Outcome(OK)
        else:
            problems = item.get("problems", [])
            outcomes[name] = Outcome(FAILED if problems else OK, problems)
    for host in OTHER_HOSTS:
        if crash:
            outcomes[host] = Outcome(NOT_RUN, note=f"the fmpy run it is compared with crashed: {crash}")
        elif not c_host:
            outcomes[host] = Outcome(SKIPPED, note="switched off")
        elif reference is None:
            outcomes[host] = Outcome(NOT_RUN, note="no fmpy run to compare with")
        else:
            if info.fmi == 3:
                from .check3 import RUN_HOST3 as run_host
            else:
                run_host = _RUN_HOST
            outcomes[host] = run_host[host](path, info, reference, timeout)
    return _problems(path, outcomes)


def _real_outputs(info: Info) -> List[Tuple[int, Var]]:
    """The Real outputs with their column in the reference rows (the hosts read Reals)."""
    return [(j, v) for j, v in enumerate(info.outputs) if v.type == "Real"]


def _linux_binary(path: Path, info: Info) -> bool:
    with zipfile.ZipFile(path) as z:
        return f"binaries/linux64/{info.model_identifier}.so" in z.namelist()


def _unavailable(host: str, path: Path, info: Info) -> Optional[Outcome]:
    """The skip of a host that is not installed or cannot load this FMU; None when it can run it."""
    from . import hosts

    found = hosts.find_hosts()[host]
    if not found.found:
        return Outcome(SKIPPED, note=f"not found: {found.detail}")
    if not _linux_binary(path, info):
        return Outcome(SKIPPED, note="the FMU has no linux64 binary")
    return None


def _compared(host: str, run, reference: List[list], info: Info, timeout: float, **how) -> Outcome:
    """``run(names, vrs)`` gives the host's rows of the Real outputs; compare them with fmpy's."""
    from . import hosts

    columns = _real_outputs(info)
    names = [v.name for _, v in columns]
    try:
        rows = run(names, [v.vr for _, v in columns])
    except subprocess.TimeoutExpired:
        return Outcome(FAILED, [f"{host} did not finish within {timeout:g} s"])
    except RuntimeError as exc:
        return Outcome(FAILED, [str(exc)])
    reals = [[row[j] for j, _ in columns] for row in reference]
    problems = hosts.compare(host, reals, rows, names, **how)
    return Outcome(FAILED if problems else OK, problems)


def _check_libcosim(path: Path, info: Info, reference: List[list], timeout: float) -> Outcome:
    from ..engine.libcosim import to_nanoseconds
    from . import hosts

    skip = _unavailable("libcosim", path, info)
    if skip is not None:
        return skip
    if info.start_time != 0.0:
        return Outcome(SKIPPED, note=f"libcosimpy starts every run at t = 0, the FMU at {info.start_time!r}")
    try:
        to_nanoseconds(info.step_size)
    except ValueError as exc:
        return Outcome(SKIPPED, note=str(exc))
    # libcosim's observer has values only after a step: its rows are reference rows 1..N
    return _compared("libcosim", lambda names, vrs: hosts.run_in_libcosim(path, info.step_size, C_HOST_STEPS, names,
                                                                          timeout),
                     reference, info, timeout, first_row=1, rtol=hosts.LIBCOSIM_RTOL)


def _check_our_c_host(path: Path, info: Info, reference: List[list], timeout: float) -> Outcome:
    from fmpy import extract

    from . import hosts

    skip = _unavailable("c", path, info)
    if skip is not None:
        return skip
    with tempfile.TemporaryDirectory(prefix="flexcosim_c_host_") as tmp:
        def run(names, vrs):
            runner = hosts.compile_runner(Path(tmp))
            unzipdir = extract(str(path), unzipdir=str(Path(tmp) / "fmu"))
            return hosts.run_in_c_host(runner, unzipdir, info.model_identifier, info.guid, info.start_time,
                                       info.step_size, C_HOST_STEPS, vrs, timeout)

        return _compared("the C host", run, reference, info, timeout)


_RUN_HOST = {"ecos": _check_ecos, "libcosim": _check_libcosim, "c-host": _check_our_c_host}


def _problems(path: Path, outcomes: Dict[str, Outcome]) -> List[Problem]:
    return [Problem(path.name, name, msg) for name in CHECKS for msg in outcomes[name].problems]


def format_table(columns: Sequence[str], outcomes: Sequence[Dict[str, Outcome]]) -> str:
    """The check x FMU table, one row per check, one column per FMU."""
    def cell(o: Outcome) -> str:
        return f"FAIL ({len(o.problems)})" if o.status == FAILED else o.status

    first = max(len("check"), *(len(c) for c in CHECKS))
    widths = [max(len(c), 9) for c in columns]
    lines = ["  ".join([f"{'check':<{first}}"] + [f"{c:<{w}}" for c, w in zip(columns, widths)]).rstrip()]
    lines.append("  ".join(["-" * first] + ["-" * w for w in widths]))
    for name in CHECKS:
        lines.append("  ".join([f"{name:<{first}}"] + [f"{cell(o[name]):<{w}}" for o, w in
                                                       zip(outcomes, widths)]).rstrip())
    return "\n".join(lines)


def check_fmus(paths: Iterable, *, out: TextIO = None, c_host: bool = True,
               timeout: float = 600.0) -> List[Problem]:
    """Check several FMUs; print the table, one line per problem and per skipped check.

    Parameters
    ----------
    paths : iterable of path-like
    out : text stream, optional
        Where to print (default: standard output).
    c_host, timeout
        As for :func:`check_fmu`.

    Returns
    -------
    list of Problem
    """
    out = sys.stdout if out is None else out
    paths = [Path(p) for p in paths]
    all_outcomes, problems = [], []
    for path in paths:
        outcomes: Dict[str, Outcome] = {}
        problems += check_fmu(path, c_host=c_host, timeout=timeout, outcomes=outcomes)
        all_outcomes.append(outcomes)
    names = [p.stem for p in paths]
    print(format_table(names, all_outcomes), file=out)
    if c_host:
        from .hosts import find_hosts, format_hosts

        print(format_hosts(find_hosts()), file=out)
    for name, outcomes in zip(names, all_outcomes):
        for check in CHECKS:
            o = outcomes[check]
            if o.status in (SKIPPED, NOT_RUN) and o.note:
                print(f"note: {name}: {check} {o.status}: {o.note}", file=out)
    for problem in problems:
        print(f"problem: {problem}", file=out)
    print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''} in {len(paths)} FMU"
          f"{'s' if len(paths) != 1 else ''}", file=out)
    return problems


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        _child_main(sys.argv[2])
    else:
        sys.exit(min(255, len(check_fmus(sys.argv[1:]))))
