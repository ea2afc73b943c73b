"""Hybrid stick/slip integration of a flexible-joint arm, whatever computes its dynamics.

Written once for the two-link arm (:class:`plant_fmu.model.FlexibleJointArm`,
analytic dynamics) and the n-joint arm
(:class:`plant_fmu.chain.FlexibleJointChain`, Pinocchio or the compiled
rigid-body kernels): :class:`SwitchedArm` steps and switches, an arm
supplies its dynamics through the hooks that class declares. The state of
an arm of n joints is ``x = [q, q', qf, qf']`` (4n values) of eqs. (1)-(2)
(docs/model.md, section 1).

Friction treatment
------------------
Eq. (3) has ``sgn(q')``, a jump at q' = 0, and the paper's friction is
large: its breakaway torque (36.1 and 39.0 N.m) exceeds the gravity torque of
most postures, so the paper's arm really sticks. A regularised sign (``tanh(v/eps)``)
either creeps (a held arm slides at ``v ~ eps * load / breakaway``, 0.05 rad
in 10 s for eps = 0.01 rad/s) or, for a small band, makes the ODE so stiff
that a fixed-step explicit integrator needs microsecond steps. The arms
therefore integrates (3) as a set-valued law (Leine's "switch model"):

* each frictional joint is in a mode ``+1`` or ``-1`` (sliding, friction
  ``+-F_i(|v|)`` of (3)) or ``0`` (stuck, ``v_i = 0`` and ``a_i = 0``, with the
  friction torque being whatever holds the joint, a Lagrange multiplier);
* a sliding joint whose velocity reaches zero inside a step is located to
  machine precision (Illinois regula falsi on the step length), its
  velocity set to exactly zero and its mode re-decided;
* a stuck joint breaks away when the torque needed to hold it exceeds
  ``alpha0 + alpha1``; that instant is located the same way, and the joint
  slides in the direction of the excess.

Sliding friction opposes the velocity at every instant and a stuck joint does
no work, so the model never injects energy; held joints stay exactly still;
and because every switch is located, the scheme keeps the integrator's order
between switches (halving the step changes a 10 s stick-slip trajectory by
far less than 1e-4 rad, see the tests).

Integration
-----------
Butcher's seven-stage sixth-order Runge-Kutta method with fixed sub-steps: a
communication step ``H`` is split into ``ceil(H / h_max)`` equal sub-steps,
so any ``H`` is accepted, with ``h_max`` the smallest of ``internal_step`` and
``max_omega_h(lam) / lam`` for the arm's fastest rate ``lam``: its fastest
natural frequency ``omega`` (for the two-link arm
:func:`plant_fmu.dynamics.fastest_frequency`) or, when the links move fast,
the Coriolis rate at the step's initial speed (for the two-link arm from
:func:`plant_fmu.dynamics.coriolis_rate_gain`).

:func:`max_omega_h` comes from the method's stability function on the
imaginary axis, the lightly damped modes of the arm (docs/model.md, section
1.3): per step the error on an oscillator of frequency ``lam`` is
``ERROR_CONSTANT (lam h)^7`` (kept below ``STEP_ERROR``), and because
``|R(iy)| > 1`` for every ``y > 0`` the method makes an undamped mode grow
at the rate ``lam GROWTH_CONSTANT (lam h)^7`` [1/s] (kept below
``GROWTH_RATE``). With the defaults a 1 ms step is one sub-step (seven
derivative evaluations) of the paper's arm; at K = 300 it is two.

Compiled kernels
----------------
With numba (:mod:`cosim.fmi.jit`), an arm takes the sub-steps of a
communication step up to the first in which a mode ends in one call of its
compiled kernel (:meth:`SwitchedArm._substeps_compiled`); the Python loop
here takes that sub-step, locating the switch, and the rest of the step.
"""
from __future__ import annotations

