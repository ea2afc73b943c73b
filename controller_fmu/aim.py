"""Adaptive integral manifold (AIM) baseline controller (docs/model.md, section 4).

The paper compares its composite NN controller with "the adaptive integral
manifold approach" (Ghorbel & Spong; Spong) without printing that method's
equations. This module implements the reconstruction of docs/model.md,
section 4, in the paper's notation and with the paper's equation numbers:

Notation (n = 2 joints, p = 12 parameters)
------------------------------------------
``e, r``          tracking error ``q_d - q`` (11) and filtered error ``e' + Lambda e`` (12)
``v, a``          reference velocity ``q_d' + Lambda e`` and acceleration ``q_d'' + Lambda e'``
``Y(q, q', v, a)`` regressor of the rigid slow model (6), (n, p): :func:`regressor`
``theta``         ``[a + J1, b, c, d, e, J2, B1, B2, fc1, fc2, fv1, fv2]``: the lumped
                  constants of section 4 of the paper, motor inertia and damping, and
                  Coulomb ``fc sgn(q')`` and viscous ``fv q'`` link friction
``tau0``          Slotine-Li slow control ``Y theta^ + Kv r`` (plays the role of (35))
``h0``            zero-order integral manifold (27): ``tau0 - J q'' - B q'``
``tau1``          corrective control, ``gamma tau1 = Kf K_nom^-1 h0'`` (from (28)-(29))
``tauf``          fast damping (14): ``-Kf z'``, ``z = qf - q`` (16)
``tau``           ``tau0 + gamma tau1 + tauf`` ((13) with ``tau_s = tau0 + gamma tau1``, (22))

Why the corrective term has this form: (28) says the spring torque
``h = K z`` lags ``h0`` by ``gamma K K2 K^-1 h0'``, and (29) shows that lag
entering the link dynamics. With ``K2 = gamma Kf`` (15) and
``K = K1 / gamma^2`` (5), the lag is ``Kf K^-1 h0'`` whatever ``gamma`` is,
so the corrective torque that cancels it to first order is
``gamma tau1 = Kf K_nom^-1 h0'``, with the controller's own nominal
stiffness (as the composite controller uses ``K_nom`` in (50)). ``gamma``
only scales the reported ``tau1``; ``gamma = 0`` drops the correction and
leaves the rigid adaptive law plus fast damping.

Decisions of this module, where docs/model.md, section 4.1, is silent:

* **Deviation: h0' by filtered backward difference instead of symbolic
  differentiation.** The classical method differentiates (27) symbolically
  along the estimated rigid model. Here ``h0`` is evaluated at every sample
  and ``h0'`` is the backward-Euler discretisation of the filter
  ``s / (T s + 1)`` (``T = h0_filter``, a parameter)::

      h0'_k = (T h0'_{k-1} + h0_k - h0_{k-1}) / (T + dt)

  ``T = 0`` is the raw backward difference. The filter is stable for every
  ``T >= 0`` and step. tau0 contains ``fc^ sgn(q')``, which jumps at each
  velocity reversal; the symbolic derivative would be an impulse there, the
  filter turns it into a kick of height ``2 fc^ Kf / (K_nom T)`` decaying with
  ``T``. ``T`` must stay below the lag being cancelled (``Kf / K_nom =
  0.03 s`` by default) for the correction to lead at all; the default
  ``T = 0.01 s`` is a third of it. The first sample has no predecessor, so
  ``h0'`` starts at 0.
* **q'' and J in h0.** (27) needs ``J q''`` along the rigid model. ``q''`` is
  taken as ``a``, the acceleration the Slotine-Li law imposes on the estimated
  rigid model on the manifold ``r = 0``: it needs no inverse of the estimated
  inertia (singular at ``theta^ = 0``), and differs from the full model's by
  ``O(r)``, multiplied by the O(gamma) inertia J. ``J1`` cannot be separated
  from ``a`` in theta_1 (the rigid model is linear in ``a + J1`` only), so it
  is taken equal to ``J2^ = theta^_6`` (identical drives, as in the nominal
  plant). ``B`` is ``theta^_7, theta^_8``.
* **Bounding modification: projection** onto the ball
  ``|theta^| <= theta_bound``, not sigma-modification. Projection needs a
  bound on the true parameters, and only that (100 against ``|theta| = 65.5``
  for the nominal arm); it leaves the Slotine-Li law untouched inside the
  ball, so tracking is not biased. A sigma-modification
  ``-sigma Gamma (theta^ - theta0)`` leaks all the time: to hold the
  friction estimate near its 36 N.m the filtered error must settle at
  ``r ~ sigma fc / |Y_fc|``, a steady tracking error proportional to sigma,
  and its bound ``|Y^T r| / sigma`` grows as sigma shrinks. The NN's
  e-modification avoids that leak by scaling with ``|xi|``; projection
  avoids it without a second tuning knob.
* **Discretisation** (sampled-data controller, inputs held over
  ``[t, t + h]``): ``theta^' = Gamma_theta Y^T r`` has a held right-hand
  side, so Euler is exact for it; the projection is applied at the end of
  each step. The ball is convex and contains the true theta, so the
  projection never increases ``|theta^ - theta|`` (the Lyapunov term of the
  unmodified law), and ``|theta^| <= theta_bound`` holds at every sample by
  construction.
* **Adaptation gain.** The paper gives none for its AIM baseline. The
  regressor is not bounded like the NN's sigmoids: ``a = q_d'' + Lambda e'``
  reaches 19 rad/s^2 in the start-up transient (the arm at rest, ``q_d'(0) =
  A omega``), so ``Gamma_theta Y Y^T`` is some hundred times the NN's
  ``Gamma0 sigma^T sigma`` at equal gain. On the nominal loop (1 ms step,
  zero estimates) the adaptive loop diverges for ``Gamma_theta >= 0.5`` (at
  t = 20 s; 1: 8.9 s; 10: 0.1 s), where the slowly excited estimates
  (J2, B) drift under the unmodelled joint flexibility; the default 0.1 keeps
  a factor of five from that edge. The other gains are the composite
  controller's (Lambda, Kv, Kf, K_nom, gamma), so the two laws differ only in
  what replaces the NN.
* **Friction columns** use ``sgn(q')`` with ``sgn(0) = 0``, the same signal
  the NN input x (33) gets, so neither controller sees more than the other.
  The plant's Stribeck friction (3) is not in the span of the regressor:
  that is the paper's argument for NNs. The "true" Coulomb level is
  ``alpha0 + alpha2`` (the sliding level above 0.1 rad/s), viscous 0.
* ``qf`` is an input for port compatibility with the composite controller;
  the law uses only ``qf'`` (through z').
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional, Protocol, Sequence, Tuple

from .params import (PAPER_GAMMA, PAPER_K_NOM, PAPER_KF, PAPER_KV, PAPER_LAMBDA, ParameterError,
                     ReferenceSettings, StateError)
from .reference import SineReference
from .sampled import SampledController, float_vector

Vec = Tuple[float, ...]


N_JOINTS = 2
#: Names of the entries of theta, in order.
PARAMETER_NAMES = ("a+J1", "b", "c", "d", "e", "J2", "B1", "B2", "fc1", "fc2", "fv1", "fv2")
#: SI unit of each entry of theta.
PARAMETER_UNITS = ("kg.m2", "kg.m2", "kg.m2", "N.m", "N.m", "kg.m2", "N.m.s/rad", "N.m.s/rad",
                   "N.m", "N.m", "N.m.s/rad", "N.m.s/rad")
N_PARAMETERS = len(PARAMETER_NAMES)


# ------------------------------------------------------------------ the rigid model
def sgn(v: float) -> float:
    """``sgn`` with ``sgn(0) = 0``, as in the NN input (33)."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def regressor(q: Sequence[float], dq: Sequence[float], v: Sequence[float],
              a: Sequence[float]) -> Tuple[Vec, Vec]:
    """Regressor ``Y(q, q', v, a)`` of the rigid slow model (6) (docs/model.md, section 4.1).

    ``Y theta = (M(q) + J) a + (Vm(q, q') + B) v + G(q) + fc sgn(q') + fv q'``
    for the two-link arm of the paper's section 4 and
    ``theta = [a + J1, b, c, d, e, J2, B1, B2, fc1, fc2, fv1, fv2]``.

    Parameters
    ----------
    q, dq : (2,) sequence of float
        Link angles [rad] and rates [rad/s].
    v, a : (2,) sequence of float
        The vectors multiplying ``Vm + B`` and ``M + J`` [rad/s, rad/s^2]; in
        the Slotine-Li law ``v = q_d' + Lambda e``, ``a = q_d'' + Lambda e'``.

    Returns
    -------
    Y : tuple of two (12,) tuples
        The rows of Y.
    """
    q1, q2 = q
    dq1, dq2 = dq
    v1, v2 = v
    a1, a2 = a
    c2, s2 = math.cos(q2), math.sin(q2)
    c1, c12 = math.cos(q1), math.cos(q1 + q2)
    row1 = (a1, c2 * (a1 + 0.5 * a2) - 0.5 * s2 * (dq2 * v1 + (dq1 + dq2) * v2), a2, c1, c12, 0.0,
            v1, 0.0, sgn(dq1), 0.0, dq1, 0.0)
    row2 = (0.0, 0.5 * c2 * a1 + 0.5 * s2 * dq1 * v1, a1 + a2, 0.0, c12, a2, 0.0, v2, 0.0, sgn(dq2),
            0.0, dq2)
    return row1, row2


