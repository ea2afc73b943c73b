"""``flexcosim check`` on FMI 3.0 Co-Simulation FMUs.

:mod:`cosim.tools.check` runs the same checks on FMI 3.0 FMUs through this
module: the modelDescription is read into the same :class:`~cosim.tools.check.Info`,
with each array variable listed as its elements ``q[1]``, ``q[2]`` (row-major,
indices from 1, as the master names them), and :class:`Instance3` drives
fmpy's ``FMU3Slave`` behind the interface of :class:`~cosim.tools.check.Instance`,
so the dependency, state, serialize and reset checks and the fmpy run are
the FMI 2.0 ones. Of the other hosts, our C host has an FMI 3.0 program
(``cosim/fmi/native/fmi3_runner.c``); Ecos and libcosim are FMI 2.0 hosts
here and are skipped with a note.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from .check import FAILED, OK, SKIPPED, C_HOST_STEPS, FmiCallError, Info, Outcome, Var, _number, point

_KINDS = {"Float64": "Real", "Float32": "Real", "Int32": "Integer", "Int16": "Integer", "Int8": "Integer",
          "UInt32": "Integer", "UInt16": "Integer", "UInt8": "Integer", "Int64": "Integer", "UInt64": "Integer",
          "Boolean": "Boolean", "String": "String", "Enumeration": "Enumeration"}


class Var3(Var):
    """An element of an FMI 3.0 variable: ``vr`` is the variable's, ``offset`` its place in it."""

    def __init__(self, *args, offset: int = 0, size: int = 1, fmi3_type: str = "Float64", **kwargs):
        super().__init__(*args, **kwargs)
        self.offset, self.size, self.fmi3_type = offset, size, fmi3_type


def read_info3(root) -> Info:
    """The :class:`~cosim.tools.check.Info` of an FMI 3.0 modelDescription (its XML root)."""
    cs = root.find("CoSimulation")
    type_units = {t.get("name"): t.get("unit") for t in root.iter() if t.tag.endswith("Type")
                  and t.get("name") is not None}
    variables: List[Var] = []
    real_units: Dict[str, Optional[str]] = {}
    by_vr: Dict[int, List[str]] = {}
    model_vars = root.find("ModelVariables")
    sizes = {int(v.get("valueReference")): v for v in model_vars}
    for node in model_vars:
        causality = node.get("causality", "local")
        if causality == "independent":
            continue
        fmi3_type = node.tag
        kind = _KINDS.get(fmi3_type, fmi3_type)
        dims = []
        for dim in node.findall("Dimension"):
            if dim.get("start") is not None:
                dims.append(int(dim.get("start")))
            else:
                structural = sizes[int(dim.get("valueReference"))]
                dims.append(int(structural.get("start")))
        n = 1
        for d in dims:
            n *= d
        starts = (node.get("start") or "").split() if kind != "String" else [node.get("start")]
        vr = int(node.get("valueReference"))
        variability = node.get("variability", "continuous" if kind == "Real" else "discrete")
        names = []
        for k in range(n):
            if dims:
                index, rest = [], k
                for d in reversed(dims):
                    index.append(rest % d + 1)
                    rest //= d
                name = f"{node.get('name')}[{','.join(map(str, reversed(index)))}]"
            else:
                name = node.get("name")
            start = starts[k] if k < len(starts) else (starts[-1] if starts else None)
            var = Var3(name, vr, kind, causality, variability, _number(start, kind),
                       _number(node.get("min"), kind), _number(node.get("max"), kind),
                       offset=k, size=n, fmi3_type=fmi3_type)
            if kind == "Real":
                var.unit = node.get("unit") or type_units.get(node.get("declaredType"))
                real_units[name] = var.unit
            variables.append(var)
            names.append(name)
        by_vr[vr] = names
    deps: Dict[str, Optional[List[str]]] = {}
    structure = root.find("ModelStructure")
    for unknown in (structure.findall("Output") if structure is not None else []):
        text = unknown.get("dependencies")
        on = None if text is None else [n for vr in text.split() for n in by_vr.get(int(vr), [])]
        for name in by_vr.get(int(unknown.get("valueReference")), []):
            deps[name] = on
    exp = root.find("DefaultExperiment")
    start = float(exp.get("startTime", 0.0)) if exp is not None else 0.0
    step = float(exp.get("stepSize", 0.0)) if exp is not None else 0.0
    if not step > 0.0:
        stop = float(exp.get("stopTime", 0.0)) if exp is not None else 0.0
        step = (stop - start) / 1000.0 if stop > start else 1e-3
    units = [u.get("name") for u in root.iter("Unit")]
    flag = lambda name: cs is not None and cs.get(name) == "true"
    return Info(root.get("modelName", ""), root.get("instantiationToken", ""),
                cs.get("modelIdentifier") if cs is not None else None, variables, deps, start, step,
                flag("canGetAndSetFMUState"), flag("canSerializeFMUState"), units, real_units, fmi=3)