import itertools
import math
import os
from abc import ABC, abstractmethod
from typing import List, Optional, Sequence, Tuple

# at import, not when a plant is made: inside an FMU, the bundled cosim package is importable
# only while the FMU's module loads (in a host whose Python lacks the project)
from cosim.fmi.jit import load_kernels, use_numba

from ._plant_kernels import illinois_trial, illinois_update

#: Default bound on the sub-step [s]: see :class:`plant_fmu.model.FlexibleJointArm`.
DEFAULT_INTERNAL_STEP = 1e-3
#: Largest local error per sub-step of the arm's fastest mode, relative to its
#: amplitude (module docstring, "Integration").
STEP_ERROR = 1e-9
#: Largest rate [1/s] at which the integrator may make an undamped mode grow:
#: 2 % per second, 22 % over a 10 s run of a mode no physical damping holds.
GROWTH_RATE = 0.02
#: The frequency bound never takes a sub-step below this [s] (the FMU's
#: minimum ``internal_step``): an absurd stiffness must not make a step endless.
MIN_SUBSTEP = 1e-6

#: The plants' compiled kernels (:mod:`plant_fmu._plant_kernels`), loaded by :func:`compiled_kernels`.
_KERNEL_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_plant_kernels.py")
_loaded_kernels = None


def compiled_kernels(compiled: Optional[bool] = None):
    """The numba kernels of the plants, or None for their pure-Python arithmetic.

    Parameters
    ----------
    compiled : bool, optional
        None: as :mod:`cosim.fmi.jit` decides (numba importable and
        ``FLEXCOSIM_NUMBA``); False: None; True: the kernels, or ImportError.
    """
    global _loaded_kernels
    if compiled is False:
        return None
    if not use_numba():
        kernels = None
    elif _loaded_kernels is not None:
        kernels = _loaded_kernels
    else:
        # kept: a host that instantiates an FMU again reuses this module, whose
        # folder (and so _KERNEL_SOURCE) its first instance may have removed
        kernels = _loaded_kernels = load_kernels(_KERNEL_SOURCE)
    if kernels is None and compiled:
        raise ImportError("compiled plant kernels need numba (pip install 'flexjoint-cosim[fast]') "
                          "and FLEXCOSIM_NUMBA unset or 1")
    return kernels


# Event location stops when the bracket on the step length is this small
# relative to the step: far below anything the trajectory can resolve.
_LOCATE_RTOL = 1e-13
_LOCATE_MAXITER = 100

#: Butcher's seven-stage sixth-order method (tableau in ``FlexibleJointArm._rk6``):
#: the rows of its matrix ``a`` (stage i uses the first i stages), weights ``b``.
RK6_A = ((), (1.0 / 3.0,), (0.0, 2.0 / 3.0), (1.0 / 12.0, 1.0 / 3.0, -1.0 / 12.0),
         (-1.0 / 16.0, 9.0 / 8.0, -3.0 / 16.0, -3.0 / 8.0), (0.0, 9.0 / 8.0, -3.0 / 8.0, -3.0 / 4.0, 0.5),
         (9.0 / 44.0, -9.0 / 11.0, 63.0 / 44.0, 18.0 / 11.0, 0.0, -16.0 / 11.0))
RK6_B = (11.0 / 120.0, 0.0, 27.0 / 40.0, 27.0 / 40.0, -4.0 / 15.0, -4.0 / 15.0, 11.0 / 120.0)


def _amplification_coefficients() -> Tuple[float, ...]:
    """Coefficients of the stability polynomial ``R(z) = sum_k b^T A^(k-1) 1 z^k`` of the method."""
    coeff, stage = [1.0], [1.0] * 7
    for _ in range(7):
        coeff.append(sum(b * g for b, g in zip(RK6_B, stage)))
        stage = [sum(a * g for a, g in zip(row, stage)) for row in RK6_A]
    return tuple(coeff)


