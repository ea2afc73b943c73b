"""The checks that load the FMU's binary, run in a child process (``python -m cosim.tools.check --child FMU``).

``dependencies``
    the ``ModelStructure`` matches behaviour: at several communication
    points, perturbing one input changes exactly the outputs declared
    dependent on it (the union over runs with each Boolean parameter at its
    start value and flipped, since a switch may disable an input), and
    setting the input back restores the outputs. FMI 3.0 declares
    dependencies between arrays: an output array depends on an input array
    when some element of one moves some element of the other.
``state``
    get/set FMU state: a replay from a saved state is bit-exact.
``serialize``
    serialize/deserialize FMU state: a second instance restored from the
    bytes replays bit-exact.
``reset``
    after a reset (of an instance run with a changed parameter) a run equals
    a fresh instance's run bit for bit.
``fmpy``
    the reference run the other hosts are compared with: outputs after
    initialisation and after each of :data:`HOST_STEPS` steps, inputs at
    their start values.

Each check prints one tagged JSON line, so that an FMU that crashes the
child loses only the check it crashed in.
"""
from __future__ import annotations

import contextlib
import json
import logging
import shutil
import tempfile
from typing import Dict, List

from ...fmi.naming import split_element
from .driver import CheckedInstance, FmiCallError, bits, perturbed, point, run_rows, signal
from .info import Info, read_info
from .outcome import DYNAMIC

#: Communication steps of the runs the dynamic checks compare.
WARMUP_STEPS = 300
REPLAY_STEPS = 40
HOST_STEPS = 100
#: Input swings of the dependency probe: the check's signal, then smaller ones for the
#: dependencies it did not see. A model can saturate at large inputs (a sigmoid layer
#: fed with torques gives exactly 1.0), which hides a dependency that holds elsewhere.
PROBE_AMPLITUDES = (0.5, 0.05, 0.005)
CHILD_TAG = "@@check "


def _first_difference(a: List[list], b: List[list], names, k0: int, info: Info) -> str:
    for r, (ra, rb) in enumerate(zip(a, b)):
        for name, x, y in zip(names, ra, rb):
            if bits([[x]]) != bits([[y]]):
                return f"{name} at t = {point(info, k0 + r)!r}: {x!r} then {y!r}"
    return "row counts differ"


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
                        other = perturbed(u[var.name], var)
                        if other is None:
                            continue
                        inst.set({var.name: other})
                        y1 = inst.get(outputs)
                        inst.set({var.name: u[var.name]})
                        y2 = inst.get(outputs)
                        for o, a, b in zip(outputs, y0, y1):
                            if bits([[a]]) != bits([[b]]):
                                observed[o].add(var.name)
                        if bits([y2]) != bits([y0]):
                            bad = [o for o, a, b in zip(outputs, y0, y2) if bits([[a]]) != bits([[b]])]
                            problems.append(f"setting {var.name} back to {u[var.name]!r} at t = "
                                            f"{point(info, k)!r} does not restore {', '.join(bad)}")
                inst.step(k)
        finally:
            inst.free()


def _base(name: str) -> str:
    """The array an FMI 3.0 element belongs to (``q`` for ``q[1]``)."""
    split = split_element(name)
    return name if split is None else split[0]


def _dependencies(info: Info, unzipdir: str, fresh) -> List[str]:
    """The dependency check, by scalar (FMI 2.0) or by array (FMI 3.0); see the module docstring."""
    outputs = [v.name for v in info.outputs]
    if not outputs:
        return []
    level = _base if info.fmi == 3 else (lambda name: name)
    inputs = list(dict.fromkeys(level(v.name) for v in info.inputs))
    problems: List[str] = []
    observed = {o: set() for o in outputs}
    points = sorted({0, 1, WARMUP_STEPS // 2, WARMUP_STEPS - 1})
    configs: List[Dict[str, object]] = [{}] + [{b.name: not bool(b.start)} for b in info.switches]

    def compared():
        seen, declared = {}, {}
        for o in outputs:
            seen.setdefault(level(o), set()).update(level(n) for n in observed[o])
            deps = info.dependencies.get(o, None)
            declared[level(o)] = None if deps is None else {level(n) for n in deps} & set(inputs)
        return seen, declared

    for amplitude in PROBE_AMPLITUDES:
        seen, declared = compared()
        if amplitude != PROBE_AMPLITUDES[0] and not any(d is not None and d - seen[o] for o, d in declared.items()):
            break
        _probe(info, fresh, configs, points, amplitude, observed, problems)
    seen, declared = compared()
    if info.fmi == 3:
        how = "perturbing their elements at"
        tried = f"{len(points)} communication points"
    else:
        how = "perturbing them at"
        switches = f" (also with {', '.join(b.name for b in info.switches)} flipped)" if info.switches else ""
        tried = (f"{len(points)} communication points{switches}, with input swings of "
                 f"{', '.join(f'{a:g}' for a in PROBE_AMPLITUDES)},")
    for o, d in declared.items():
        declared_set = set(inputs) if d is None else d
        extra = sorted(seen[o] - declared_set, key=inputs.index)
        if extra:
            problems.append(f"{o} changes when {', '.join(extra)} change at a communication point, "
                            "but ModelStructure does not declare it dependent on them")
        never = sorted(declared_set - seen[o], key=inputs.index) if d is not None else []
        if never:
            problems.append(f"{o} is declared dependent on {', '.join(never)}, but {how} {tried} never changed it")
    return problems


@contextlib.contextmanager
def _initialised(fresh, name: str):
    """A fresh instance ``name``, initialised with its start values, freed afterwards."""
    inst = fresh(name)
    try:
        inst.init()
        yield inst
    finally:
        inst.free()


def _warmed_up(inst: CheckedInstance):
    """Run ``inst`` through the warm-up and return its saved state."""
    run_rows(inst, 0, WARMUP_STEPS)
    return inst.fmi("get_state")


def _state(info: Info, unzipdir: str, fresh) -> List[str]:
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "state") as inst:
        saved = _warmed_up(inst)
        first = run_rows(inst, WARMUP_STEPS, REPLAY_STEPS)
        inst.fmi("set_state", saved)
        again = run_rows(inst, WARMUP_STEPS, REPLAY_STEPS)
        inst.fmi("free_state", saved)
    if bits(first) != bits(again):
        return [f"the replay after {inst.instance.c_name('set_state')} differs: "
                + _first_difference(first, again, names, WARMUP_STEPS, info)]
    return []


def _serialize(info: Info, unzipdir: str, fresh) -> List[str]:
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "serialize_a") as a:
        saved = _warmed_up(a)
        blob = a.fmi("serialize_state", saved)
        a.fmi("free_state", saved)
        first = run_rows(a, WARMUP_STEPS, REPLAY_STEPS)
    with _initialised(fresh, "serialize_b") as b:
        restored = b.fmi("deserialize_state", blob)
        b.fmi("set_state", restored)
        b.fmi("free_state", restored)
        again = run_rows(b, WARMUP_STEPS, REPLAY_STEPS)
    if bits(first) != bits(again):
        return [f"a second instance restored from the {len(blob)} serialized bytes replays differently: "
                + _first_difference(first, again, names, WARMUP_STEPS, info)]
    return []


