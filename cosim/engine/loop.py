"""In-process sampled-data closed loop: plant and controller objects, no FMI.

At every communication point ``t_n = t0 + n h`` (docs/model.md, section 5,
timing semantics)::

    read plant outputs q, q', qf, qf'            (no direct feedthrough)
    tau = controller.output(t_n, q, q', qf, qf') (direct feedthrough)
    record the row
    plant.step(t_n, h, tau, tau_load)            (inputs held over the step)
    controller.advance(h)                        (weights, phi, ... over the step)

A master that orders FMU calls by the declared dependencies reproduces this
loop exactly, which is what makes it the reference for the co-simulations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Dict, Iterable, Optional, Protocol, Sequence, Union

import numpy as np

PLANT_SIGNALS = ("q", "dq", "qf", "dqf")


class Plant(Protocol):
    """What the loop needs from a plant (e.g. ``plant_fmu.model.FlexibleJointArm``)."""

    q: Sequence[float]
    dq: Sequence[float]
    qf: Sequence[float]
    dqf: Sequence[float]

    def step(self, t: float, h: float, tau: Sequence[float],
             tau_load: Sequence[float] = (0.0, 0.0)) -> None: ...


class Controller(Protocol):
    """The sampled-data controller interface (e.g. ``CompositeNNController``)."""

    diagnostics: Dict[str, object]

    def output(self, t: float, q: Sequence[float], dq: Sequence[float], qf: Sequence[float],
               dqf: Sequence[float]) -> Sequence[float]: ...

    def advance(self, h: float) -> None: ...


@dataclass(frozen=True)
class Divergence:
    """Why and when a run was stopped early.

    Attributes
    ----------
    time : float
        Communication point [s] of the offending sample (the last recorded row).
    index : int
        Its step number n.
    signal : str
        Column name (``"plant.q[2]"``, ``"ctrl.tau[1]"``) or ``"plant.step"``.
    value : float
        The offending value (NaN when the plant raised).
    reason : str
    """

    time: float
    index: int
    signal: str
    value: float
    reason: str


class LoopRecord(np.ndarray):
    """Structured array of the recorded rows, plus :attr:`divergence`.

    Fields are float64: ``time`` first, then ``plant.q[1]``, ...,
    ``ctrl.tau[1]``, ..., ``ctrl.<diagnostic>[i]`` (or ``ctrl.<name>`` for a
    scalar diagnostic) in the controller's diagnostics order.
    """

    divergence: Optional[Divergence]

    def __array_finalize__(self, obj) -> None:
        self.divergence = getattr(obj, "divergence", None)

    @property
    def diverged(self) -> bool:
        return self.divergence is not None


def _columns(prefix: str, name: str, value) -> list:
    """Column names of one signal: ``prefix.name[i]`` (1-based) for a vector."""
    if isinstance(value, (tuple, list)):
        return [f"{prefix}.{name}[{i + 1}]" for i in range(len(value))]
    return [f"{prefix}.{name}"]


def run_inprocess(plant: Plant, controller: Controller, stop_time: float, step: float,
                  t0: float = 0.0,
                  tau_load: Union[Sequence[float], Callable[[float], Sequence[float]]] = (0.0, 0.0),
                  record: Optional[Iterable[str]] = None, q_bound: float = 100.0) -> LoopRecord:
    """Run the closed loop from ``t0`` to ``stop_time`` with communication step ``step``.

    The plant and controller are used in the state they are in (call their
    ``reset()`` first for a fresh run). Rows are recorded at ``t0 + n step``
    for ``n = 0 .. N`` with ``N = (stop_time - t0) / step``; the last row
    (at ``stop_time``) has the controller's output there but is not followed
    by a step.

    Parameters
    ----------
    plant : Plant
    controller : Controller
    stop_time, step, t0 : float
        ``stop_time - t0`` must be a whole number of steps (to 1e-9 relative).
    tau_load : (n,) sequence of float or callable ``t -> (n,)``
        Load disturbance ``T_L``, held over each step.
    record : iterable of str, optional
        Column names to keep (``time`` is always kept); default all.
    q_bound : float
        Stop when any ``|q_i|`` exceeds this [rad] or a signal is not finite.

    Returns
    -------
    LoopRecord
        Structured array, one row per recorded point; ``.divergence`` is None
        for a complete run, else a :class:`Divergence` (the offending row is
        the last one recorded).
    """
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"step = {step!r} must be finite and > 0")
    if not (math.isfinite(t0) and math.isfinite(stop_time)) or stop_time < t0:
        raise ValueError(f"need finite t0 <= stop_time, got t0 = {t0!r}, stop_time = {stop_time!r}")
    n_steps = int(round((stop_time - t0) / step))
    if abs(t0 + n_steps * step - stop_time) > 1e-9 * max(1.0, abs(stop_time), abs(t0)):
        raise ValueError(f"stop_time - t0 = {stop_time - t0!r} is not a whole number of steps {step!r}")
    load = tau_load if callable(tau_load) else (lambda t, held=tuple(tau_load): held)

    names = None
    keep = None
    rows = []
    divergence = None
    for n in range(n_steps + 1):
        t = t0 + n * step
        outputs = [tuple(getattr(plant, s)) for s in PLANT_SIGNALS]
        tau = tuple(controller.output(t, *outputs))
        diag = controller.diagnostics
        if names is None:
            names = ["time"]
            for s, value in zip(PLANT_SIGNALS, outputs):
                names += _columns("plant", s, value)
            names += _columns("ctrl", "tau", tau)
            for key, value in diag.items():
                names += _columns("ctrl", key, value)
            if record is not None:
                wanted = set(record)
                unknown = wanted - set(names)
                if unknown:
                    raise KeyError(f"unknown columns {sorted(unknown)}; available: {names}")
                keep = [i for i, name in enumerate(names) if i == 0 or name in wanted]
        row = [t]
        for value in outputs:
            row.extend(value)
        row.extend(tau)
        for value in diag.values():
            if isinstance(value, (tuple, list)):
                row.extend(value)
            else:
                row.append(value)
        rows.append(tuple(row) if keep is None else tuple(row[i] for i in keep))

        divergence = _check(t, n, outputs, tau, q_bound)
        if divergence is not None or n == n_steps:
            break
        try:
            plant.step(t, step, tau, load(t))
        except (ArithmeticError, ValueError) as exc:
            divergence = Divergence(t, n, "plant.step", math.nan, f"plant raised {exc!r}")
            break
        controller.advance(step)

    kept = names if keep is None else [names[i] for i in keep]
    out = np.array(rows, dtype=[(name, np.float64) for name in kept]).view(LoopRecord)
    out.divergence = divergence
    return out


def _check(t, n, outputs, tau, q_bound) -> Optional[Divergence]:
    for s, value in zip(PLANT_SIGNALS, outputs):
        for i, v in enumerate(value):
            if not math.isfinite(v):
                return Divergence(t, n, f"plant.{s}[{i + 1}]", v, "not finite")
            if s == "q" and abs(v) > q_bound:
                return Divergence(t, n, f"plant.q[{i + 1}]", v, f"|q| > {q_bound!r} rad")
    for i, v in enumerate(tau):
        if not math.isfinite(v):
            return Divergence(t, n, f"ctrl.tau[{i + 1}]", v, "not finite")
    return None