class _Slave3:
    """The FMI 2.0 names of fmpy's FMU3Slave state and reset calls, for the shared checks."""

    def __init__(self, slave):
        self._s = slave

    def getFMUstate(self):
        return self._s.getFMUState()

    def setFMUstate(self, state):
        return self._s.setFMUState(state)

    def freeFMUstate(self, state):
        return self._s.freeFMUState(state)

    def serializeFMUstate(self, state):
        return self._s.serializeFMUState(state)

    def deSerializeFMUstate(self, blob):
        return self._s.deserializeFMUState(blob)

    def reset(self):
        return self._s.reset()


class Instance3:
    """One FMI 3.0 instance driven through fmpy's FMU3Slave, as :class:`~cosim.tools.check.Instance` is."""

    def __init__(self, info: Info, unzipdir: str, name: str):
        from fmpy.fmi3 import FMU3Slave

        self.info = info
        self.messages: list = []
        self._fmu = FMU3Slave(guid=info.guid, unzipDirectory=unzipdir, modelIdentifier=info.model_identifier,
                              instanceName=name)
        self._fmu.instantiate(loggingOn=False, logMessage=self._log)
        self.slave = _Slave3(self._fmu)
        self._by_name = {v.name: v for v in info.variables}
        # every element's last value: an array is always set whole
        self._values = {v.name: v.start for v in info.variables}

    def _log(self, env, status, category, message):
        self.messages.append((status, message.decode("utf-8", "replace") if message else ""))

    def call(self, what: str, fn, *args):
        """Run an fmpy call; raise :class:`~cosim.tools.check.FmiCallError` naming the FMU's last message."""
        from fmpy.fmi1 import FMICallException

        seen = len(self.messages)
        try:
            return fn(*args)
        except FMICallException as exc:
            logged = "; ".join(m for _, m in self.messages[seen:]) or "no message logged"
            raise FmiCallError(f"{what} returned status {exc.status}: {logged}") from None

    def init(self, values: Optional[Dict[str, object]] = None) -> None:
        s = self._fmu
        self.call("fmi3EnterInitializationMode", lambda: s.enterInitializationMode(startTime=self.info.start_time))
        if values:
            self.set(values)
        self.call("fmi3ExitInitializationMode", s.exitInitializationMode)

    def _groups(self, names) -> Dict[Tuple[str, int], List[Var3]]:
        groups: Dict[Tuple[str, int], List[Var3]] = {}
        for name in names:
            var = self._by_name[name]
            groups.setdefault((var.fmi3_type, var.vr), []).append(var)
        return groups

    def set(self, values: Dict[str, object]) -> None:
        self._values.update(values)
        setters = {"Float64": self._fmu.setFloat64, "Int32": self._fmu.setInt32, "Boolean": self._fmu.setBoolean,
                   "String": self._fmu.setString}
        for (fmi3_type, vr), _ in self._groups(values).items():
            elements = [v for v in self.info.variables if v.vr == vr]
            whole = [self._values[v.name] for v in elements]
            self.call(f"fmi3Set{fmi3_type}({elements[0].name.split('[')[0]})", setters[fmi3_type], [vr], whole)

    def get(self, names: Sequence[str]) -> List[object]:
        getters = {"Float64": self._fmu.getFloat64, "Int32": self._fmu.getInt32, "Boolean": self._fmu.getBoolean,
                   "String": self._fmu.getString}
        out = {}
        for (fmi3_type, vr), members in self._groups(names).items():
            size = members[0].size
            if fmi3_type == "String":
                values = self.call("fmi3GetString", getters[fmi3_type], [vr])
            else:
                values = self.call(f"fmi3Get{fmi3_type}", getters[fmi3_type], [vr], size)
            for v in members:
                out[v.name] = bool(values[v.offset]) if v.type == "Boolean" else values[v.offset]
        return [out[n] for n in names]

    def step(self, k: int) -> None:
        t, h = point(self.info, k), self.info.step_size
        self.call(f"fmi3DoStep(t = {t!r})", self._fmu.doStep, t, h)

    def free(self) -> None:
        from fmpy.fmi1 import FMICallException

        try:
            self._fmu.terminate()
        except FMICallException:
            pass
        self._fmu.freeInstance()


def _linux_binary3(path: Path, info: Info) -> bool:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return f"binaries/x86_64-linux/{info.model_identifier}.so" in z.namelist()