def arm_theta(l: Sequence[float], m: Sequence[float], g0: float, J: Sequence[float],
              B: Sequence[float], fc: Sequence[float] = (0.0, 0.0),
              fv: Sequence[float] = (0.0, 0.0)) -> Vec:
    """The parameter vector theta of an arm with the given physical constants.

    ``a, b, c, d, e`` are the lumped constants of the paper's section 4
    (docs/model.md, section 1.1). Only ``a + J1`` is identifiable, so J1 is
    folded into the first entry.

    Returns
    -------
    theta : (12,) tuple of float
    """
    (l1, l2), (m1, m2) = l, m
    a = l2 * l2 * m2 + l1 * l1 * (m1 + m2)
    b = 2.0 * l1 * l2 * m2
    c = l2 * l2 * m2
    d = (m1 + m2) * l1 * g0
    e = m2 * l2 * g0
    return tuple(float(x) for x in (a + J[0], b, c, d, e, J[1], B[0], B[1], fc[0], fc[1], fv[0], fv[1]))


#: theta of the nominal plant (docs/model.md, section 1.4): Coulomb level
#: alpha0 + alpha2 of (3), no viscous link friction.
NOMINAL_THETA = arm_theta((1.0, 1.0), (0.8, 2.3), 9.8, (0.01, 0.01), (0.1, 0.1),
                          fc=(35.0 + 0.9, 38.0 + 0.95))