#: ``R(z)`` of :data:`RK6_A`, :data:`RK6_B`: ``e^z`` to order 6, then ``-z^7 / 2160``.
RK6_R = _amplification_coefficients()
#: ``|R(iy) - e^(iy)| = ERROR_CONSTANT y^7 + O(y^9)``: ``1/7! + 1/2160``.
ERROR_CONSTANT = 1.0 / math.factorial(7) - RK6_R[7]
#: ``|R(iy)| - 1 = GROWTH_CONSTANT y^8 + O(y^10)``: ``1/7! - 1/8! + 1/2160``.
GROWTH_CONSTANT = 1.0 / math.factorial(7) - 1.0 / math.factorial(8) - RK6_R[7]


def amplification(y: float) -> complex:
    """``R(iy)``: what one step of the method makes of ``e^(i omega t)`` with ``y = omega h``."""
    return sum(c * (1j * y) ** k for k, c in enumerate(RK6_R))


def max_omega_h(rate: float) -> float:
    """Largest ``lam h`` of a sub-step for the fastest rate ``lam = rate`` [1/s] of the arm.

    The smaller of ``(STEP_ERROR / ERROR_CONSTANT)^(1/7)`` (0.147: the local
    error) and ``(GROWTH_RATE / (GROWTH_CONSTANT rate))^(1/7)`` (the growth of
    an undamped mode), from the leading terms of :func:`amplification`, which
    overestimate the exact ones below ``lam h = 0.7``.
    """
    accuracy = (STEP_ERROR / ERROR_CONSTANT) ** (1.0 / 7.0)
    if not rate > 0.0:
        return accuracy
    return min(accuracy, (GROWTH_RATE / (GROWTH_CONSTANT * rate)) ** (1.0 / 7.0))


def substep_bound(rate: float, internal_step: float) -> float:
    """Longest sub-step [s] for the fastest rate ``rate`` [1/s]: ``max_omega_h(rate) / rate``, capped."""
    if not rate > 0.0:
        return internal_step
    return min(internal_step, max(max_omega_h(rate) / rate, MIN_SUBSTEP))


def substep_count(h: float, bound: float) -> int:
    """Number of equal sub-steps no longer than ``bound`` that make up ``h`` (at least 1)."""
    return max(1, math.ceil(h / bound - 1e-9))


def mode_trials(candidates: Sequence[int]):
    """The friction-mode assignments tried at rest, in order (module docstring).

    Yields ``(released, signs)``: the joints of ``candidates`` released from
    rest and the direction each is released in; every other candidate
    sticks. Fewest releases first, then in joint order, ``+1`` before ``-1``.
    """
    for count in range(len(candidates) + 1):
        for released in itertools.combinations(candidates, count):
            for signs in itertools.product((1, -1), repeat=count):
                yield list(released), signs


def locate_event(g, g_lo: float, g_hi: float, h: float) -> float:
    """Shortest step length in ``(0, h]`` at which ``g`` turns from > 0 to <= 0.

    Illinois regula falsi on the step length, stopped when the bracket is
    ``_LOCATE_RTOL * h`` wide; ``g_lo = g(0) > 0``, ``g_hi = g(h) <= 0``.
    """
    lo, hi = 0.0, h
    side = 0
    for _ in range(_LOCATE_MAXITER):
        if hi - lo <= _LOCATE_RTOL * h:
            break
        t = illinois_trial(lo, hi, g_lo, g_hi)
        lo, hi, g_lo, g_hi, side = illinois_update(lo, hi, g_lo, g_hi, side, t, g(t))
    return hi