def _fmi2_only(path: Path, info: Info, reference, timeout: float) -> Outcome:
    return Outcome(SKIPPED, note="an FMI 2.0 host here; the FMU is FMI 3.0")


def _check_c_host3(path: Path, info: Info, reference: List[list], timeout: float) -> Outcome:
    """Our FMI 3.0 C host (fmi3_runner): bit-exact against fmpy's run."""
    import subprocess

    from fmpy import extract

    from . import hosts
    from .hosts3 import compile_runner3, run_in_c_host3

    found = hosts.find_hosts()["c"]
    if not found.found:
        return Outcome(SKIPPED, note=f"not found: {found.detail}")
    if not _linux_binary3(path, info):
        return Outcome(SKIPPED, note="the FMU has no x86_64-linux binary")
    outputs = info.outputs
    columns = [(j, v) for j, v in enumerate(outputs) if v.type == "Real" and v.fmi3_type == "Float64"]
    arrays = list(dict.fromkeys((v.vr, v.size) for _, v in columns))
    with tempfile.TemporaryDirectory(prefix="flexcosim_c_host3_") as tmp:
        try:
            runner = compile_runner3(Path(tmp))
            unzipdir = extract(str(path), unzipdir=str(Path(tmp) / "fmu"))
            rows = run_in_c_host3(runner, unzipdir, info.model_identifier, info.guid, info.start_time,
                                  info.step_size, C_HOST_STEPS, arrays, timeout)
        except subprocess.TimeoutExpired:
            return Outcome(FAILED, [f"the C host did not finish within {timeout:g} s"])
        except RuntimeError as exc:
            return Outcome(FAILED, [str(exc)])
    # the runner prints every element of each array; keep the outputs' columns
    position, at = {}, 0
    for vr, size in arrays:
        position[vr] = at
        at += size
    picked = [[row[position[v.vr] + v.offset] for _, v in columns] for row in rows]
    reals = [[row[j] for j, _ in columns] for row in reference]
    problems = hosts.compare("the C host", reals, picked, [v.name for _, v in columns])
    return Outcome(FAILED if problems else OK, problems)


def _base(name: str) -> str:
    return name.split("[")[0]


def _dependencies3(info: Info, unzipdir: str, fresh) -> List[str]:
    """The dependency check at the level FMI 3.0 declares it: array variables, not their elements.

    Every element is perturbed as for FMI 2.0 (:func:`cosim.tools.check._probe`);
    an output array depends on an input array when some element of one moves
    some element of the other.
    """
    from .check import PROBE_AMPLITUDES, WARMUP_STEPS, _probe

    outputs = [v.name for v in info.outputs]
    if not outputs:
        return []
    inputs = [v.name for v in info.inputs]
    in_arrays = list(dict.fromkeys(_base(n) for n in inputs))
    problems: List[str] = []
    observed = {o: set() for o in outputs}
    points = sorted({0, 1, WARMUP_STEPS // 2, WARMUP_STEPS - 1})
    configs: List[Dict[str, object]] = [{}] + [{b.name: not bool(b.start)} for b in info.switches]

    def arrays():
        seen, declared = {}, {}
        for o in outputs:
            seen.setdefault(_base(o), set()).update(_base(n) for n in observed[o])
            deps = info.dependencies.get(o, None)
            declared[_base(o)] = None if deps is None else {_base(n) for n in deps} & set(in_arrays)
        return seen, declared

    for amplitude in PROBE_AMPLITUDES:
        seen, declared = arrays()
        if amplitude != PROBE_AMPLITUDES[0] and not any(d is not None and d - seen[o] for o, d in declared.items()):
            break
        _probe(info, fresh, configs, points, amplitude, observed, problems)
    seen, declared = arrays()
    for o, d in declared.items():
        declared_set = set(in_arrays) if d is None else d
        extra = sorted(seen[o] - declared_set, key=in_arrays.index)
        if extra:
            problems.append(f"{o} changes when {', '.join(extra)} change at a communication point, "
                            "but ModelStructure does not declare it dependent on them")
        never = sorted(declared_set - seen[o], key=in_arrays.index) if d is not None else []
        if never:
            problems.append(f"{o} is declared dependent on {', '.join(never)}, but perturbing their elements at "
                            f"{len(points)} communication points never changed it")
    return problems


def dynamic_bodies3() -> dict:
    """The child's check bodies for an FMI 3.0 FMU: the FMI 2.0 ones but the dependency check."""
    from .check import _DYNAMIC_BODIES

    return {**_DYNAMIC_BODIES, "dependencies": _dependencies3}


RUN_HOST3 = {"ecos": _fmi2_only, "libcosim": _fmi2_only, "c-host": _check_c_host3}

__all__ = ["read_info3", "Instance3", "RUN_HOST3", "dynamic_bodies3"]
