"""State derivative and hybrid stick/slip integration of the flexible-joint arm.

State ``x = [q1, q2, q1', q2', qf1, qf2, qf1', qf2']`` of eqs. (1)-(2)
(see :mod:`plant_fmu.dynamics`).

Friction treatment
------------------
Eq. (3) has ``sgn(q')``, a jump at q' = 0, and the paper's friction is
large: its breakaway torque (36.1 and 39.0 N.m) exceeds the gravity torque of
most postures, so the arm really sticks. A regularised sign (``tanh(v/eps)``)
either creeps (a held arm slides at ``v ~ eps * load / breakaway``, 0.05 rad
in 10 s for eps = 0.01 rad/s) or, for a small band, makes the ODE so stiff
that a fixed-step explicit integrator needs microsecond steps. This module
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
natural frequency ``omega`` (:func:`plant_fmu.dynamics.fastest_frequency`)
or, when the links move fast, the Coriolis rate of
:func:`plant_fmu.dynamics.coriolis_rate_gain` at the step's initial speed.

:func:`max_omega_h` comes from the method's stability function on the
imaginary axis, the lightly damped modes of the arm (docs/model.md, section
1.3): per step the error on an oscillator of frequency ``lam`` is
``ERROR_CONSTANT (lam h)^7`` (kept below ``STEP_ERROR``), and because
``|R(iy)| > 1`` for every ``y > 0`` the method makes an undamped mode grow
at the rate ``lam GROWTH_CONSTANT (lam h)^7`` [1/s] (kept below
``GROWTH_RATE``). With the defaults a 1 ms step is one sub-step (seven
derivative evaluations); at K = 300 it is two.
"""
from __future__ import annotations

import itertools
import math
import os
from math import cos, exp, sin
from typing import Dict, List, Optional, Sequence, Tuple

# at import, not when a plant is made: inside an FMU, the bundled cosim package is importable
# only while the FMU's module loads (in a host whose Python lacks the project)
from cosim.fmi.jit import load_kernels, use_numba

from .dynamics import ArmParameters, coriolis_rate_gain, fastest_frequency, inertia_constants
from .friction import breakaway, has_friction

#: Default bound on the sub-step [s]: see :class:`FlexibleJointArm`.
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

#: Butcher's seven-stage sixth-order method (:meth:`FlexibleJointArm._rk6`):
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
        if g_lo > g_hi:
            t = hi - g_hi * (hi - lo) / (g_hi - g_lo)
            if not (lo < t < hi):
                t = 0.5 * (lo + hi)
        else:
            t = 0.5 * (lo + hi)
        gt = g(t)
        if gt > 0.0:
            lo, g_lo = t, gt
            if side == -1:
                g_hi *= 0.5
            side = -1
        else:
            hi, g_hi = t, gt
            if side == 1:
                g_lo *= 0.5
            side = 1
    return hi


class SwitchedArm:
    """Sub-steps and friction switches of a flexible-joint arm, whatever computes its dynamics.

    The integration of the module docstring, written once for the two-link
    arm (:class:`FlexibleJointArm`, analytic dynamics) and the n-joint arm
    (:class:`plant_fmu.nlink.FlexibleJointChain`, Pinocchio or the compiled
    rigid-body kernels). A subclass holds ``n``, the state ``x`` (``[q, q',
    qf, qf']``, 4n values), ``modes``, ``time``, ``omega``, ``max_substep``,
    ``internal_step``, per joint ``_frictional`` and ``_breakaway``, and
    ``_kernels`` (None for the pure-Python path), and provides:

    * ``_coriolis_rate()``: the Coriolis rate [1/s] at the current link speed;
    * ``_held_inputs(tau, tau_load)``: the 2n held inputs as one tuple (checked);
    * ``_field_for(u, modes, x)``: the vector field for held inputs and modes
      (stuck joints held at their angles in ``x``), opaque here;
    * ``_step_field(x, h, field)``: one Runge-Kutta step of it, a new state;
    * ``_event_values(x, u, modes, field)``: per joint a number that turns
      <= 0 when its mode must end (``s_i q'_i`` sliding, breakaway minus the
      holding torque's magnitude stuck);
    * ``_accelerations_and_holds(x, u, modes)``: link accelerations and the
      holding torques of the stuck joints for any modes;
    * ``_substeps_compiled(dt, count, u)``: with kernels, sub-steps up to the
      first that would end a mode, in one call; returns how many were taken.
    """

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