class SwitchedArm(ABC):
    """Sub-steps and friction switches of a flexible-joint arm of n joints (module docstring).

    A subclass sets these attributes and implements the abstract hooks
    below; ``u`` is always the tuple of :meth:`_held_inputs`, ``modes`` a
    tuple of n ints (``+1``/``-1`` sliding, ``0`` stuck), and a ``field``
    whatever :meth:`_field_for` returns (opaque here).

    Attributes
    ----------
    n : int
        Number of joints.
    x : (4n,) list of float or ndarray
        The state ``[q, q', qf, qf']``.
    modes : list of int, length n
        Friction mode per joint.
    time : float
        Simulation time [s] of the state.
    omega : float
        The arm's fastest natural frequency [rad/s].
    max_substep, internal_step : float
        The sub-step bound of ``omega`` and the user's (:func:`substep_bound`) [s].
    _frictional : (n,) sequence of bool
        Whether joint i has friction (only those switch).
    _breakaway : (n,) sequence of float
        Joint i's breakaway torque ``alpha0 + alpha1`` [N.m].
    _kernels : module or None
        The compiled kernels (:func:`compiled_kernels`), None on the plain path.
    """

    n: int
    x: Sequence[float]
    modes: List[int]
    time: float
    omega: float
    max_substep: float
    internal_step: float
    _frictional: Sequence[bool]
    _breakaway: Sequence[float]
    _kernels: object

    # ------------------------------------------------------------ the hooks
    @abstractmethod
    def _coriolis_rate(self) -> float:
        """The Coriolis rate [1/s] at the current link speed (module docstring, "Integration")."""

    @abstractmethod
    def _held_inputs(self, tau: Sequence[float], tau_load: Optional[Sequence[float]]) -> Tuple[float, ...]:
        """The 2n held inputs ``(tau_1 .. tau_n, T_L1 .. T_Ln)`` as floats, checked; no load is zero.

        Parameters
        ----------
        tau : (n,) sequence of float
            Motor torques [N.m].
        tau_load : (n,) sequence of float or None
            Load torques ``T_L`` [N.m].
        """

    @abstractmethod
    def _field_for(self, u: Tuple[float, ...], modes: Tuple[int, ...], x):
        """The vector field for the held inputs and modes, stuck joints held at their angles in ``x`` (4n,)."""

    @abstractmethod
    def _step_field(self, x, h: float, field):
        """One Runge-Kutta step of ``field`` from ``x`` (4n,) over ``h``: a new state (4n,)."""

    @abstractmethod
    def _event_values(self, x, u: Tuple[float, ...], modes: Tuple[int, ...], field) -> Sequence[float]:
        """Per joint, a number that turns <= 0 when its mode must end, (n,).

        ``s_i q'_i`` for a sliding joint, its breakaway torque less the
        magnitude of its holding torque for a stuck one; anything for a
        frictionless joint (never read).
        """

    @abstractmethod
    def _accelerations_and_holds(self, x, u: Tuple[float, ...], modes: Sequence[int]):
        """Link accelerations ``q''`` (n,) and holding torques of the stuck joints (n,, 0 elsewhere).

        For any modes, at the state ``x`` (4n,): used where many are tried at one state.
        """

    @abstractmethod
    def _substeps_compiled(self, dt: float, count: int, u: Tuple[float, ...]) -> int:
        """With kernels: up to ``count`` sub-steps of ``dt`` in one call; how many were taken.

        Stops before the first sub-step after which a sliding joint's rate
        has crossed zero or a stuck joint's holding torque has passed its
        breakaway (that one :meth:`_substep_with_events` takes, locating
        the event); the sub-steps taken update ``x``.
        """

    # ------------------------------------------------------------ stepping
    def step(self, t: float, h: float, tau: Sequence[float], tau_load: Optional[Sequence[float]] = None) -> None:
        """Advance one communication step ``[t, t + h]`` with inputs held.

        ``time`` becomes ``t + h`` (the caller's clock, so no drift accumulates).
        """
        self.advance(h, tau, tau_load)
        self.time = t + h

    def advance(self, h: float, tau: Sequence[float], tau_load: Optional[Sequence[float]] = None) -> None:
        """Integrate over ``h`` seconds with the inputs held (module docstring, "Integration")."""
        bound = self.max_substep
        # the Coriolis rate grows with link speed (a diverging loop must
        # meet its bound, not NaN from an integrator that went unstable)
        rate = self._coriolis_rate()
        if rate > self.omega:
            bound = min(bound, substep_bound(rate, self.internal_step))
        count = substep_count(h, bound)
        dt = h / count
        u = self._held_inputs(tau, tau_load)
        can_switch = any(self._frictional)
        done = self._substeps_compiled(dt, count, u) if self._kernels is not None else 0
        for _ in range(count - done):
            if can_switch:
                self._substep_with_events(dt, u)
            else:
                self.x = self._step_field(self.x, dt, self._field_for(u, tuple(self.modes), self.x))

    def _substep_with_events(self, dt: float, u: Tuple[float, ...]) -> None:
        """One sub-step of ``dt``, its friction switches located (module docstring)."""
        n = self.n
        remaining = dt
        # A step contains few switches; the bound only guards against a
        # mode that flips back and forth on a knife edge without progress.
        for _ in range(8):
            modes = tuple(self.modes)
            x0 = self.x
            f = self._field_for(u, modes, x0)
            x1 = self._step_field(x0, remaining, f)
            ends = self._event_values(x1, u, modes, f)
            fired = [i for i in range(n) if self._frictional[i] and ends[i] <= 0.0]
            if not fired:
                self.x = x1
                return
            start = self._event_values(x0, u, modes, f)
            times = {}
            for i in fired:
                def g(t, i=i):
                    return self._event_values(self._step_field(x0, t, f), u, modes, f)[i]
                times[i] = locate_event(g, start[i], ends[i], remaining)
            joint = min(times, key=times.get)
            t_event = times[joint]
            self.x = self._step_field(x0, t_event, f)
            if modes[joint]:
                self.x[n + joint] = 0.0
                self.modes[joint] = 0
            self._settle_modes(u)
            if modes[joint] == 0 and self.modes[joint] == 0:
                # A located breakaway the mode search did not confirm (round-off
                # at the threshold): release in the direction of the holding torque.
                hold = self._accelerations_and_holds(self.x, u, self.modes)[1][joint]
                self.modes[joint] = 1 if hold > 0.0 else -1
            remaining -= t_event
            if remaining <= _LOCATE_RTOL * dt:
                return
        self.x = self._step_field(self.x, remaining, self._field_for(u, tuple(self.modes), self.x))

    def _settle_modes(self, u: Tuple[float, ...]) -> None:
        """Choose modes consistent with the set-valued friction at the current state.

        Joints at rest (and frictional) are candidates for sticking. A stuck
        joint must need at most its breakaway torque; a joint released from
        rest must accelerate in the direction its friction opposes. The first
        consistent assignment, releasing as few joints as possible, wins.
        """
        n, x = self.n, self.x
        at_rest = [self._frictional[i] and x[n + i] == 0.0 for i in range(n)]
        for i in range(n):
            if not self._frictional[i]:
                self.modes[i] = 1
            elif not at_rest[i]:
                self.modes[i] = 1 if x[n + i] > 0.0 else -1
        candidates = [i for i in range(n) if at_rest[i]]
        if not candidates:
            return
        for released, signs in mode_trials(candidates):
            modes = list(self.modes)
            for i in candidates:
                modes[i] = 0
            for i, sgn in zip(released, signs):
                modes[i] = sgn
            acc, hold = self._accelerations_and_holds(x, u, modes)
            ok = all(abs(hold[i]) <= self._breakaway[i] for i in candidates if modes[i] == 0)
            ok = ok and all(modes[i] * acc[i] > 0.0 for i in released)
            if ok:
                self.modes = modes
                return
        # Only on a knife edge (joints exactly at breakaway) does nothing
        # fit; holding is then the passive choice.
        for i in candidates:
            self.modes[i] = 0
