"""The study simulator: many closed loops of the two-link arm at once, compiled and in parallel.

A study runs the same loop (the paper's two-link plant with stick/slip, a controller, a
reference, measurement noise) for many configurations and family members over long horizons.
Through the FMUs or the in-process loop (:func:`cosim.engine.loop.run_inprocess`) every
communication step costs a few Python calls per model; here a whole run of a configuration is one
compiled call (:mod:`cosim.experiments._studysim_kernels`) and the configurations of a batch share
the cores (numba's ``prange``).

What it runs is what the in-process loop runs, in the same order (docs/model.md, section 5,
"Timing semantics"; the default Gauss-Seidel master reproduces it): at each communication point
read the plant's outputs (plus the noise of
:class:`~cosim.experiments.longrun.NoisyMeasurement`, drawn from the same generator in the same
order), sample the controller, step the plant over ``h`` with the torque held, advance the
controller. The models are the same code: the plant's compiled Runge-Kutta step
(:mod:`plant_fmu._plant_kernels`), with the switching of
:class:`plant_fmu.integrator.SwitchedArm` written out for two joints, and the laws' compiled sample
and advance (:mod:`controller_fmu._composite_kernels` for the composite law and its special cases
rigid and PD, :mod:`controller_fmu._aim_kernels` for AIM). A loop's parameters come from the
model objects themselves (a :class:`plant_fmu.model.FlexibleJointArm`, a controller on its
compiled path), so nothing is configured twice.

A controller samples at the in-process loop's times ``t0 + n h`` or, to reproduce a run through
the FMUs to the bit, at a controller FMU's (:class:`Batch`'s ``clock``). The studies take the
simulator as their runner: :func:`longrun_runner` (``flexcosim longrun``), :func:`sweep_outcome`
(``sweep gains`` and ``learn`` at ``--workers 0``). Agreement, coverage and cost are in
docs/guide/learning.md ("The study simulator"). It needs numba (the ``fast`` extra);
:func:`available` says whether it can run.
"""
from __future__ import annotations

import hashlib
import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np

from cosim.fmi.jit import load_kernels, use_numba

_HERE = os.path.dirname(os.path.abspath(__file__))
_LOOP_SOURCE = os.path.join(_HERE, "_studysim_kernels.py")
_kernels = None


def _aim_kernels():
    """The AIM law's kernels (:mod:`controller_fmu._aim_kernels`), compiled, or None."""
    import controller_fmu

    return load_kernels(os.path.join(os.path.dirname(os.path.abspath(controller_fmu.__file__)), "_aim_kernels.py"))


def kernels():
    """The compiled loop (:mod:`cosim.experiments._studysim_kernels`) with the models' kernels bound, or None.

    None without numba or with ``FLEXCOSIM_NUMBA=0`` (:mod:`cosim.fmi.jit`). The loop's
    cached compilation is keyed on its own source and on the models' kernels it calls.
    """
    global _kernels
    if _kernels is not None or not use_numba():
        return _kernels
    from controller_fmu.composite import compiled_kernels as composite_kernels
    from plant_fmu.integrator import compiled_kernels as plant_kernels

    parts = {"plant": plant_kernels(), "composite": composite_kernels(), "aim": _aim_kernels()}
    if any(p is None for p in parts.values()):
        return None
    with open(_LOOP_SOURCE, "rb") as source:
        text = source.read()
    # the callees' code is compiled into the loop's cache: a change of theirs must change its key
    digest = hashlib.sha256("".join(p.__name__ for p in parts.values()).encode()).hexdigest()[:16]
    module = load_kernels(_LOOP_SOURCE, text + f"\n# kernels {digest}\n".encode())
    if module is None:
        return None
    import numba

    plant, composite, aim = parts["plant"], parts["composite"], parts["aim"]
    for name in ("two_link_rk6", "two_link_rates", "two_link_holds", "two_link_substeps", "illinois_trial",
                 "illinois_update"):
        setattr(module, name, getattr(plant, name))
    for name in ("sample_buffer", "advance_buffer", "layout"):
        setattr(module, name, getattr(composite, name))
    module.aim_sample, module.aim_advance = aim.sample_block, aim.advance_block
    module.prange = numba.prange
    module.run_many = numba.njit(parallel=True, cache=True)(module.run_many.py_func)
    _kernels = module
    return module


