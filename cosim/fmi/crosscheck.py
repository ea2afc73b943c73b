"""FMI cross-check artefacts for the project's FMUs.

Following the rules of the FMI cross-check repository, ``flexcosim build``
writes beside each ``<Model>.fmu``

``<Model>_in.csv``
    the input signals: a quoted header with ``"time"`` first, then one row at
    the start and one at the end of each block over which the inputs are
    held (the repeated time at a block edge is an input event for the
    importer);
``<Model>_ref.csv``
    the reference outputs: ``"time"`` and at most nine outputs, one row per
    communication point;
``<Model>_ref.opt``
    ``StartTime``, ``StopTime``, ``StepSize`` and ``RelTol``.

The inputs exercise each FMU: open-loop torques that make the plant slide,
stick and reverse; a measured arm trajectory for the controllers. The
reference is computed by the FMU's model class run in this process (the
model core the FMU bundles, without its FMI layer) with an importer's
timing: inputs set at each communication point, then ``doStep``, then the
outputs read, as ``fmpy.simulate_fmu`` does.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Dict, List, Sequence, Tuple

from .atomic import write_text
from .naming import split_element
from .specs import FmuSpec, adapter_class

#: Length of the cross-check runs [s] (short: every build writes them).
STOP_TIME = 2.0
#: Relative tolerance written to ``_ref.opt``.
REL_TOL = 1e-4
#: Outputs in ``_ref.csv`` besides time (the rules allow ten columns).
MAX_OUTPUTS = 9


def _base(name: str) -> Tuple[str, int]:
    """``"dq[2]"`` -> ``("dq", 2)``; an unindexed name gets index 1."""
    split = split_element(name)
    return (name, 1) if split is None else (split[0], split[1][0])


def _torque(name: str, t: float) -> float:
    # Piecewise values from the block start: large enough that both plant
    # joints break away, slide, stick and reverse within two seconds.
    base, i = _base(name)
    if base != "tau":
        return 0.0  # load disturbances stay zero
    return 60.0 * math.sin(18.0 * t) + 10.0 if i == 1 else 45.0 * math.cos(26.0 * t)


def _measured(name: str, t: float) -> float:
    # A smooth arm motion as a controller would see it: link angles and
    # rates, motor angles a small joint deflection away, and an external
    # reference near the link motion (used only with external_reference).
    base, i = _base(name)
    w, a, phase = 1.1 + 0.4 * i, 0.6 / i, 0.7 * i
    q = a * math.sin(w * t + phase)
    dq = a * w * math.cos(w * t + phase)
    d = 0.02 * math.sin(9.0 * t + i)
    dd = 0.18 * math.cos(9.0 * t + i)
    table = {"q": q, "dq": dq, "qf": q + d, "dqf": dq + dd,
             "qd": 1.1 * q, "dqd": 1.1 * dq, "ddqd": -1.1 * a * w * w * math.sin(w * t + phase)}
    return table.get(base, 0.0)


def _generic(start: float) -> Callable[[str, float], float]:
    def signal(name: str, t: float) -> float:
        return start + 0.5 * max(1.0, abs(start)) * math.sin(3.0 * t + len(name))
    return signal


def choose_inputs(adapter) -> Tuple[List[str], Dict[str, Callable[[str, float], float]], float]:
    """The Real inputs an FMU's cross-check drives, how, and the hold time.

    Parameters
    ----------
    adapter : type
        The FMU's model class (:class:`~cosim.fmi.adapter.FmuAdapter` subclass).

    Returns
    -------
    names : list of str
        Input names, in value-reference order.
    signals : dict of str to callable
        ``f(name, t)`` for each input, sampled at the start of each block.
    block : float
        Hold time of each input value [s].
    """
    inputs = [v for v in adapter.VARIABLES if v.causality == "input" and v.type == "Real"]
    names = [v.name for v in inputs]
    bases = {_base(n)[0] for n in names}
    signals: Dict[str, Callable[[str, float], float]] = {}
    if {"q", "dq"} <= bases:
        block = 0.01  # a controller's measurements: a sampled trajectory
    elif "tau" in bases:
        block = 0.05  # a plant: torque blocks
    else:
        block = 0.02
    for var in inputs:
        base = _base(var.name)[0]
        if {"q", "dq"} <= bases and base in ("q", "dq", "qf", "dqf", "qd", "dqd", "ddqd"):
            signals[var.name] = _measured
        elif base in ("tau", "tau_load"):
            signals[var.name] = _torque
        else:
            signals[var.name] = _generic(float(var.start))
    return names, signals, block


def input_table(spec: FmuSpec, stop_time: float = STOP_TIME) -> Tuple[List[str], List[Tuple[float, ...]]]:
    """Rows of ``<Model>_in.csv``: time and inputs, two rows per hold block.

    Block edges are communication points (multiples of the step size), so an
    importer that steps on the FMU's grid holds each value over whole steps.

    Returns
    -------
    names : list of str
        ``"time"`` and the inputs.
    rows : list of tuple of float
    """
    names, signals, block = choose_inputs(adapter_class(spec))
    h = spec.step_size
    per_block = max(1, round(block / h))
    steps = round(stop_time / h)
    rows = []
    for k0 in range(0, steps, per_block):
        k1 = min(k0 + per_block, steps)
        t0 = k0 * h
        u = tuple(signals[n](n, t0) for n in names)
        rows.append((t0, *u))
        rows.append((k1 * h, *u))
    return ["time"] + names, rows


def reference(spec: FmuSpec, stop_time: float = STOP_TIME):
    """Simulate the FMU's model in this process over the cross-check inputs.

    Returns
    -------
    names : list of str
        ``"time"`` and the recorded outputs.
    rows : list of tuple of float
        One row per communication point, ``t = 0 .. stop_time``.

    Raises
    ------
    RuntimeError
        If the model logs an error (a bad input signal, a diverging run).
    """
    cls = adapter_class(spec)
    in_names, in_rows = input_table(spec, stop_time)
    in_names = in_names[1:]
    vr = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    outputs = [v.name for v in cls.VARIABLES if v.causality == "output" and v.type == "Real"][:MAX_OUTPUTS]
    h = spec.step_size
    steps = round(stop_time / h)
    per_block = round((in_rows[1][0] - in_rows[0][0]) / h)
    slave = cls(instance_name="crosscheck")

    def fail_on_error():
        errors = [m.msg for m in slave.log_queue if int(m.status) >= 3]
        if errors:
            raise RuntimeError(f"{spec.model_identifier} cross-check run failed: {errors[0]}")

    in_vr = [vr[n] for n in in_names]
    out_vr = [vr[n] for n in outputs]
    slave.setup_experiment(0.0, stop_time, None)
    slave.enter_initialization_mode()
    if in_vr:
        slave.set_real(in_vr, list(in_rows[0][1:]))
    slave.exit_initialization_mode()
    rows = [(0.0, *slave.get_real(out_vr))]
    for k in range(steps):
        # Row 2b of block b starts at k = b * per_block: the value after the edge.
        u = in_rows[2 * (k // per_block)][1:]
        if in_vr:
            slave.set_real(in_vr, list(u))
        slave.do_step(k * h, h)
        rows.append(((k + 1) * h, *slave.get_real(out_vr)))
        fail_on_error()
    fail_on_error()
    return ["time"] + outputs, rows


def _write_csv(path: Path, names: Sequence[str], rows) -> None:
    # repr() gives the shortest text that reads back as the same double.
    lines = [",".join(f'"{n}"' for n in names)]
    lines += [",".join(repr(float(x)) for x in row) for row in rows]
    write_text(path, "\n".join(lines) + "\n")


def write_crosscheck(spec: FmuSpec, fmu_path, stop_time: float = STOP_TIME) -> List[Path]:
    """Write ``<Model>_in.csv``, ``<Model>_ref.csv`` and ``<Model>_ref.opt`` beside an FMU.

    Parameters
    ----------
    spec : FmuSpec
        What the FMU was built from.
    fmu_path : path-like
        The built ``<Model>.fmu``; the files go into its folder.
    stop_time : float

    Returns
    -------
    list of pathlib.Path
        The files written (no input file for an FMU without Real inputs).
    """
    folder = Path(fmu_path).parent
    mid = spec.model_identifier
    written = []
    in_names, in_rows = input_table(spec, stop_time)
    if len(in_names) > 1:
        _write_csv(folder / f"{mid}_in.csv", in_names, in_rows)
        written.append(folder / f"{mid}_in.csv")
    names, rows = reference(spec, stop_time)
    _write_csv(folder / f"{mid}_ref.csv", names, rows)
    opt = folder / f"{mid}_ref.opt"
    write_text(opt, f"StartTime, 0.0\nStopTime, {stop_time!r}\nStepSize, {spec.step_size!r}\n"
                   f"RelTol, {REL_TOL!r}\n")
    return written + [folder / f"{mid}_ref.csv", opt]