def times(Y: Tuple[Vec, Vec], theta: Sequence[float]) -> Vec:
    """``Y theta``, (2,)."""
    return tuple(math.fsum(y * t for y, t in zip(row, theta)) for row in Y)


def transpose_times(Y: Tuple[Vec, Vec], r: Sequence[float]) -> Vec:
    """``Y^T r``, (12,): the direction of the parameter update."""
    row1, row2 = Y
    r1, r2 = r
    return tuple(y1 * r1 + y2 * r2 for y1, y2 in zip(row1, row2))


def project(theta: Sequence[float], bound: float) -> Vec:
    """Euclidean projection of theta onto the ball ``|theta| <= bound``."""
    norm = math.sqrt(math.fsum(t * t for t in theta))
    if norm <= bound:
        return tuple(theta)
    scale = bound / norm
    return tuple(t * scale for t in theta)


def filtered_difference(h0: Sequence[float], h0_last: Sequence[float], dh0_last: Sequence[float],
                        dt: float, T: float) -> Vec:
    """``h0'`` by the filtered backward difference of the module docstring.

    ``(T dh0_last + h0 - h0_last) / (T + dt)`` per joint; ``dh0_last`` when
    ``T + dt == 0`` (a zero step carries no slope information).
    """
    den = T + dt
    if den == 0.0:
        return tuple(dh0_last)
    return tuple((T * d + (x - x0)) / den for x, x0, d in zip(h0, h0_last, dh0_last))