def available() -> bool:
    """Whether the study simulator can run here (numba, and its kernels compile)."""
    return kernels() is not None


@dataclass(frozen=True)
class Loop:
    """One closed loop of a batch.

    Attributes
    ----------
    arm : plant_fmu.dynamics.ArmParameters
        The plant.
    controller : CompositeParams or AdaptiveManifoldParams
        The law and its settings (any preset of either).
    reference : cosim.experiments.references.Reference, optional
        The external reference, sampled at the communication points as
        :class:`~cosim.experiments.longrun.ReferencedController` does; None: the
        controller's internal one (its ``reference`` must then be ``"internal"``).
    q0 : (2,) tuple of float, optional
        Initial link angles [rad]; default the reference's ``q_d(0)`` (0 with the
        internal reference).
    qf0 : (2,) tuple of float, optional
        Initial motor angles [rad]; default ``q0`` (as :class:`plant_fmu.model.FlexibleJointArm`).
    internal_step : float
        The plant's largest sub-step [s].
    noise_seed : int
        Seed of the measurement noise (:class:`~cosim.experiments.longrun.NoisyMeasurement`); -1: none.
    sigma : dict
        Its standard deviations ``{"q": rad, "dq": rad/s}``.
    """

    arm: object
    controller: object
    reference: Optional[object] = None
    q0: Optional[tuple] = None
    qf0: Optional[tuple] = None
    internal_step: float = 1e-3
    noise_seed: int = -1
    sigma: Mapping[str, float] = field(default_factory=lambda: _noise())


def _noise() -> Dict[str, float]:
    from .longrun import NOISE

    return dict(NOISE)