def _changed_parameter(info: Info) -> Dict[str, object]:
    """One admissible non-start value of a Real parameter (to see that a reset forgets it)."""
    for var in info.variables:
        if var.causality == "parameter" and var.type == "Real" and var.start is not None:
            other = perturbed(float(var.start), var)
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
            inst.fmi("reset_library")
            inst.init()
        run_rows(inst, 0, WARMUP_STEPS // 2)
        inst.fmi("reset_library")
        inst.init()
        again = run_rows(inst, 0, WARMUP_STEPS)
    finally:
        inst.free()
    if bits(expected) != bits(again):
        return [f"a run after {inst.instance.c_name('reset_library')}{note} differs from a fresh instance's: "
                + _first_difference(expected, again, names, 0, info)]
    return []


def _host_reference(info: Info, unzipdir: str, fresh) -> List[list]:
    """What every host should give: outputs after initialisation and after each step, inputs at start."""
    names = [v.name for v in info.outputs]
    with _initialised(fresh, "host_reference") as inst:
        rows = [inst.get(names)]
        for k in range(HOST_STEPS):
            inst.step(k)
            rows.append(inst.get(names))
    return rows


BODIES = {"dependencies": _dependencies, "state": _state, "serialize": _serialize, "reset": _reset,
          "fmpy": _host_reference}


def skip_reason(info: Info, name: str) -> str:
    """Why the check ``name`` does not apply to this FMU ('' when it does)."""
    flag = "canGetAndSetFMUstate" if info.fmi == 2 else "canGetAndSetFMUState"
    if name == "state" and not info.can_get_set_state:
        return f"{flag} is not true"
    if name == "serialize" and not info.can_serialize:
        return f"{'canSerializeFMUstate' if info.fmi == 2 else 'canSerializeFMUState'} is not true"
    return ""


def child_main(path: str) -> None:
    """Run the dynamic checks of one FMU; print one tagged JSON line per check (child process)."""
    from fmpy import extract

    # the FMU's messages are in the checks' problems; stderr is kept for a crash's last words
    logging.getLogger("cosim.engine.master").addHandler(logging.NullHandler())
    logging.getLogger("cosim.engine.master").propagate = False
    info = read_info(path)
    unzipdir = extract(path, unzipdir=tempfile.mkdtemp(prefix="flexcosim_check_fmu_"))
    made = [0]

    def fresh(name):
        made[0] += 1
        return CheckedInstance(info, unzipdir, f"{name}_{made[0]}")

    try:
        for name in DYNAMIC:
            print(f"{CHILD_TAG}{json.dumps({'begin': name})}", flush=True)
            result: Dict[str, object] = {"check": name}
            reason = skip_reason(info, name)
            if reason:
                result["skipped"] = reason
            else:
                try:
                    value = BODIES[name](info, unzipdir, fresh)
                    if name == "fmpy":
                        result["reference"] = [[float(x) for x in row] for row in value]
                    else:
                        result["problems"] = value
                except FmiCallError as exc:
                    result["problems"] = [str(exc)]
                except Exception as exc:  # a broken FMU must not hide the other checks
                    result["problems"] = [f"{type(exc).__name__}: {exc}"]
            print(f"{CHILD_TAG}{json.dumps(result)}", flush=True)
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
