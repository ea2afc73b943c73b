"""The two-link flexible-joint arm of the paper as a plant: eqs. (1)-(3) and their integration.

State ``x = [q1, q2, q1', q2', qf1, qf2, qf1', qf2']`` of eqs. (1)-(2)
(see :mod:`plant_fmu.dynamics`), friction (3) as a set-valued law and
Butcher's sixth-order Runge-Kutta method with located switches, both of
:mod:`plant_fmu.integrator`. The equations are
:func:`plant_fmu._plant_kernels.two_link_rates` and ``two_link_holds``,
which this class calls as plain Python and whose compiled twins the
compiled path steps with.
"""
from __future__ import annotations

import functools
import math
from typing import Dict, List, Optional, Sequence, Tuple

from ._plant_kernels import two_link_holds, two_link_rates
from .dynamics import ArmParameters, coriolis_rate_gain, fastest_frequency, inertia_constants
from .friction import breakaway, has_friction
from .integrator import DEFAULT_INTERNAL_STEP, RK6_A, RK6_B, SwitchedArm, compiled_kernels, substep_bound

__all__ = ["DEFAULT_INTERNAL_STEP", "FlexibleJointArm"]


class FlexibleJointArm(SwitchedArm):
    """The two-link RLFJ arm as a stateful sampled-input plant.

    Parameters
    ----------
    params : ArmParameters
        Physical parameters (validated here).
    internal_step : float
        Largest sub-step [s] (:mod:`plant_fmu.integrator`, "Integration"); sub-steps are
        also kept below ``max_omega_h(omega) / omega``, which for the default
        arm (omega = 106 rad/s) is 1.39 ms and at K = 300 (180 rad/s) 0.82 ms.
    q0, qf0 : (2,) sequence of float, optional
        Initial link and motor angles [rad]; velocities start at zero.
    compiled : bool, optional
        Whether the Runge-Kutta steps run as compiled kernels
        (:func:`plant_fmu.integrator.compiled_kernels`); default: as
        :mod:`cosim.fmi.jit` decides.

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
        # whether a joint that slides feels the friction of (3) at all
        self._sliding_friction = (float(p.alpha0[0] + p.alpha1[0] + p.alpha2[0]) != 0.0,
                                  float(p.alpha0[1] + p.alpha1[1] + p.alpha2[1]) != 0.0)
        self._field_key = self._field_fn = None
        self._kernels = compiled_kernels(compiled)
        if self._kernels is not None:
            import numpy as np

            self._np_array = np.array
            self._const_array = np.array(self._const)
            self._tableau = (np.array([list(row) + [0.0] * (7 - len(row)) for row in RK6_A]), np.array(RK6_B))
            # the kernels' scratch: the stages, the end of a step
            self._stages, self._end = np.empty((8, 8)), np.empty(8)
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
        s1, s2 = self.modes if modes is None else modes
        return list(two_link_rates(self._const, tau[0], tau[1], tau_load[0], tau_load[1], s1, s2,
                                   *self._slides(s1, s2), *x))

    def _slides(self, s1: int, s2: int) -> Tuple[bool, bool]:
        """Per joint, whether it slides against friction in the modes ``s1, s2``."""
        fr1, fr2 = self._sliding_friction
        return bool(s1 and fr1), bool(s2 and fr2)

    def _holds(self, x, u, modes) -> Tuple[float, float]:
        """The friction torques that hold the stuck joints (0 for a sliding one)."""
        s1, s2 = modes
        return two_link_holds(self._const, u[2], u[3], s1, s2, *self._slides(s1, s2), x[0], x[1], x[2], x[3],
                              x[4], x[5])

    def _field(self, u, modes):
        """``x' = f(x)`` for held inputs and modes: :func:`two_link_rates` with them bound.

        The Runge-Kutta stages then cost one call on eight floats each; kept
        while the inputs and modes last.
        """
        key = (u, modes)
        if key != self._field_key:
            s1, s2 = modes
            f = functools.partial(two_link_rates, self._const, *u, s1, s2, *self._slides(s1, s2))
            self._field_key, self._field_fn = key, f
        return self._field_fn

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
            self._kernels.two_link_rk6(self._const_array, a, b, self._np_array(x, dtype=float), h,
                                       u[0], u[1], u[2], u[3], s1, s2, fr1 and s1 != 0, fr2 and s2 != 0,
                                       self._stages, self._end)
            return self._end.tolist()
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
        holds = self._holds(x, u, modes)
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
        return self.derivative(x, u[:2], u[2:], modes)[2:4], self._holds(x, u, modes)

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
        x = self._np_array(self.x, dtype=float)
        done = self._kernels.two_link_substeps(
            self._const_array, a, b, x, dt, count, u[0], u[1], u[2], u[3],
            s1, s2, slide1 and s1 != 0, slide2 and s2 != 0, s1 if fr1 else 0, s2 if fr2 else 0,
            self._breakaway[0] if fr1 and s1 == 0 else -1.0, self._breakaway[1] if fr2 and s2 == 0 else -1.0,
            self._stages, self._end)
        if done:
            self.x = x.tolist()
        return done