class Batch:
    """Loops run in lockstep: :meth:`run` advances each by the same steps.

    Parameters
    ----------
    loops : sequence of Loop
    step : float
        Communication step ``h`` [s].
    q_bound : float
        A run stops at the first read-out with ``|q_i|`` above this [rad] or a value that is not
        finite (:func:`cosim.engine.loop.run_inprocess`'s check).
    clock : {"loop", "fmu"}
        The times the controllers sample at (what their internal reference reads): ``"loop"``
        as the in-process loop, ``t0 + n h``; ``"fmu"`` as a controller FMU under our master,
        which takes its time from the step before, ``(t0 + (n - 1) h) + h``, equal to the last
        bit only where the two agree. Use ``"fmu"`` for one :meth:`run` from the start.

    Attributes
    ----------
    time : float
        The communication point the loops are at [s].
    stopped : (C,) int array
        Per loop, -1 while it runs, else the index of its offending row in the :meth:`run`
        that stopped it.
    """

    def __init__(self, loops: Sequence[Loop], step: float = 1e-3, q_bound: float = 100.0, clock: str = "loop"):
        self.kernels = kernels()
        if self.kernels is None:
            raise RuntimeError("the study simulator needs numba (pip install 'flexjoint-cosim[fast]') "
                               "and FLEXCOSIM_NUMBA unset or 1")
        if not (math.isfinite(step) and step > 0.0):
            raise ValueError(f"step = {step!r} must be finite and > 0")
        if clock not in ("loop", "fmu"):
            raise ValueError(f"clock = {clock!r}: choose loop or fmu")
        self.loops = list(loops)
        self.step = float(step)
        self.q_bound = float(q_bound)
        self.time = 0.0
        from plant_fmu.integrator import RK6_A, RK6_B

        self._a = np.array([list(row) + [0.0] * (7 - len(row)) for row in RK6_A])
        self._b = np.array(RK6_B)
        rows = [self._configure(loop) for loop in self.loops]
        width = max(len(f) for f, _ in rows)
        self.f = np.zeros((len(rows), width))
        self.k = np.zeros((len(rows), self.kernels.K_SIZE), np.int64)
        for c, (f, k) in enumerate(rows):
            self.f[c, :len(f)] = f
            self.k[c] = k
        self.k[:, self.kernels.K_CLOCK] = clock == "fmu"
        # the distinct external references, and the generators of the noisy loops
        self._refs: List[object] = []
        self._which_ref = np.zeros(len(rows), np.int64)
        for c, loop in enumerate(self.loops):
            if loop.reference is not None:
                if not any(r is loop.reference for r in self._refs):
                    self._refs.append(loop.reference)
                self._which_ref[c] = [i for i, r in enumerate(self._refs) if r is loop.reference][0]
        self._rngs = [np.random.default_rng(loop.noise_seed) for loop in self.loops if loop.noise_seed >= 0]
        self._which_noise = np.zeros(len(rows), np.int64)
        d = 0
        for c, loop in enumerate(self.loops):
            if loop.noise_seed >= 0:
                self._which_noise[c] = d
                d += 1
        # the read-out at a communication point takes the draw made after the step before (one at the start)
        self._last_draw = [rng.standard_normal(8) for rng in self._rngs]

    @property
    def stopped(self) -> np.ndarray:
        return self.k[:, self.kernels.K_DIVERGED].copy()

    def _configure(self, loop: Loop):
        """The kernel's ``f`` and ``k`` rows of one loop (:mod:`cosim.experiments._studysim_kernels`)."""
        from plant_fmu import integrator
        from plant_fmu.model import FlexibleJointArm

        K = self.kernels
        q0 = loop.q0
        if q0 is None:
            q0 = tuple(loop.reference.evaluate(0.0)[0]) if loop.reference is not None else (0.0, 0.0)
        arm = FlexibleJointArm(loop.arm, internal_step=loop.internal_step, q0=q0, qf0=loop.qf0, compiled=True)
        f = np.zeros(K.F_CTRL)
        k = np.zeros(K.K_SIZE, np.int64)
        f[:21] = arm._const
        f[K.P_OMEGA], f[K.P_SUBSTEP], f[K.P_INTERNAL] = arm.omega, arm.max_substep, arm.internal_step
        f[K.P_SPEED] = arm._speed_gain
        f[K.P_BREAK:K.P_BREAK + 2] = arm._breakaway
        f[K.P_ACCURACY] = (integrator.STEP_ERROR / integrator.ERROR_CONSTANT) ** (1.0 / 7.0)
        f[K.P_GROWTH], f[K.P_GROWTH_C] = integrator.GROWTH_RATE, integrator.GROWTH_CONSTANT
        f[K.P_MIN] = integrator.MIN_SUBSTEP
        f[K.P_X:K.P_X + 8] = arm.x
        f[K.P_SIGMA], f[K.P_SIGMA + 1] = loop.sigma["q"], loop.sigma["dq"]
        k[K.K_FRICTIONAL:K.K_FRICTIONAL + 2] = arm._frictional
        k[K.K_SLIDING:K.K_SLIDING + 2] = arm._sliding_friction
        k[K.K_MODES:K.K_MODES + 2] = arm.modes
        k[K.K_NOISE] = loop.noise_seed >= 0
        k[K.K_DIVERGED] = -1
        internal = loop.reference is None
        if internal != (loop.controller.reference == "internal"):
            raise ValueError(f"the loop's reference is {'internal' if internal else 'external'}, "
                             f"the controller's {loop.controller.reference!r}")
        k[K.K_INTERNAL] = internal
        block, law, sizes = controller_block(loop.controller)
        k[K.K_LAW] = law
        k[K.K_SIZES:K.K_SIZES + 3] = sizes
        return np.concatenate([f, block]), k

    def stop(self, c: int) -> None:
        """Run loop ``c`` no further (a study that has seen enough of it)."""
        K = self.kernels
        if self.k[c, K.K_DIVERGED] < 0:
            self.k[c, K.K_DIVERGED] = 0
            self.k[c, K.K_CAUSE] = K.STOPPED

    def causes(self) -> List[Optional[str]]:
        """Per loop, why it stopped, in the in-process loop's words (None while it runs)."""
        K = self.kernels
        words = {K.NOT_FINITE: "not finite", K.Q_BOUND: f"|q| > {self.q_bound!r} rad", K.STOPPED: "stopped"}
        return [None if k[K.K_DIVERGED] < 0 else words[int(k[K.K_CAUSE])] for k in self.k]

    def run(self, count: int, t0: Optional[float] = None) -> np.ndarray:
        """Advance every running loop ``count`` steps from :attr:`time` (or from ``t0``, the same state).

        ``t0`` is where the communication points of this call are counted from (``t0 + n h``), as
        :func:`~cosim.engine.loop.run_inprocess` counts them from its ``t0``.

        Returns
        -------
        (C, count + 1, 6) array
            Per loop and communication point ``time + n h``: the true link angles ``q`` (2),
            the torque ``tau`` (2) and two norms of the sample (``|W0|``, ``|W1|`` for the
            composite law, ``|theta^|`` and 0 for AIM). A loop stopped in this run has rows up
            to its offending one (:attr:`stopped`); rows after it, and all of a loop stopped
            before, are NaN.
        """
        K = self.kernels
        n_rows = count + 1
        t0 = self.time if t0 is None else float(t0)
        times = t0 + self.step * np.arange(n_rows)
        refs = np.zeros((max(1, len(self._refs)), 3, n_rows, 2))
        for i, ref in enumerate(self._refs):
            refs[i] = ref.sample(times)
        noise = np.zeros((max(1, len(self._rngs)), n_rows, 8))
        for i, rng in enumerate(self._rngs):
            noise[i, 0] = self._last_draw[i]
            noise[i, 1:] = rng.standard_normal((count, 8))
            self._last_draw[i] = noise[i, -1].copy()
        records = np.full((len(self.loops), n_rows, K.RECORD), np.nan)
        K.run_many(self.f, self.k, self._a, self._b, t0, self.step, count, refs, self._which_ref, noise,
                   self._which_noise, records, self.q_bound)
        self.time = t0 + count * self.step
        return records