# ------------------------------------------------------------- the regressor hooks
class Regressor(Protocol):
    """What the AIM law needs of an arm's model: its regressor and the vector arithmetic on theta.

    Attributes
    ----------
    n : int
        Number of joints.
    """

    n: int

    def slow_model(self, theta: Vec, q: Vec, dq: Vec, v: Vec, a: Vec, r: Vec) -> Tuple[Vec, Vec, Vec, Vec]:
        """The estimated rigid model (6) at one sample.

        Parameters
        ----------
        theta : (p,) tuple of float
            The estimates theta^.
        q, dq, v, a, r : (n,) tuple of float
            Link angles and rates, the Slotine-Li reference velocity and
            acceleration, the filtered error (12).

        Returns
        -------
        Ytheta : (n,) tuple
            ``Y(q, q', v, a) theta^``.
        J, B : (n,) tuples
            The estimated motor inertia and damping of (27).
        grad : (p,) tuple
            ``Y^T r``, the direction of the update.
        """

    def norm(self, theta: Vec) -> float:
        """Euclidean norm of theta (p,)."""

    def update(self, theta: Vec, k: float, grad: Sequence[float], bound: float) -> Vec:
        """``P(theta + k grad)``, P the projection on ``|theta| <= bound``; (p,) tuple."""


class TwoLinkRegressor:
    """The paper's two-link arm for the AIM law (:class:`Regressor`): :func:`regressor`, in floats."""

    n = N_JOINTS

    @staticmethod
    def slow_model(theta: Vec, q: Vec, dq: Vec, v: Vec, a: Vec, r: Vec) -> Tuple[Vec, Vec, Vec, Vec]:
        """:meth:`Regressor.slow_model`; J1^ = J2^ (module docstring)."""
        Y = regressor(q, dq, v, a)
        return times(Y, theta), (theta[5], theta[5]), (theta[6], theta[7]), transpose_times(Y, r)

    @staticmethod
    def norm(theta: Vec) -> float:
        """:meth:`Regressor.norm`, exactly rounded (``math.fsum``)."""
        return math.sqrt(math.fsum(t * t for t in theta))

    @staticmethod
    def update(theta: Vec, k: float, grad: Sequence[float], bound: float) -> Vec:
        """:meth:`Regressor.update`."""
        return project(tuple([th + k * g for th, g in zip(theta, grad)]), bound)


# --------------------------------------------------------------------- parameters
_VECTOR_GAINS = ("Lambda", "Kv", "Kf", "K_nom")
_SCALARS = ("gamma", "Gamma_theta", "theta_bound", "h0_filter", "omega")


#: Lower bounds (:meth:`~controller_fmu.params.ControllerParams.bound_problems`); omega has none.
_BOUNDS = {"Lambda": (0, True, ""), "K_nom": (0, True, ""), "theta_bound": (0, True, ""),
           **{name: (0, False, "") for name in ("Kv", "Kf", "gamma", "Gamma_theta", "h0_filter")}}