class FlexibleJointArm(SwitchedArm):
    """The two-link RLFJ arm as a stateful sampled-input plant.

    Parameters
    ----------
    params : ArmParameters
        Physical parameters (validated here).
    internal_step : float
        Largest sub-step [s] (module docstring, "Integration"); sub-steps are
        also kept below ``max_omega_h(omega) / omega``, which for the default
        arm (omega = 106 rad/s) is 1.39 ms and at K = 300 (180 rad/s) 0.82 ms.
    q0, qf0 : (2,) sequence of float, optional
        Initial link and motor angles [rad]; velocities start at zero.
    compiled : bool, optional
        Whether the Runge-Kutta steps run as compiled kernels
        (:func:`compiled_kernels`); default: as :mod:`cosim.fmi.jit` decides.

    Attributes
    ----------
    x : list of float, length 8
        The state ``[q, q', qf, qf']``.
    modes : list of int, length 2
        Friction mode per joint: ``+1``/``-1`` sliding, ``0`` stuck.
    time : float
        Simulation time [s] of the state.
    """

    #: Number of joints.
    n = 2

    def __init__(self, params: ArmParameters = ArmParameters(), internal_step: float = DEFAULT_INTERNAL_STEP,
                 q0: Sequence[float] = (0.0, 0.0), qf0: Optional[Sequence[float]] = None,
                 compiled: Optional[bool] = None):
        if not (math.isfinite(internal_step) and internal_step > 0.0):
            raise ValueError(f"internal_step = {internal_step!r} must be a finite number > 0")
        self.params = params.validate()
        self.internal_step = float(internal_step)
        self.omega = fastest_frequency(self.params)
        self.max_substep = substep_bound(self.omega, self.internal_step)
        self._speed_gain = coriolis_rate_gain(self.params)
        self.q0 = (float(q0[0]), float(q0[1]))
        self.qf0 = self.q0 if qf0 is None else (float(qf0[0]), float(qf0[1]))
        a, b, c, d, e = inertia_constants(params)
        p = params
        # Unpacked once per derivative call: attribute look-ups would
        # otherwise cost as much as the arithmetic.
        self._const = (a, 0.5 * b, c, d, e, p.K[0], p.K[1], 1.0 / p.J[0], 1.0 / p.J[1],
                       p.B[0], p.B[1],
                       p.alpha0[0], p.alpha1[0], p.beta1[0], p.alpha2[0], p.beta2[0],
                       p.alpha0[1], p.alpha1[1], p.beta1[1], p.alpha2[1], p.beta2[1])
        self._frictional = (has_friction(params, 0), has_friction(params, 1))
        self._breakaway = (breakaway(params, 0), breakaway(params, 1))
        self._field_key = self._field_fn = None
        self._kernels = compiled_kernels(compiled)
        if self._kernels is not None:
            import numpy as np

            self._np_array = np.array
            self._const_array = np.array(self._const)
            self._tableau = (np.array([list(row) + [0.0] * (7 - len(row)) for row in RK6_A]), np.array(RK6_B))
            self._sliding_friction = (float(p.alpha0[0] + p.alpha1[0] + p.alpha2[0]) != 0.0,
                                      float(p.alpha0[1] + p.alpha1[1] + p.alpha2[1]) != 0.0)
        self.reset()

    @property
    def compiled(self) -> bool:
        """Whether the Runge-Kutta steps run as compiled kernels."""
        return self._kernels is not None

    # ------------------------------------------------------------------ state
    def reset(self, time: float = 0.0) -> None:
        """Return to the initial state (at rest, at ``q0``, ``qf0``)."""
        q1, q2 = self.q0
        f1, f2 = self.qf0
        self.x = [q1, q2, 0.0, 0.0, f1, f2, 0.0, 0.0]
        self.time = float(time)
        self.modes = [1, 1]
        self._settle_modes((0.0,) * 4)

    @property
    def q(self) -> Tuple[float, float]:
        return (self.x[0], self.x[1])

    @property
    def dq(self) -> Tuple[float, float]:
        return (self.x[2], self.x[3])

    @property
    def qf(self) -> Tuple[float, float]:
        return (self.x[4], self.x[5])

    @property
    def dqf(self) -> Tuple[float, float]:
        return (self.x[6], self.x[7])

    def get_state(self) -> Dict[str, object]:
        """Everything that determines the future: state, modes, time."""
        return {"x": list(self.x), "modes": list(self.modes), "time": self.time}

    def set_state(self, state: Dict[str, object]) -> None:
        x = [float(v) for v in state["x"]]
        modes = [int(m) for m in state["modes"]]
        if len(x) != 8 or len(modes) != 2 or any(m not in (-1, 0, 1) for m in modes):
            raise ValueError(f"not a FlexibleJointArm state: {state!r}")
        self.x, self.modes, self.time = x, modes, float(state["time"])

    # ------------------------------------------------------------- dynamics
    def derivative(self, x: Sequence[float], tau: Sequence[float], tau_load: Sequence[float],
                   modes: Optional[Sequence[int]] = None) -> List[float]:
        """``x'`` for the given friction modes (default: the current ones).

        Parameters
        ----------
        x : (8,) sequence of float
        tau, tau_load : (2,) sequence of float
            Motor torque and load disturbance ``T_L`` [N.m].
        modes : (2,) sequence of int, optional

        Returns
        -------
        list of float, length 8
        """
        m = self.modes if modes is None else modes
        return self._rates(x, tau[0], tau[1], tau_load[0], tau_load[1], m[0], m[1])[0]

    def _rates(self, x, tau1, tau2, tl1, tl2, s1, s2):
        """State derivative and the holding torques of stuck joints.

        Returns ``(dx, hold1, hold2)``; ``hold_i`` is the friction torque that
        keeps a stuck joint i still (0 for a sliding joint).
        """
        (a, hb, c, d, e, K1, K2, iJ1, iJ2, B1, B2,
         f01, f11, b11, f21, b21, f02, f12, b12, f22, b22) = self._const
        q1, q2, v1, v2, f1, f2, w1, w2 = x
        c2 = cos(q2)
        hs = hb * sin(q2)
        m11 = a + 2.0 * hb * c2
        m12 = c + hb * c2
        g12 = e * cos(q1 + q2)
        k1 = K1 * (f1 - q1)
        k2 = K2 * (f2 - q2)
        # K z - Vm q' - G - T_L: what drives the links before friction
        r1 = k1 + hs * (v2 * v1 + (v1 + v2) * v2) - d * cos(q1) - g12 - tl1
        r2 = k2 - hs * v1 * v1 - g12 - tl2
        if s1 and f01 + f11 + f21:
            sp = v1 if v1 >= 0.0 else -v1
            r1 -= s1 * (f01 + f11 * exp(-b11 * sp) + f21 * (1.0 - exp(-b21 * sp)))
        if s2 and f02 + f12 + f22:
            sp = v2 if v2 >= 0.0 else -v2
            r2 -= s2 * (f02 + f12 * exp(-b12 * sp) + f22 * (1.0 - exp(-b22 * sp)))
        hold1 = hold2 = 0.0
        if s1 and s2:
            det = m11 * c - m12 * m12
            acc1 = (c * r1 - m12 * r2) / det
            acc2 = (m11 * r2 - m12 * r1) / det
        elif s2:  # joint 1 stuck: solve the free joint, then what holds joint 1
            acc1 = 0.0
            acc2 = r2 / c
            hold1 = r1 - m12 * acc2
        elif s1:
            acc2 = 0.0
            acc1 = r1 / m11
            hold2 = r2 - m12 * acc1
        else:
            acc1 = acc2 = 0.0
            hold1, hold2 = r1, r2
        dx = [v1, v2, acc1, acc2, w1, w2,
              (tau1 - B1 * w1 - k1) * iJ1,
              (tau2 - B2 * w2 - k2) * iJ2]
        return dx, hold1, hold2

    def _field(self, u, modes):
        """``x' = f(x)`` for held inputs and modes, as a closure on scalars.

        The same arithmetic as :meth:`_rates` (so results are bit-identical),
        with everything that is constant over a sub-step bound once: the Runge-Kutta
        stages then cost one call on eight floats each instead of a method
        call, a 21-constant unpack and list building.
        """
        key = (u, modes)
        if key == self._field_key:
            return self._field_fn
        (a, hb, c, d, e, K1, K2, iJ1, iJ2, B1, B2,
         f01, f11, b11, f21, b21, f02, f12, b12, f22, b22) = self._const
        tau1, tau2, tl1, tl2 = u
        s1, s2 = modes
        fr1 = bool(s1 and f01 + f11 + f21)
        fr2 = bool(s2 and f02 + f12 + f22)
        both, only2, only1 = bool(s1 and s2), bool(s2 and not s1), bool(s1 and not s2)

        def f(q1, q2, v1, v2, x1, x2, w1, w2):
            c2 = cos(q2)
            hs = hb * sin(q2)
            m11 = a + 2.0 * hb * c2
            m12 = c + hb * c2
            g12 = e * cos(q1 + q2)
            k1 = K1 * (x1 - q1)
            k2 = K2 * (x2 - q2)
            r1 = k1 + hs * (v2 * v1 + (v1 + v2) * v2) - d * cos(q1) - g12 - tl1
            r2 = k2 - hs * v1 * v1 - g12 - tl2
            if fr1:
                sp = v1 if v1 >= 0.0 else -v1
                r1 -= s1 * (f01 + f11 * exp(-b11 * sp) + f21 * (1.0 - exp(-b21 * sp)))
            if fr2:
                sp = v2 if v2 >= 0.0 else -v2
                r2 -= s2 * (f02 + f12 * exp(-b12 * sp) + f22 * (1.0 - exp(-b22 * sp)))
            if both:
                det = m11 * c - m12 * m12
                acc1 = (c * r1 - m12 * r2) / det
                acc2 = (m11 * r2 - m12 * r1) / det
            elif only2:
                acc1 = 0.0
                acc2 = r2 / c
            elif only1:
                acc2 = 0.0
                acc1 = r1 / m11
            else:
                acc1 = acc2 = 0.0
            return (v1, v2, acc1, acc2, w1, w2,
                    (tau1 - B1 * w1 - k1) * iJ1,
                    (tau2 - B2 * w2 - k2) * iJ2)

        self._field_key, self._field_fn = key, f
        return f

    def _rk6(self, x, h, u, modes):
        """One step of Butcher's seven-stage sixth-order Runge-Kutta method.

        Tableau (Butcher, *Numerical Methods for Ordinary Differential
        Equations*, the method with ``c = (0, 1/3, 2/3, 1/3, 1/2, 1/2, 1)``)::

            1/3 | 1/3
            2/3 | 0      2/3
            1/3 | 1/12   1/3    -1/12
            1/2 | -1/16  9/8    -3/16  -3/8
            1/2 | 0      9/8    -3/8   -3/4   1/2
            1   | 9/44   -9/11  63/44  18/11  0    -16/11
                  11/120 0      27/40  27/40  -4/15 -4/15 11/120

        Unrolled on the eight state scalars: at this size a loop or a list
        per stage costs more than the arithmetic. With compiled kernels one
        call does the whole step.
        """
        if self._kernels is not None:
            s1, s2 = modes
            a, b = self._tableau
            fr1, fr2 = self._sliding_friction
            return self._kernels.two_link_rk6(self._const_array, a, b, self._np_array(x, dtype=float), h,
                                              u[0], u[1], u[2], u[3], s1, s2, fr1 and s1 != 0,
                                              fr2 and s2 != 0).tolist()
        f = self._field(u, tuple(modes))
        x0, x1, x2, x3, x4, x5, x6, x7 = x
        h3, h23, h12, mh12 = h / 3.0, 2.0 * h / 3.0, h / 12.0, -h / 12.0
        a51, a52, a53, a54 = -h / 16.0, 9.0 * h / 8.0, -3.0 * h / 16.0, -3.0 * h / 8.0
        a62, a63, a64, a65 = 9.0 * h / 8.0, -3.0 * h / 8.0, -3.0 * h / 4.0, 0.5 * h
        a71, a72, a73, a74, a76 = (9.0 * h / 44.0, -9.0 * h / 11.0, 63.0 * h / 44.0, 18.0 * h / 11.0,
                                   -16.0 * h / 11.0)
        w1, w3, w5 = 11.0 * h / 120.0, 27.0 * h / 40.0, -4.0 * h / 15.0
        a0, a1, a2, a3, a4, a5, a6, a7 = f(x0, x1, x2, x3, x4, x5, x6, x7)
        b0, b1, b2, b3, b4, b5, b6, b7 = f(
            x0 + h3 * a0, x1 + h3 * a1,
            x2 + h3 * a2, x3 + h3 * a3,
            x4 + h3 * a4, x5 + h3 * a5,
            x6 + h3 * a6, x7 + h3 * a7)
        c0, c1, c2, c3, c4, c5, c6, c7 = f(
            x0 + h23 * b0, x1 + h23 * b1,
            x2 + h23 * b2, x3 + h23 * b3,
            x4 + h23 * b4, x5 + h23 * b5,
            x6 + h23 * b6, x7 + h23 * b7)
        d0, d1, d2, d3, d4, d5, d6, d7 = f(
            x0 + h12 * a0 + h3 * b0 + mh12 * c0,
            x1 + h12 * a1 + h3 * b1 + mh12 * c1,
            x2 + h12 * a2 + h3 * b2 + mh12 * c2,
            x3 + h12 * a3 + h3 * b3 + mh12 * c3,
            x4 + h12 * a4 + h3 * b4 + mh12 * c4,
            x5 + h12 * a5 + h3 * b5 + mh12 * c5,
            x6 + h12 * a6 + h3 * b6 + mh12 * c6,
            x7 + h12 * a7 + h3 * b7 + mh12 * c7)
        e0, e1, e2, e3, e4, e5, e6, e7 = f(
            x0 + a51 * a0 + a52 * b0 + a53 * c0 + a54 * d0,
            x1 + a51 * a1 + a52 * b1 + a53 * c1 + a54 * d1,
            x2 + a51 * a2 + a52 * b2 + a53 * c2 + a54 * d2,
            x3 + a51 * a3 + a52 * b3 + a53 * c3 + a54 * d3,
            x4 + a51 * a4 + a52 * b4 + a53 * c4 + a54 * d4,
            x5 + a51 * a5 + a52 * b5 + a53 * c5 + a54 * d5,
            x6 + a51 * a6 + a52 * b6 + a53 * c6 + a54 * d6,
            x7 + a51 * a7 + a52 * b7 + a53 * c7 + a54 * d7)
        g0, g1, g2, g3, g4, g5, g6, g7 = f(
            x0 + a62 * b0 + a63 * c0 + a64 * d0 + a65 * e0,
            x1 + a62 * b1 + a63 * c1 + a64 * d1 + a65 * e1,
            x2 + a62 * b2 + a63 * c2 + a64 * d2 + a65 * e2,
            x3 + a62 * b3 + a63 * c3 + a64 * d3 + a65 * e3,
            x4 + a62 * b4 + a63 * c4 + a64 * d4 + a65 * e4,
            x5 + a62 * b5 + a63 * c5 + a64 * d5 + a65 * e5,
            x6 + a62 * b6 + a63 * c6 + a64 * d6 + a65 * e6,
            x7 + a62 * b7 + a63 * c7 + a64 * d7 + a65 * e7)
        k0, k1, k2, k3, k4, k5, k6, k7 = f(
            x0 + a71 * a0 + a72 * b0 + a73 * c0 + a74 * d0 + a76 * g0,
            x1 + a71 * a1 + a72 * b1 + a73 * c1 + a74 * d1 + a76 * g1,
            x2 + a71 * a2 + a72 * b2 + a73 * c2 + a74 * d2 + a76 * g2,
            x3 + a71 * a3 + a72 * b3 + a73 * c3 + a74 * d3 + a76 * g3,
            x4 + a71 * a4 + a72 * b4 + a73 * c4 + a74 * d4 + a76 * g4,
            x5 + a71 * a5 + a72 * b5 + a73 * c5 + a74 * d5 + a76 * g5,
            x6 + a71 * a6 + a72 * b6 + a73 * c6 + a74 * d6 + a76 * g6,
            x7 + a71 * a7 + a72 * b7 + a73 * c7 + a74 * d7 + a76 * g7)
        return [
            x0 + w1 * (a0 + k0) + w3 * (c0 + d0) + w5 * (e0 + g0),
            x1 + w1 * (a1 + k1) + w3 * (c1 + d1) + w5 * (e1 + g1),
            x2 + w1 * (a2 + k2) + w3 * (c2 + d2) + w5 * (e2 + g2),
            x3 + w1 * (a3 + k3) + w3 * (c3 + d3) + w5 * (e3 + g3),
            x4 + w1 * (a4 + k4) + w3 * (c4 + d4) + w5 * (e4 + g4),
            x5 + w1 * (a5 + k5) + w3 * (c5 + d5) + w5 * (e5 + g5),
            x6 + w1 * (a6 + k6) + w3 * (c6 + d6) + w5 * (e6 + g6),
            x7 + w1 * (a7 + k7) + w3 * (c7 + d7) + w5 * (e7 + g7)]

    # ------------------------------------------------------------ switching
    def _event_values(self, x, u, modes, field=None):
        """Per joint, a function that turns negative when its mode must end.

        Sliding: ``s_i v_i`` (the velocity reached zero). Stuck: breakaway minus
        the holding torque's magnitude. Frictionless joints never switch.
        """
        out = [1.0, 1.0]
        stuck = modes[0] == 0 or modes[1] == 0
        holds = self._rates(x, *u, *modes)[1:] if stuck else (0.0, 0.0)
        for i in (0, 1):
            if not self._frictional[i]:
                continue
            if modes[i]:
                out[i] = modes[i] * x[2 + i]
            else:
                out[i] = self._breakaway[i] - abs(holds[i])
        return out

    # ------------------------------------------------------------ stepping
    def _coriolis_rate(self) -> float:
        return self._speed_gain * (abs(self.x[2]) + abs(self.x[3]))

    def _held_inputs(self, tau, tau_load) -> Tuple[float, ...]:
        tl = (0.0, 0.0) if tau_load is None else tau_load
        return (float(tau[0]), float(tau[1]), float(tl[0]), float(tl[1]))

    def _field_for(self, u, modes, x):
        return (u, modes)

    def _step_field(self, x, h, field):
        return self._rk6(x, h, *field)

    def _accelerations_and_holds(self, x, u, modes):
        dx, h1, h2 = self._rates(x, *u, *modes)
        return dx[2:4], (h1, h2)

    def _substeps_compiled(self, dt: float, count: int, u) -> int:
        """Take sub-steps in one kernel call until one would end a mode; return how many were taken.

        The arithmetic and event tests of :meth:`SwitchedArm._substep_with_events`
        without a Python call per sub-step: it stops before the sub-step after
        which a sliding joint's rate has crossed zero or a stuck joint's
        holding torque has passed its breakaway (that one the caller takes,
        locating the event).
        """
        s1, s2 = self.modes
        fr1, fr2 = self._frictional
        a, b = self._tableau
        slide1, slide2 = self._sliding_friction
        done, x = self._kernels.two_link_substeps(
            self._const_array, a, b, self._np_array(self.x, dtype=float), dt, count, u[0], u[1], u[2], u[3],
            s1, s2, slide1 and s1 != 0, slide2 and s2 != 0, s1 if fr1 else 0, s2 if fr2 else 0,
            self._breakaway[0] if fr1 and s1 == 0 else -1.0, self._breakaway[1] if fr2 and s2 == 0 else -1.0)
        if done:
            self.x = x.tolist()
        return done
