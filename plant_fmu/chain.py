"""The n-joint flexible-joint arm: eqs. (1)-(3) on a URDF arm, integrated like the two-link plant.

State ``x = [q, q', qf, qf']`` (4n reals) of eqs. (1)-(2) of docs/model.md::

    M(q) q'' + C(q, q') q' + G(q) + F(q') + T_L + K (q - qf) = 0        (1)
    J qf'' + B qf' - K (q - qf) = tau                                    (2)

with ``M``, ``C q' + G`` and the forward dynamics of the rigid links from
:class:`plant_fmu.rigid_body.RigidBodyArm` (Pinocchio), diagonal ``K``, ``J``,
``B`` and the friction ``F`` of eq. (3) per joint.

Friction and integration are those of :mod:`plant_fmu.integrator` (docs/model.md,
sections 1.2-1.3), for n joints, and the code that steps and switches is
the same (:class:`plant_fmu.integrator.SwitchedArm`); this class supplies the
dynamics:

* each frictional joint slides (mode ``+1``/``-1``, friction of (3)) or
  sticks (mode ``0``). The accelerations with a set S of stuck joints come
  from the coupled dynamics with ``q''_S = 0``: the articulated-body
  algorithm on the arm with the joints of S held at their (constant)
  angles. The torques that hold them are then the friction
  ``F_S = [K z - T_L - F_slide - M q'' - C q' - G]_S`` (RNEA), and a stuck
  joint breaks away when its holding torque exceeds ``alpha0 + alpha1``;
* stops and breakaways are located to 1e-13 of the step and the modes at
  rest chosen as in the two-link plant (:func:`plant_fmu.integrator.mode_trials`:
  fewest releases first);
* Butcher's sixth-order Runge-Kutta method with equal sub-steps no longer
  than ``internal_step`` and ``max_omega_h(lam) / lam``
  (:func:`plant_fmu.integrator.max_omega_h`) for ``lam`` the larger of ``omega``
  and ``rate``, where
  ``omega`` is the highest natural frequency of the arm linearised at
  sampled postures (:meth:`RigidBodyArm.fastest_frequency`, from M, K, J and
  the gravity stiffness) and ``rate = gain * sum |q'_j|`` the Coriolis rate
  (:meth:`RigidBodyArm.coriolis_rate_gain`) at the step's initial speed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .integrator import DEFAULT_INTERNAL_STEP, RK6_A, RK6_B, SwitchedArm, compiled_kernels, substep_bound
from .rigid_body import RigidBodyArm, require_pinocchio

Vec = Tuple[float, ...]

_RK_A = np.zeros((7, 7))
for _i, _row in enumerate(RK6_A):
    _RK_A[_i, :len(_row)] = _row
_RK_B = np.array(RK6_B)
# the compiled stages' tableau: a, then b as row 7 (plant_fmu._plant_kernels.chain_stage)
_RK_AB = np.vstack((_RK_A, _RK_B))


@dataclass(frozen=True)
class JointParameters:
    """Per-joint parameters of eqs. (1)-(3), each a tuple of n floats.

    Attributes
    ----------
    K, J, B : (n,) tuple of float
        Joint stiffness [N.m/rad], motor inertia [kg.m^2], motor viscous
        damping [N.m.s/rad].
    alpha0, alpha1, beta1, alpha2, beta2 : (n,) tuple of float
        Friction of eq. (3) [N.m, N.m, s/rad, N.m, s/rad].
    """

    K: Vec
    J: Vec
    B: Vec
    alpha0: Vec
    alpha1: Vec
    beta1: Vec
    alpha2: Vec
    beta2: Vec

    @classmethod
    def of(cls, record) -> "JointParameters":
        """The parameters held by any object with these attributes (a ``RobotSpec``)."""
        return cls(**{f.name: tuple(float(v) for v in getattr(record, f.name)) for f in fields(cls)})

    def problems(self, n: int) -> List[str]:
        """What makes these unusable for n joints (labels as the FMU's, ``K[1]`` = joint 1)."""
        found = []
        for f in fields(self):
            values = getattr(self, f.name)
            if len(values) != n:
                found.append(f"{f.name} has {len(values)} values for {n} joints")
                continue
            for i, v in enumerate(values):
                label = f"{f.name}[{i + 1}] = {v!r}"
                if not math.isfinite(v):
                    found.append(f"{label} is not finite")
                elif f.name in ("K", "J") and v <= 0.0:
                    found.append(f"{label} must be > 0")
                elif v < 0.0:
                    found.append(f"{label} must be >= 0")
        return found

    def validate(self, n: int) -> "JointParameters":
        """Raise ``ValueError`` naming every offending value; return self."""
        found = self.problems(n)
        if found:
            raise ValueError("invalid joint parameters: " + "; ".join(found))
        return self


class FlexibleJointChain(SwitchedArm):
    """An n-joint rigid-link flexible-joint arm as a stateful sampled-input plant.

    The n-joint counterpart of :class:`plant_fmu.model.FlexibleJointArm`, with
    the same methods (``reset``, ``step``, ``advance``, ``get_state``,
    ``set_state``, ``derivative``).

    Parameters
    ----------
    arm : RigidBodyArm
        The rigid links (URDF, gravity, payload).
    params : JointParameters
        K, J, B and friction (3) per joint (validated here).
    q0, qf0 : (n,) sequence of float, optional
        Initial link and motor angles [rad] (default zero; ``qf0`` defaults to
        ``q0``); velocities start at zero.
    internal_step : float
        Largest sub-step [s] (module docstring).
    lower, upper : (n,) sequence of float, optional
        Joint ranges [rad] over which the step-size bounds sample postures
        (default one turn).
    compiled : bool, optional
        Whether the Runge-Kutta steps run as compiled kernels, the rigid-body
        algorithms included (:func:`plant_fmu.integrator.compiled_kernels`; else
        numpy around Pinocchio); default: as :mod:`cosim.fmi.jit` decides.

    Attributes
    ----------
    x : ndarray, shape (4n,)
        The state ``[q, q', qf, qf']``.
    modes : list of int, length n
        Friction mode per joint: ``+1``/``-1`` sliding, ``0`` stuck.
    time : float
        Simulation time [s] of the state.
    omega, rate_gain : float
        The step-size bounds' frequency [rad/s] and Coriolis gain [1/rad].
    """

    def __init__(self, arm: RigidBodyArm, params: JointParameters, q0: Optional[Sequence[float]] = None,
                 qf0: Optional[Sequence[float]] = None, internal_step: float = DEFAULT_INTERNAL_STEP,
                 lower: Optional[Sequence[float]] = None, upper: Optional[Sequence[float]] = None,
                 compiled: Optional[bool] = None):
        self._pin = require_pinocchio()
        n = self.n = arm.n
        if not (math.isfinite(internal_step) and internal_step > 0.0):
            raise ValueError(f"internal_step = {internal_step!r} must be a finite number > 0")
        self.arm, self.params = arm, params.validate(n)
        self.q0 = self._vector("q0", np.zeros(n) if q0 is None else q0)
        self.qf0 = self.q0.copy() if qf0 is None else self._vector("qf0", qf0)
        p = params
        self._K, self._B = np.array(p.K), np.array(p.B)
        self._iJ = 1.0 / np.array(p.J)
        self._friction = tuple(np.array(getattr(p, k)) for k in ("alpha0", "alpha1", "beta1", "alpha2", "beta2"))
        self._frictional = [(p.alpha0[i], p.alpha1[i], p.alpha2[i]) != (0.0, 0.0, 0.0) for i in range(n)]
        self._breakaway = [p.alpha0[i] + p.alpha1[i] for i in range(n)]
        self.internal_step = float(internal_step)
        postures = arm.sample_postures(self.q0, [-math.pi] * n if lower is None else lower,
                                       [math.pi] * n if upper is None else upper)
        self.omega = arm.fastest_frequency(p.K, p.J, postures)
        self.rate_gain = arm.coriolis_rate_gain(postures)
        self.max_substep = substep_bound(self.omega, self.internal_step)
        self._stages = np.empty((7, 4 * n))
        # the part of x' linear in x (module docstring of _field): q' = v, qf' = w,
        # qf'' = (-K (qf - q) - B w) / J, and in the rows of q'' the spring torque K (qf - q)
        lin = np.zeros((4 * n, 4 * n))
        for i in range(n):
            K, iJ = self._K[i], self._iJ[i]
            lin[i, n + i] = 1.0
            lin[n + i, 2 * n + i], lin[n + i, i] = K, -K
            lin[2 * n + i, 3 * n + i] = 1.0
            lin[3 * n + i, i], lin[3 * n + i, 2 * n + i], lin[3 * n + i, 3 * n + i] = K * iJ, -K * iJ, -self._B[i] * iJ
        self._linear = lin
        self._zero = np.zeros(n)
        self._field_key = self._field_fn = None
        self._held_key = self._held = None
        self._mode_key = self._mode = None
        self._kernels = compiled_kernels(compiled)
        # the compiled stages' rows: the 7 stages' rates, the step's start, the stage's state;
        # views made once, as slicing would cost as much as the arithmetic
        self._work, self._scratch = np.zeros((9, 4 * n)), np.zeros((9, 4 * n))
        if self._kernels is not None:
            # the links as the compiled articulated-body algorithm takes them, and its workspace
            self._chain = arm.chain_arrays()
            self._chain_ws = np.zeros((n, 6, self._kernels.WS_COLUMNS))
            self._breakaway_array, self._hold = np.array(self._breakaway, dtype=float), np.zeros(n)
        self.reset()

    @property
    def compiled(self) -> bool:
        """Whether the Runge-Kutta stages run as compiled kernels."""
        return self._kernels is not None

    def _vector(self, name, values) -> np.ndarray:
        out = np.array([float(v) for v in values])
        if out.shape != (self.n,) or not np.all(np.isfinite(out)):
            raise ValueError(f"{name} = {list(values)!r} must be {self.n} finite numbers")
        return out

    # ------------------------------------------------------------------ state
    def reset(self, time: float = 0.0) -> None:
        """Return to the initial state (at rest, at ``q0``, ``qf0``)."""
        n = self.n
        self.x = np.concatenate((self.q0, np.zeros(n), self.qf0, np.zeros(n)))
        self.time = float(time)
        self.modes = [1] * n
        self._settle_modes((0.0,) * (2 * n))

    @property
    def q(self) -> np.ndarray:
        return self.x[:self.n].copy()

    @property
    def dq(self) -> np.ndarray:
        return self.x[self.n:2 * self.n].copy()

    @property
    def qf(self) -> np.ndarray:
        return self.x[2 * self.n:3 * self.n].copy()

    @property
    def dqf(self) -> np.ndarray:
        return self.x[3 * self.n:].copy()

    def get_state(self) -> Dict[str, object]:
        """Everything that determines the future: state, modes, time (JSON-able)."""
        return {"x": self.x.tolist(), "modes": list(self.modes), "time": self.time}

    def set_state(self, state: Dict[str, object]) -> None:
        x = [float(v) for v in state["x"]]
        modes = [int(m) for m in state["modes"]]
        if len(x) != 4 * self.n or len(modes) != self.n or any(m not in (-1, 0, 1) for m in modes):
            raise ValueError(f"not a state of this {self.n}-joint arm: {state!r}")
        self.x, self.modes, self.time = np.array(x), modes, float(state["time"])

    def total_energy(self, x: Optional[np.ndarray] = None) -> float:
        """``1/2 q'^T M q' + U(q) + 1/2 qf'^T J qf' + 1/2 (q - qf)^T K (q - qf)`` [J].

        It obeys ``dE/dt = qf'^T tau - qf'^T B qf' - q'^T (F + T_L)``.
        """
        n, x = self.n, self.x if x is None else np.asarray(x, float)
        q, v, qf, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        z = q - qf
        return (self.arm.kinetic_energy(q, v) + self.arm.potential_energy(q)
                + 0.5 * float(np.sum(w * w / self._iJ)) + 0.5 * float(np.sum(self._K * z * z)))

    # ------------------------------------------------------------- dynamics
    def _signs(self, modes) -> np.ndarray:
        """Per joint, the sign of the sliding friction term (0 if stuck or frictionless)."""
        return np.array([float(m) if fr else 0.0 for m, fr in zip(modes, self._frictional)])

    def _drive(self, q, v, qf, tl, signs) -> Tuple[np.ndarray, np.ndarray]:
        """``(K z, K z - T_L - F_slide)``: the spring torque and what drives the links."""
        k = self._K * (qf - q)
        r = k - tl
        if signs.any():
            a0, a1, b1, a2, b2 = self._friction
            sp = np.abs(v)
            r = r - signs * (a0 + a1 * np.exp(-b1 * sp) + a2 * (1.0 - np.exp(-b2 * sp)))
        return k, r

    def _held_arm(self, stuck: Tuple[int, ...], x: np.ndarray):
        """The links with the joints ``stuck`` held at their angles in ``x``: (model, data, free)."""
        key = (stuck, tuple(x[i] for i in stuck))
        if key != self._held_key:
            pin = self._pin
            full = self.arm.model
            free = np.array([i for i in range(self.n) if i not in stuck], dtype=int)
            model = data = None
            if len(free):
                q_ref = np.array(x[:self.n])
                # joint i of the arm is Pinocchio's joint i + 1 (0 is the world)
                model = pin.buildReducedModel(full, [i + 1 for i in stuck], q_ref)
                model.gravity = full.gravity
                data = model.createData()
            self._held_key, self._held = key, (model, data, free)
        return self._held

    def _field(self, u: Tuple[float, ...], modes: Tuple[int, ...], x: np.ndarray):
        """``x' = f(x, out)`` for held inputs and modes (stuck joints held at their angles in ``x``).

        ``f`` writes ``x'`` into ``out`` (shape (4n,)) and returns it. All of
        eqs. (1)-(2) but the link accelerations is linear in ``x``: one
        matrix product gives ``q'``, ``qf'``, ``qf''`` and the spring and load
        torques ``K z - T_L``; friction is subtracted from those and the
        accelerations replace them. At these sizes numpy's cost is per call,
        not per element, so fewer and larger operations are what pays.
        """
        n = self.n
        held = self._held_angles(modes, x)
        key = (u, modes, held)
        if key == self._field_key:
            return self._field_fn
        (signs, sliding, sliding_const, decay, rates, model, data, free, free_v, stage) = self._mode_for(
            modes, held, x)
        tau, tl = np.array(u[:n]), np.array(u[n:])
        lin = self._linear
        drive = -tl - sliding_const
        const = np.concatenate((self._zero, drive, self._zero, tau * self._iJ))
        aba, matmul, exp, absolute = self._pin.aba, np.matmul, np.exp, np.abs
        n2 = 2 * n

        def driven(x, out):
            """Write x' into ``out``, with the torque that drives the links where q'' goes; return that part."""
            matmul(lin, x, out=out)
            out += const
            r = out[n:n2]
            if sliding:
                r -= decay @ exp(rates * absolute(x[n:n2])).ravel()
            return r

        if stage is not None:
            chain_aba, (geo, inertia, grav), ws = self._kernels.chain_aba, self._chain, self._chain_ws
            locked = free

            def f(x, out):
                r = driven(x, out)
                chain_aba(geo, inertia, grav, locked, x[:n], x[n:n2], r, r, ws)
                return out
        elif free is None:
            def f(x, out):
                out[n:n2] = aba(model, data, x[:n], x[n:n2], driven(x, out))
                return out
        else:
            def f(x, out):
                r = driven(x, out)
                acc = aba(model, data, x[free], x[free_v], r[free]) if model is not None else 0.0
                r[:] = 0.0
                out[free_v] = acc
                return out

        if stage is not None:
            stage[3] = drive
            stage[4] = tau * self._iJ
            f.stage = (stage, sliding, free)
        self._field_key, self._field_fn = key, f
        return f

    def _held_angles(self, modes, x) -> Tuple[float, ...]:
        """The angles of the stuck joints (frictional, mode 0) in ``x``."""
        if 0 not in modes:
            return ()
        return tuple(x[i] for i in range(self.n) if modes[i] == 0 and self._frictional[i])

    def _mode_for(self, modes, held, x):
        """:meth:`_mode_constants`, kept while the modes and held angles last (steps without a switch)."""
        if (modes, held) != self._mode_key:
            stuck = tuple(i for i in range(self.n) if modes[i] == 0 and self._frictional[i])
            self._mode_key, self._mode = (modes, held), self._mode_constants(modes, stuck, x)
        return self._mode

    def _mode_constants(self, modes, stuck, x):
        """The parts of :meth:`_field` fixed by the modes (and the angles of the stuck joints)."""
        signs = self._signs(modes)
        sliding = bool(signs.any())
        a0, a1, b1, a2, b2 = self._friction
        # sliding friction (3) = s (alpha0 + alpha2) + s alpha1 e^(-beta1 |v|) - s alpha2 e^(-beta2 |v|):
        # its constant part joins the load torque, the rest is one product with [e1, e2]
        decay = np.hstack((np.diag(signs * a1), -np.diag(signs * a2)))
        rates = -np.vstack((b1, b2))
        stage = None
        if self._kernels is not None:
            # rows of chain_stage's constants (3 and 4 follow the inputs); the compiled
            # forward dynamics hold the stuck joints themselves, given as the mask in `free`
            stage = np.array([self._K, self._iJ, self._B * self._iJ, self._zero, self._zero,
                              signs * a1, b1, signs * a2, b2])
            model = data = free_v = None
            free = np.array([1 if i in stuck else 0 for i in range(self.n)], dtype=np.int64)
        elif not stuck:
            model, data, free, free_v = self.arm.model, self.arm.data, None, None
        else:
            model, data, free = self._held_arm(stuck, x)
            free_v = free + self.n
        return (signs, sliding, signs * (a0 + a2), decay, rates, model, data, free, free_v, stage)

    def derivative(self, x, tau: Sequence[float], tau_load: Sequence[float],
                   modes: Optional[Sequence[int]] = None) -> np.ndarray:
        """``x'`` for the given friction modes (default: the current ones).

        Parameters
        ----------
        x : (4n,) array_like
        tau, tau_load : (n,) sequence of float
            Motor torque and load disturbance ``T_L`` [N.m].
        modes : (n,) sequence of int, optional

        Returns
        -------
        ndarray, shape (4n,)
        """
        x = np.asarray(x, float)
        u = tuple(float(v) for v in tau) + tuple(float(v) for v in tau_load)
        return self._field(u, tuple(self.modes if modes is None else modes), x)(x, np.empty(4 * self.n))

    def holding_torques(self, x, u: Tuple[float, ...], modes: Sequence[int], acc: np.ndarray) -> np.ndarray:
        """Friction torques that keep the stuck joints still, shape (n,) (0 elsewhere).

        ``acc`` are the link accelerations of the coupled dynamics with the
        stuck joints' accelerations zero; the rest of (1) is what friction must
        supply: ``[K z - T_L - F_slide - (M q'' + C q' + G)]_S`` (RNEA).
        """
        n = self.n
        q, v, qf = x[:n], x[n:2 * n], x[2 * n:3 * n]
        _, r = self._drive(q, v, qf, np.array(u[n:]), self._signs(modes))
        hold = r - self._pin.rnea(self.arm.model, self.arm.data, q, v, acc)
        return np.where(np.array(modes) == 0, hold, 0.0)

    def _dense(self, x, u, modes) -> Tuple[np.ndarray, np.ndarray]:
        """Link accelerations and holding torques for any modes, from M (CRBA) and a linear solve.

        Used where many mode sets are tried at one state (:meth:`_settle_modes`)
        and building a held arm for each would cost more.
        """
        n = self.n
        q, v, qf = x[:n], x[n:2 * n], x[2 * n:3 * n]
        _, r = self._drive(q, v, qf, np.array(u[n:]), self._signs(modes))
        rest = r - self.arm.bias(q, v)
        stuck = [i for i in range(n) if modes[i] == 0 and self._frictional[i]]
        free = [i for i in range(n) if i not in stuck]
        acc = np.zeros(n)
        if free:
            m = self.arm.mass_matrix(q)
            acc[free] = np.linalg.solve(m[np.ix_(free, free)], rest[free])
            hold = rest - m @ acc
        else:
            hold = rest
        hold[free] = 0.0
        return acc, hold

    def _rk6(self, x: np.ndarray, h: float, f) -> np.ndarray:
        """One step of Butcher's sixth-order method (tableau of :mod:`plant_fmu.integrator`)."""
        stage = getattr(f, "stage", None)
        if stage is not None:
            return self._rk6_compiled(x, h, *stage)
        k = self._stages
        ha = h * _RK_A
        f(x, k[0])
        for i in range(1, 7):
            f(x + ha[i, :i] @ k[:i], k[i])
        return x + (h * _RK_B) @ k

    def _rk6_compiled(self, x, h, c, sliding, locked):
        """:meth:`_rk6` as one compiled kernel (stages and the articulated-body algorithm)."""
        w = self._work
        w[7] = x
        self._kernels.chain_rk6(c, _RK_AB, w, h, sliding, *self._chain, locked, self._chain_ws)
        return w[8].copy()

    def _holding_compiled(self, x, modes, c, sliding, locked):
        """:meth:`holding_torques` at the accelerations of the field, by a compiled kernel."""
        w = self._scratch
        w[7] = x
        hold = np.empty(self.n)
        self._kernels.chain_holding(c, _RK_AB, w, sliding, *self._chain, locked, self._chain_ws, hold)
        return hold

    # ------------------------------------------------------------ switching
    def _event_values(self, x, u, modes, f) -> List[float]:
        """Per joint, a number that turns <= 0 when its mode must end (as in the two-link plant)."""
        n = self.n
        out = [1.0] * n
        if 0 in modes:
            stage = getattr(f, "stage", None)
            if stage is not None:
                hold = self._holding_compiled(x, modes, *stage)
            else:
                hold = self.holding_torques(x, u, modes, f(x, np.empty(4 * n))[n:2 * n])
        for i in range(n):
            if not self._frictional[i]:
                continue
            if modes[i]:
                out[i] = modes[i] * float(x[n + i])
            else:
                out[i] = self._breakaway[i] - abs(float(hold[i]))
        return out

    # ------------------------------------------------------------ stepping
    def _coriolis_rate(self) -> float:
        return self.rate_gain * float(np.sum(np.abs(self.x[self.n:2 * self.n])))

    def _held_inputs(self, tau, tau_load) -> Tuple[float, ...]:
        n = self.n
        torques = tuple(float(v) for v in tau)
        loads = tuple(float(v) for v in tau_load) if tau_load is not None else (0.0,) * n
        # each on its own: 5 torques and 7 loads must not pass as 12 values
        if len(torques) != n or len(loads) != n:
            raise ValueError(f"expected {n} torques and {n} load torques, got {len(torques)} and {len(loads)}")
        return torques + loads

    def _field_for(self, u, modes, x):
        return self._field(u, modes, x)

    def _step_field(self, x, h, field):
        return self._rk6(x, h, field)

    def _accelerations_and_holds(self, x, u, modes):
        return self._dense(x, u, modes)

    def _substeps_compiled(self, dt: float, count: int, u: Tuple[float, ...]) -> int:
        """Take sub-steps in one kernel call until one would end a mode; return how many were taken.

        The same arithmetic and event tests as :meth:`_substep_with_events`
        without a Python call per sub-step; it stops before the first
        sub-step after which a sliding joint's rate has crossed zero or a
        stuck joint's holding torque has passed its breakaway (that one
        :meth:`_substep_with_events` takes, locating the event).
        """
        n, modes = self.n, tuple(self.modes)
        signs, sliding, sliding_const, *_, locked, _, c = self._mode_for(modes, self._held_angles(modes, self.x),
                                                                         self.x)
        # the rows of the inputs, as _field writes them; the field it keeps no longer matches them
        c[3] = -np.array(u[n:]) - sliding_const
        c[4] = np.array(u[:n]) * self._iJ
        self._field_key = None
        w = self._work
        w[7] = self.x
        # the signs of the sliding friction are the modes where a joint can switch, else 0
        done = self._kernels.chain_substeps(c, _RK_AB, w, dt, count, sliding, *self._chain, locked,
                                            self._chain_ws, signs, self._breakaway_array,
                                            self._scratch, self._hold)
        if done:
            self.x = w[7].copy()
        return done