@dataclass(frozen=True)
class AdaptiveManifoldParams(ReferenceSettings):
    """Gains and settings of the AIM controller (docs/model.md, section 4.3).

    Attributes
    ----------
    Lambda : (2,) tuple of float
        Diagonal of Lambda in (12), > 0; the composite controller's default.
    Kv : (2,) tuple of float
        Diagonal of the gain on r in ``tau0 = Y theta^ + Kv r``, >= 0.
    Kf : (2,) tuple of float
        Fast damping gain of (14), >= 0; also sets the manifold correction.
    K_nom : (2,) tuple of float
        Nominal joint stiffness of the correction ``Kf K_nom^-1 h0'``, > 0.
    gamma : float
        Singular-perturbation parameter (5), >= 0; only the split of the
        correction into ``gamma tau1`` depends on it, and 0 removes it.
    Gamma_theta : float
        Adaptation gain, ``theta^' = Gamma_theta Y^T r`` (``Gamma = Gamma_theta I``), >= 0.
    theta_bound : float
        Radius of the projection ball ``|theta^| <= theta_bound``, > 0.
    h0_filter : float
        Time constant T [s] of the filtered backward difference for h0', >= 0.
    theta0 : (12,) tuple of float
        Initial estimates (order of :data:`PARAMETER_NAMES`); default 0
        ("nothing known", as the NN's zero weights); ``|theta0| <= theta_bound``.
    A, offset, omega, reference
        Internal reference ``offset + A sin(omega t)`` (no offset for the
        paper's arm) or ``"external"`` inputs.
    """

    Lambda: Vec = PAPER_LAMBDA
    Kv: Vec = PAPER_KV
    Kf: Vec = PAPER_KF
    K_nom: Vec = PAPER_K_NOM
    gamma: float = PAPER_GAMMA
    Gamma_theta: float = 0.1
    theta_bound: float = 100.0
    h0_filter: float = 0.01
    theta0: Vec = (0.0,) * N_PARAMETERS

    #: Named variants. ``aim-true`` starts from the nominal plant's theta.
    PRESETS = {
        "aim": {},
        "aim-true": {"theta0": NOMINAL_THETA},
        "aim-rigid": {"gamma": 0.0},
    }
    SEQUENCES = _VECTOR_GAINS + ("A", "offset", "theta0")
    LABEL = "AIM controller"

    @property
    def n(self) -> int:
        """Number of joints: 2, the regressor's."""
        return N_JOINTS

    @property
    def n_parameters(self) -> int:
        """Length p of theta: 12, the regressor's columns."""
        return N_PARAMETERS

    def problems(self) -> list:
        """Everything out of range, as messages naming the field and value (empty if none)."""
        found = (self.bound_problems(_VECTOR_GAINS + ("A", "offset"), self.n, (), _BOUNDS)
                 + self.bound_problems(("theta0",), self.n_parameters, _SCALARS, _BOUNDS))
        if not found:
            norm = math.sqrt(math.fsum(t * t for t in self.theta0))
            if norm > self.theta_bound:
                found.append(f"|theta0| = {norm!r} exceeds theta_bound = {self.theta_bound!r}: "
                             "the initial estimate must lie in the projection ball")
        return found + self.reference_problems()

# ------------------------------------------------------------------- the controller
_SAMPLE_VECTORS = ("e", "r", "tau0", "tau1", "tauf", "tau", "h0", "dh0", "grad", "theta")
#: Sampled since the reference became an output: a state written before may lack it.
_SAMPLE_REFERENCE = "q_d"


