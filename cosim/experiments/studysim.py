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

Agreement and cost are in docs/guide/studies.md ("The study simulator"). It needs numba
(the ``fast`` extra); :func:`available` says whether it can run.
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
    for name in ("two_link_rk6", "two_link_rates", "two_link_holds", "two_link_substeps"):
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
        Initial link and motor angles [rad]; default the reference's ``q_d(0)``
        (0 with the internal reference).
    noise_seed : int
        Seed of the measurement noise (:class:`~cosim.experiments.longrun.NoisyMeasurement`); -1: none.
    sigma : dict
        Its standard deviations ``{"q": rad, "dq": rad/s}``.
    """

    arm: object
    controller: object
    reference: Optional[object] = None
    q0: Optional[tuple] = None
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

    Attributes
    ----------
    time : float
        The communication point the loops are at [s].
    stopped : (C,) int array
        Per loop, -1 while it runs, else the index of its offending row in the :meth:`run`
        that stopped it.
    """

    def __init__(self, loops: Sequence[Loop], step: float = 1e-3, q_bound: float = 100.0):
        self.kernels = kernels()
        if self.kernels is None:
            raise RuntimeError("the study simulator needs numba (pip install 'flexjoint-cosim[fast]') "
                               "and FLEXCOSIM_NUMBA unset or 1")
        if not (math.isfinite(step) and step > 0.0):
            raise ValueError(f"step = {step!r} must be finite and > 0")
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
        arm = FlexibleJointArm(loop.arm, q0=q0, compiled=True)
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

    def run(self, count: int) -> np.ndarray:
        """Advance every running loop ``count`` steps from :attr:`time`.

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
        t0 = self.time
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