def longrun_runner(cases, workers: int, callback) -> list:
    """The long-run study's runner (:func:`cosim.experiments.longrun.run_cases`): every case here,
    on ``workers`` threads (at least one); returns the cases it left (all of them without numba)."""
    if not available():
        return list(cases)
    run_cases(cases, threads=max(1, workers), callback=callback)
    return []


def run_cases(cases, step: float = 1e-3, window: Optional[float] = None, threads: Optional[int] = None,
              callback: Optional[Callable[[Dict[str, object]], None]] = None) -> List[Dict[str, object]]:
    """The rows of long-run cases (:class:`cosim.experiments.longrun.Case`), as
    :func:`~cosim.experiments.longrun.run_case` makes them.

    The cases of one reference and horizon run as one :class:`Batch`, in the chunks and windows
    of ``run_case`` (the reference sampled per chunk as there, so the rows agree with its rows to
    the agreement of the trajectories: docs/guide/studies.md). ``threads``: numba's threads
    (None: all). ``callback`` gets each row as its batch ends. A row's ``wall_time_s`` is its
    batch's wall time times the threads, shared evenly by the batch's cases.
    """
    from plant_fmu.dynamics import ArmParameters

    from . import longrun
    from .references import parse_reference

    used = set_threads(threads)
    groups: Dict[tuple, list] = {}
    for case in cases:
        groups.setdefault((case.reference, case.horizon), []).append(case)
    rows: Dict[str, Dict[str, object]] = {}
    for (reference, horizon), group in groups.items():
        started = time.perf_counter()
        ref = parse_reference(reference)
        win = window or ref.period or 20.0
        loops = [Loop(ArmParameters().replace(**longrun.PLANTS[c.plant]),
                      longrun.controller_params(c.base, c.settings), ref, noise_seed=c.noise_seed) for c in group]
        batch = Batch(loops, step)
        state = [([], None, None) for _ in group]
        n_windows = int(round(horizon / win))
        per_chunk = max(1, int(longrun.CHUNK // win))
        t, w = 0.0, 0
        while w < n_windows and any(s[1] is None for s in state):
            count = min(per_chunk, n_windows - w)
            t1 = (w + count) * win
            steps = int(round((t1 - t) / step))
            record = batch.run(steps, t0=t)
            times = t + step * np.arange(steps + 1)
            qd = ref.sample(times)[0]
            stopped, causes = batch.stopped, batch.causes()
            for c, (windows, diverged_at, cause) in enumerate(state):
                if diverged_at is not None:
                    continue
                end = steps + 1 if stopped[c] < 0 else int(stopped[c]) + 1
                if stopped[c] >= 0:
                    diverged_at, cause = float(times[end - 1]), causes[c]
                rec = record[c, :end]
                more, diverged_at, cause = longrun.chunk_windows(
                    times[:end], qd[:end] - rec[:, :2], rec[:, 2:4], rec[:, 4], rec[:, 5], t, win, w, count,
                    diverged_at, cause)
                state[c] = (windows + more, diverged_at, cause)
                if diverged_at is not None:
                    batch.stop(c)
            w += count
            t = t1
        share = (time.perf_counter() - started) * used / len(group)
        for case, (windows, diverged_at, cause) in zip(group, state):
            row = longrun.case_row(case, win, windows, n_windows, diverged_at, cause, share)
            rows[case.key] = row
            if callback is not None:
                callback(row)
    return [rows[c.key] for c in cases]


#: Samples of a sweep run in one batch at most (bounds the memory of the records).
BATCH = 16


def sample_loop(sample) -> Loop:
    """The :class:`Loop` of a sweep's sample (:class:`cosim.experiments.tasks.Sample`), or :class:`NotCovered`.

    Covered: the paper's two-link arm with its FMUs' sine or a user's reference, no time series
    asked for (:attr:`~cosim.experiments.tasks.Sample.recording`).
    """
    from . import lookup
    from .runs import CTRL, PLANT, reference_parameters
    from .tasks import NOMINAL

    if sample.joints != 2 or sample.arm_kind != lookup.PAPER or sample.sine is not None:
        raise NotCovered(f"sample {sample.id}: not the paper's two-link arm")
    if sample.recording is not None:
        raise NotCovered(f"sample {sample.id}: its time series are recorded through the FMUs")
    model, preset = lookup.preset(sample.controller, sample.arm_kind)
    values = {f"{CTRL}.{k}": v for k, v in preset.items()}
    nominal = NOMINAL if sample.nominal is None else sample.nominal
    values.update({f"{PLANT}.{k}": v for k, v in {**nominal, **sample.plant}.items()})
    values.update({f"{CTRL}.{k}": v for k, v in sample.settings.items()})
    reference = None
    if sample.reference is not None:
        from .references import parse_reference

        reference = parse_reference(sample.reference, sample.joints)
        values.update(reference_parameters(reference, sample.joints))
    return loop_from_parameters(model, values, reference)


def run_samples(samples, stop_time: float, step: float, bound: float, threads: Optional[int] = None,
                callback: Optional[Callable[[Dict[str, object]], None]] = None) -> Dict[int, Dict[str, object]]:
    """The rows of the sweep samples this simulator covers (:func:`sample_loop`) and that stay bounded.

    A row is :func:`cosim.experiments.tasks.sample_row` of the run, so it has the columns of
    :func:`~cosim.experiments.tasks.run_sample`'s. A run that leaves ``bound`` or turns NaN
    gets no row here: its row is the FMU loop's (its divergence time and message are the
    master's). Returns ``{sample id: row}``; ``callback`` gets each row as its batch ends.
    """
    from ..engine.master import step_count
    from .tasks import sample_row

    set_threads(threads)
    covered = []
    for sample in samples:
        try:
            covered.append((sample, sample_loop(sample)))
        except NotCovered:
            continue
    steps = step_count(0.0, stop_time, step)
    times = step * np.arange(steps + 1)
    times[-1] = stop_time
    rows: Dict[int, Dict[str, object]] = {}
    for first in range(0, len(covered), BATCH):
        part = covered[first:first + BATCH]
        batch = Batch([loop for _, loop in part], step, q_bound=bound, clock="fmu")
        record = batch.run(steps)
        stopped = batch.stopped
        for c, (sample, loop) in enumerate(part):
            if stopped[c] >= 0:
                continue
            result = sweep_result(record[c], times, loop)
            row = sample_row(sample, result, "ok", None, "", loop.reference, stop_time, step)
            rows[sample.id] = row
            if callback is not None:
                callback(row)
    return rows


def sweep_outcome(samples, stop_time: float, step: float, bound: float, through_fmus, callback=None):
    """A sweep's :class:`~cosim.experiments.execution.Outcome`: the covered samples here, the rest
    ``through_fmus(rest)``.

    Rows in the order of ``samples``; a compiled row's task time is its batch's wall time shared
    evenly by the batch's samples.
    """
    from .execution import Outcome

    if not available():
        return through_fmus(samples)
    started = time.perf_counter()
    done = run_samples(samples, stop_time, step, bound, callback=callback)
    compiled = time.perf_counter() - started
    rest = through_fmus([s for s in samples if s.id not in done])
    by_id = {**done, **{row["sample"]: row for row in rest.rows}}
    times = {**{i: compiled / len(done) for i in done}, **rest.task_times}
    pids = {**{i: os.getpid() for i in done}, **rest.pids}
    return Outcome([by_id[s.id] for s in samples], compiled + rest.wall_time, times, rest.workers,
                   rest.startup_time, pids)


def sweep_result(record: np.ndarray, times: np.ndarray, loop: Loop) -> np.ndarray:
    """A loop's record (:meth:`Batch.run`) as the master's result: ``time``, ``plant.q[i]``, ``ctrl.tau[i]``, norms."""
    from controller_fmu.aim import AdaptiveManifoldParams

    norms = ["theta_norm"] if isinstance(loop.controller, AdaptiveManifoldParams) else ["W0_norm", "W1_norm"]
    names = ["time", "plant.q[1]", "plant.q[2]", "ctrl.tau[1]", "ctrl.tau[2]"] + [f"ctrl.{n}" for n in norms]
    out = np.empty(len(times), dtype=[(n, np.float64) for n in names])
    out["time"] = times
    for j, name in enumerate(names[1:]):
        out[name] = record[:, j]
    return out


def inprocess(loop: Loop, stop_time: float, step: float = 1e-3, q_bound: float = 100.0):
    """The same loop through :func:`cosim.engine.loop.run_inprocess` and the model objects: the reference.

    Returns
    -------
    q : (N + 1, 2) array
        The true link angles at the recorded points.
    record : cosim.engine.loop.LoopRecord
        The in-process loop's record (``ctrl.tau[i]`` and the law's norms).
    """
    from controller_fmu.aim import AdaptiveManifoldController, AdaptiveManifoldParams
    from controller_fmu.composite import CompositeNNController
    from plant_fmu.model import FlexibleJointArm

    from ..engine.loop import run_inprocess
    from .longrun import NoisyMeasurement, ReferencedController

    q0 = loop.q0
    if q0 is None:
        q0 = tuple(loop.reference.evaluate(0.0)[0]) if loop.reference is not None else (0.0, 0.0)
    arm = FlexibleJointArm(loop.arm, internal_step=loop.internal_step, q0=q0, qf0=loop.qf0)
    plant = NoisyMeasurement(arm, loop.noise_seed, loop.sigma)
    aim = isinstance(loop.controller, AdaptiveManifoldParams)
    law = AdaptiveManifoldController(loop.controller) if aim else CompositeNNController(loop.controller)
    ctrl = law
    if loop.reference is not None:
        ctrl = ReferencedController(law, loop.reference, step)
        ctrl.prepare(0.0, stop_time)
    plant.true_q = [arm.q]
    norms = ["ctrl.theta_norm"] if aim else ["ctrl.W0_norm", "ctrl.W1_norm"]
    rec = run_inprocess(plant, ctrl, stop_time, step, record=["ctrl.tau[1]", "ctrl.tau[2]"] + norms,
                        q_bound=q_bound)
    return np.array(plant.true_q[:len(rec)]), rec


def controller_block(params):
    """The controller's part of a loop's ``f``, its law code and sizes ``(n, s0, s1)``.

    Taken from the controller object on its compiled path, so that the loop starts from the
    state an FMU's first step starts from.
    """
    from controller_fmu.aim import AdaptiveManifoldParams
    from controller_fmu.composite import CompositeNNController, CompositeParams

    K = kernels()
    if isinstance(params, CompositeParams):
        ctrl = CompositeNNController(params)
        if ctrl.n != 2:
            raise ValueError(f"the study simulator runs the two-link arm, not {ctrl.n} joints")
        return np.concatenate([ctrl._phi, ctrl._buf]), K.LAW_COMPOSITE, ctrl._sizes
    if isinstance(params, AdaptiveManifoldParams):
        return aim_block(params), K.LAW_AIM, (2, 0, 0)
    raise TypeError(f"no compiled law for {type(params).__name__}")


def aim_block(params) -> np.ndarray:
    """The block of :mod:`controller_fmu._aim_kernels` of an AIM controller after its ``reset()``, (SIZE,)."""
    from controller_fmu import _aim_kernels as layout
    from controller_fmu.aim import AdaptiveManifoldController

    ctrl = AdaptiveManifoldController(params)
    ref = ctrl._reference
    c = np.zeros(layout.SIZE)
    c[0:8] = (*ctrl._Lambda, *ctrl._Kv, *ctrl._Kf, *ctrl._K_nom)
    p = ctrl.params
    c[8:12] = (p.gamma, p.Gamma_theta, p.theta_bound, p.h0_filter)
    c[12:18] = (ref.omega, *ref.A, *(ref.offset or (0.0, 0.0)), float(any(ref.offset)))
    c[layout.THETA:layout.THETA + layout.P] = ctrl._theta
    return c


def set_threads(threads: Optional[int]) -> int:
    """Use ``threads`` of numba's threads (None or 0: all); the number now used."""
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    numba.set_num_threads(most if not threads else max(1, min(int(threads), most)))
    return numba.get_num_threads()


class NotCovered(ValueError):
    """A loop the study simulator does not run (another arm, a load torque, an unknown law)."""


def _fields(values: Mapping[str, object], vectors: Sequence[str], scalars: Sequence[str],
            longs: Mapping[str, int], sizes: Mapping[str, int], defaults) -> Dict[str, object]:
    """Dataclass fields from FMU variable values (``K[1]``, ``k``, ``theta0[3]``), the rest from ``defaults``."""
    fields: Dict[str, object] = {}
    used = set()
    for name in vectors:
        size = longs.get(name, sizes.get(name, 2))
        keys = [f"{name}[{i}]" for i in range(1, size + 1)]
        if any(key in values for key in keys):
            old = tuple(getattr(defaults, name)) or (0.0,) * size
            fields[name] = tuple(float(values[key]) if key in values else float(old[i]) for i, key in enumerate(keys))
            used.update(keys)
    for name in scalars:
        if name in values:
            # typed as the field is: a sweep may give an integer setting as a float
            kind = int if isinstance(getattr(defaults, name), int) else float
            fields[name] = kind(values[name])
            used.add(name)
    unknown = sorted(set(values) - used)
    if unknown:
        raise NotCovered(f"the study simulator does not take {', '.join(unknown)}")
    return fields


def loop_from_parameters(model: str, values: Mapping[str, object], reference=None, noise_seed: int = -1) -> Loop:
    """The :class:`Loop` of the two-link FMUs with these parameter values (``{"plant.K[1]": 300, "ctrl.k": 0.01}``).

    ``model`` is the controller FMU's model identifier (:data:`controller_fmu.laws.LAWS`); the
    plant is ``FlexibleJointRobot``. A value of neither (or of a variable the simulator has no
    counterpart for, such as a load torque) is :class:`NotCovered`.
    """
    import importlib

    from controller_fmu.laws import LAWS
    from plant_fmu.dynamics import ArmParameters

    law = LAWS.get(model)
    if law is None or not law.paper:
        raise NotCovered(f"no two-link law {model!r}")
    adapter = getattr(importlib.import_module(law.paper), model)
    plant = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("plant.")}
    ctrl = {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("ctrl.")}
    other = sorted(k for k in values if not k.startswith(("plant.", "ctrl.")))
    if other:
        raise NotCovered(f"the study simulator does not take {', '.join(other)}")
    arm_fields = ("l", "m", "K", "J", "B", "alpha0", "alpha1", "beta1", "alpha2", "beta2")
    start = {k: plant.pop(k) for k in list(plant) if k.startswith(("q0[", "qf0[")) or k == "internal_step"}
    arm = ArmParameters().replace(**_fields(plant, arm_fields, ("g0",), {}, {}, ArmParameters()))
    q0 = (float(start.get("q0[1]", 0.0)), float(start.get("q0[2]", 0.0)))
    qf0 = (float(start.get("qf0[1]", 0.0)), float(start.get("qf0[2]", 0.0)))
    external = bool(ctrl.pop("external_reference", reference is not None))
    if external != (reference is not None):
        raise NotCovered("an external reference needs its table (reference=...)")
    defaults = adapter.PARAMS()
    fields = _fields(ctrl, adapter.JOINT_PARAMETERS + tuple(adapter.LONG_PARAMETERS), adapter.SCALAR_PARAMETERS,
                     adapter.LONG_PARAMETERS, {}, defaults)
    params = defaults.replace(reference="external" if external else "internal", **fields).validate()
    return Loop(arm, params, reference, q0=q0, qf0=qf0, internal_step=float(start.get("internal_step", 1e-3)),
                noise_seed=noise_seed)