class AdaptiveManifoldController(SampledController):
    """Sampled-data AIM controller (docs/model.md, section 4; paper eqs. (6), (11)-(16), (27)-(29)).

    State: the estimates ``theta^`` (12,), starting at ``params.theta0``,
    and the filter of h0' (the last sample's ``h0`` and ``h0'``, and the step
    since then).

    :meth:`output` returns ``tau0 + gamma tau1 - Kf z'``; the measured motor
    angles ``qf`` are not used (module docstring). Sampling again at the same
    ``t`` replaces the sample: the h0' filter only moves in :meth:`advance`.

    Used as every :class:`~controller_fmu.sampled.SampledController`:
    :meth:`output` at each communication point, then :meth:`advance` over the step.

    The law is the same for every arm; what the arm is enters through its
    :class:`Regressor` (the paper's two-link arm by default,
    :class:`controller_fmu.aim_chain.RigidBodyRegressor` for any URDF arm).

    Parameters
    ----------
    params : AdaptiveManifoldParams, optional
        Defaults to ``AdaptiveManifoldParams()``; validated, for as many
        joints as the regressor's.
    regressor : Regressor, optional
        The arm's; default :class:`TwoLinkRegressor`.
    """

    STATE_FORMAT = "adaptive-manifold-controller"
    STATE_VERSION = 1
    #: The parameter class (a state's ``params`` are read with it).
    PARAMS = AdaptiveManifoldParams

    def __init__(self, params: Optional[AdaptiveManifoldParams] = None,
                 regressor: Optional[Regressor] = None) -> None:
        self._regressor = TwoLinkRegressor() if regressor is None else regressor
        self._configure(self.PARAMS() if params is None else params)
        self.reset()

    def _configure(self, params: AdaptiveManifoldParams) -> None:
        if params.n != self._regressor.n:
            raise ParameterError(f"the parameters are for {params.n} joints, the arm has {self._regressor.n}")
        params.validate()
        self.params = params
        self.n = params.n
        self._Lambda, self._Kv, self._Kf, self._K_nom = (
            tuple([float(v) for v in getattr(params, name)]) for name in _VECTOR_GAINS)
        self._reference = SineReference(tuple([float(a) for a in params.A]), float(params.omega),
                                        tuple([float(c) for c in params.offset]))

    def reset(self) -> None:
        """Estimates back to theta0; forget the h0' filter, the last sample and inputs."""
        n = self.n
        zero = (0.0,) * n
        self._theta = tuple(float(t) for t in self.params.theta0)
        self._h0_last: Optional[Vec] = None   # None: no sample yet, h0' starts at 0
        self._dh0_last = zero
        self._dt = 0.0                        # time from the last committed sample to now
        self._time = 0.0
        self._fresh = False
        self._inputs = None
        self._sample = {key: zero for key in _SAMPLE_VECTORS + (_SAMPLE_REFERENCE,)}
        self._sample["grad"] = (0.0,) * self.params.n_parameters
        self._sample["theta"] = self._theta
        self._sample["theta_norm"] = self._regressor.norm(self._theta)

    # -------------------------------------------------------------------- read-outs
    @property
    def theta(self) -> Vec:
        """Current parameter estimates theta^, (p,)."""
        return self._theta

    @property
    def diagnostics(self) -> Dict[str, object]:
        """Quantities of the last sample: ``e, r, q_d, tau0, tau1, tauf`` ((n,) tuples),
        ``theta_norm`` (Euclidean norm of the estimates used) and ``theta`` (p,)."""
        s = self._sample
        return {"e": s["e"], "r": s["r"], "q_d": s["q_d"], "tau0": s["tau0"], "tau1": s["tau1"], "tauf": s["tauf"],
                "theta_norm": s["theta_norm"], "theta": s["theta"]}

    # ----------------------------------------------------------------- the control law
    def _compute(self, t: float) -> Vec:
        q, dq, qf, dqf, ref = self._inputs
        qd, dqd, ddqd = self._reference.evaluate(t) if ref is None else ref
        Lam = self._Lambda
        # (11), (12) and the Slotine-Li reference signals
        e = tuple([a - b for a, b in zip(qd, q)])
        de = tuple([a - b for a, b in zip(dqd, dq)])
        r = tuple([d + lam * x for d, lam, x in zip(de, Lam, e)])
        v = tuple([d + lam * x for d, lam, x in zip(dqd, Lam, e)])
        acc = tuple([d + lam * x for d, lam, x in zip(ddqd, Lam, de)])
        theta = self._theta
        model, J_hat, B_hat, grad = self._regressor.slow_model(theta, q, dq, v, acc, r)
        tau0 = tuple([y + kv * ri for y, kv, ri in zip(model, self._Kv, r)])
        # (27) with q'' = a
        h0 = tuple([t0 - j * ai - b * w for t0, j, ai, b, w in zip(tau0, J_hat, acc, B_hat, dq)])
        if self._h0_last is None:
            dh0 = (0.0,) * self.n
        else:
            dh0 = filtered_difference(h0, self._h0_last, self._dh0_last, self._dt, self.params.h0_filter)
        gamma = self.params.gamma
        # (14), (16)
        tauf = tuple([-kf * (b - a) for kf, a, b in zip(self._Kf, dq, dqf)])
        if gamma == 0.0:
            tau1 = (0.0,) * self.n
            tau = tuple([a + c for a, c in zip(tau0, tauf)])
        else:
            correction = [kf / kn * d for kf, kn, d in zip(self._Kf, self._K_nom, dh0)]
            tau1 = tuple([c / gamma for c in correction])
            tau = tuple([a + c + f for a, c, f in zip(tau0, correction, tauf)])
        self._sample = {
            "e": e, "r": r, "q_d": tuple(qd), "tau0": tau0, "tau1": tau1, "tauf": tauf, "tau": tau,
            "h0": h0, "dh0": dh0, "grad": grad, "theta": theta,
            "theta_norm": self._regressor.norm(theta),
        }
        self._time = t
        self._fresh = True
        return tau

    def advance(self, h: float) -> None:
        """Adapt theta^ and move the h0' filter over ``[t, t + h]``.

        Uses the sample of the last :meth:`output` (inputs held)::

            theta^ <- P(theta^ + h Gamma_theta Y^T r),   P: projection on |theta^| <= theta_bound

        and commits that sample's ``h0, h0'`` as the filter's previous values.
        If no output() was computed at the current time (two advances in a
        row), it is computed first from the held inputs, as an FMU does when
        its inputs are not set.

        Parameters
        ----------
        h : float
            Step [s], finite and >= 0.
        """
        s = self._sample_to_advance(h)
        self._theta = self._regressor.update(self._theta, h * self.params.Gamma_theta, s["grad"],
                                         self.params.theta_bound)
        self._h0_last = s["h0"]
        self._dh0_last = s["dh0"]
        self._dt = h
        self._time = self._time + h
        self._fresh = False

    # ------------------------------------------------------------------ save / restore
    def get_state(self) -> Dict[str, object]:
        """Everything that determines the future outputs, as plain Python data.

        Keys: ``format, version, params`` (dict), ``theta``, ``h0_last`` (list
        or None), ``dh0_last``, ``dt``, ``time``, ``fresh``, ``inputs`` (the
        held inputs or None) and ``sample``. Restoring it with :meth:`set_state`
        reproduces the continuation bit for bit.
        """
        sample = {key: (list(v) if isinstance(v, tuple) else float(v)) for key, v in self._sample.items()}
        return {
            **self._state_header(),
            "theta": list(self._theta),
            "h0_last": None if self._h0_last is None else list(self._h0_last),
            "dh0_last": list(self._dh0_last), "dt": self._dt,
            "time": self._time, "fresh": self._fresh, "sample": sample,
        }

    def checkpoint(self) -> tuple:
        """A cheap in-memory copy of the evolving state, for :meth:`rollback`.

        Not JSON-able and without the parameters (a rollback keeps them): what
        a host needs to undo one step.
        """
        # every piece is a tuple or a dict that is replaced, never mutated
        return (self._theta, self._h0_last, self._dh0_last, self._dt, self._time, self._fresh,
                self._sample, self._inputs)

    def rollback(self, checkpoint: tuple) -> None:
        """Return to the state of a :meth:`checkpoint` of this configuration."""
        (self._theta, self._h0_last, self._dh0_last, self._dt, self._time, self._fresh,
         self._sample, self._inputs) = checkpoint

    def set_state(self, state: Dict[str, object]) -> None:
        """Restore a state from :meth:`get_state` (parameters included).

        Raises
        ------
        StateError
            If the state is malformed or its vectors have the wrong lengths.
        """
        def read(state):
            vec = float_vector
            params = self.PARAMS.from_dict(state["params"])
            n, p = params.n, params.n_parameters
            theta = vec(state["theta"], p, "theta")
            h0_last = None if state["h0_last"] is None else vec(state["h0_last"], n, "h0_last")
            dh0_last = vec(state["dh0_last"], n, "dh0_last")
            dt = float(state["dt"])
            sample_in = state["sample"]
            sample = {}
            for key in _SAMPLE_VECTORS:
                sample[key] = vec(sample_in[key], p if key in ("grad", "theta") else n, f"sample {key!r}")
            sample["theta_norm"] = float(sample_in["theta_norm"])
            sample[_SAMPLE_REFERENCE] = self._read_reference(sample_in, state, n)
            return params, theta, h0_last, dh0_last, dt, sample, self._read_held(state, n)

        params, theta, h0_last, dh0_last, dt, sample, held = self._read_state(state, read)
        self._configure(params)
        self._theta, self._h0_last, self._dh0_last, self._dt = theta, h0_last, dh0_last, dt
        self._restore_held(sample, *held)
