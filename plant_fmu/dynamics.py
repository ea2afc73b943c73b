"""Rigid-body terms of the two-link rigid-link flexible-joint (RLFJ) arm.

The plant of the paper, eqs. (1)-(2)::

    M(q) q'' + Vm(q, q') q' + G(q) + F(q') + T_L + K (q - qf) = 0        (1)
    J qf'' + B qf' - K (q - qf) = tau                                    (2)

with link angles ``q``, motor angles ``qf`` (n = 2 joints) and the two-link
arm of the paper's section 4 (Lewis, Abdallah & Dawson)::

    M  = [[a + b cos q2,      c + b/2 cos q2],
          [c + b/2 cos q2,    c            ]]
    Vm = [[-b/2 q2' sin q2,   -b/2 (q1' + q2') sin q2],
          [ b/2 q1' sin q2,    0                     ]]
    G  = [d cos q1 + e cos(q1 + q2), e cos(q1 + q2)]

    a = l2^2 m2 + l1^2 (m1 + m2),  b = 2 l1 l2 m2,  c = l2^2 m2,
    d = (m1 + m2) l1 g0,           e = m2 l2 g0

The paper prints ``e cos q2`` in the first row of G; that is not the gradient
of any potential, so the specification (docs/model.md, section 1.1, decision
"gravity") uses ``e cos(q1 + q2)``, and so does this module.

Every function takes plain sequences of two floats and returns tuples: at
2x2 sizes scalar float arithmetic is about ten times faster than numpy calls,
and the same functions serve the tests, the integrator and the FMU.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Sequence, Tuple

Vec2 = Tuple[float, float]
Mat2 = Tuple[Tuple[float, float], Tuple[float, float]]


@dataclass(frozen=True)
class ArmParameters:
    """Physical parameters of the arm; defaults of docs/model.md, section 1.4.

    Attributes
    ----------
    l, m : (2,) tuple of float
        Link lengths [m] and masses [kg].
    g0 : float
        Gravitational acceleration [m/s^2].
    K, J, B : (2,) tuple of float
        Joint stiffness [N.m/rad], motor inertia [kg.m^2], motor viscous
        damping [N.m.s/rad] (the diagonals of K, J, B).
    alpha0, alpha1, beta1, alpha2, beta2 : (2,) tuple of float
        Friction coefficients of eq. (3) per joint.
    """

    l: Vec2 = (1.0, 1.0)
    m: Vec2 = (0.8, 2.3)
    g0: float = 9.8
    K: Vec2 = (100.0, 100.0)
    J: Vec2 = (0.01, 0.01)
    B: Vec2 = (0.1, 0.1)
    alpha0: Vec2 = (35.0, 38.0)
    alpha1: Vec2 = (1.1, 1.0)
    beta1: Vec2 = (50.0, 55.0)
    alpha2: Vec2 = (0.9, 0.95)
    beta2: Vec2 = (65.0, 60.0)

    def replace(self, **changes) -> "ArmParameters":
        """Return a copy with some fields changed (values coerced to floats)."""
        data = asdict(self)
        for key, value in changes.items():
            if key not in data:
                raise KeyError(f"ArmParameters has no field {key!r}")
            data[key] = float(value) if key == "g0" else tuple(float(v) for v in value)
        return ArmParameters(**data)

    def problems(self) -> list:
        """List what makes these parameters unphysical (empty when none).

        Masses, lengths, stiffness and motor inertia must be finite and > 0;
        gravity, damping and friction finite and >= 0 (a negative friction or
        damping coefficient would inject energy).
        """
        found = []
        for f in fields(self):
            value = getattr(self, f.name)
            values = (value,) if f.name == "g0" else value
            for i, v in enumerate(values):
                label = f.name if f.name == "g0" else f"{f.name}[{i + 1}]"
                if not math.isfinite(v):
                    found.append(f"{label} = {v!r} is not finite")
                elif f.name in ("l", "m", "K", "J") and v <= 0.0:
                    found.append(f"{label} = {v!r} must be > 0")
                elif v < 0.0:
                    found.append(f"{label} = {v!r} must be >= 0")
        return found

    def validate(self) -> "ArmParameters":
        """Raise ``ValueError`` naming every offending value; return self."""
        found = self.problems()
        if found:
            raise ValueError("invalid arm parameters: " + "; ".join(found))
        return self


def inertia_constants(p: ArmParameters) -> Tuple[float, float, float, float, float]:
    """The lumped constants ``(a, b, c, d, e)`` of section 4 of the paper."""
    (l1, l2), (m1, m2) = p.l, p.m
    a = l2 * l2 * m2 + l1 * l1 * (m1 + m2)
    b = 2.0 * l1 * l2 * m2
    c = l2 * l2 * m2
    d = (m1 + m2) * l1 * p.g0
    e = m2 * l2 * p.g0
    return a, b, c, d, e


def mass_matrix(p: ArmParameters, q: Sequence[float]) -> Mat2:
    """Link inertia matrix ``M(q)``, shape (2, 2); symmetric positive definite."""
    a, b, c, _, _ = inertia_constants(p)
    c2 = math.cos(q[1])
    m12 = c + 0.5 * b * c2
    return ((a + b * c2, m12), (m12, c))


def coriolis(p: ArmParameters, q: Sequence[float], dq: Sequence[float]) -> Mat2:
    """Coriolis/centripetal matrix ``Vm(q, q')``, shape (2, 2).

    This factorisation makes ``M' - 2 Vm`` skew-symmetric (Property 3).
    """
    _, b, _, _, _ = inertia_constants(p)
    hs = 0.5 * b * math.sin(q[1])
    return ((-hs * dq[1], -hs * (dq[0] + dq[1])), (hs * dq[0], 0.0))


def gravity(p: ArmParameters, q: Sequence[float]) -> Vec2:
    """Gravity torque ``G(q)``, shape (2,); the gradient of :func:`potential_energy`."""
    _, _, _, d, e = inertia_constants(p)
    c12 = math.cos(q[0] + q[1])
    return (d * math.cos(q[0]) + e * c12, e * c12)


def potential_energy(p: ArmParameters, q: Sequence[float]) -> float:
    """Gravitational potential ``d sin q1 + e sin(q1 + q2)`` [J]."""
    _, _, _, d, e = inertia_constants(p)
    return d * math.sin(q[0]) + e * math.sin(q[0] + q[1])


def spring_torque(p: ArmParameters, q: Sequence[float], qf: Sequence[float]) -> Vec2:
    """Torque ``K (qf - q) = K z`` that the joint spring applies to the links."""
    return (p.K[0] * (qf[0] - q[0]), p.K[1] * (qf[1] - q[1]))


def total_energy(p: ArmParameters, q, dq, qf, dqf) -> float:
    """Total energy of docs/model.md, section 1.1 [J]::

        E = 1/2 q'^T M q' + 1/2 qf'^T J qf' + d sin q1 + e sin(q1 + q2)
            + 1/2 (q - qf)^T K (q - qf)

    It obeys ``dE/dt = qf'^T tau - qf'^T B qf' - q'^T (F + T_L)``.
    """
    (m11, m12), (_, m22) = mass_matrix(p, q)
    kinetic = 0.5 * (m11 * dq[0] ** 2 + 2.0 * m12 * dq[0] * dq[1] + m22 * dq[1] ** 2)
    motor = 0.5 * (p.J[0] * dqf[0] ** 2 + p.J[1] * dqf[1] ** 2)
    spring = 0.5 * (p.K[0] * (q[0] - qf[0]) ** 2 + p.K[1] * (q[1] - qf[1]) ** 2)
    return kinetic + motor + potential_energy(p, q) + spring


def lightest_link_inertia(p: ArmParameters) -> float:
    """``min_q lambda_min(M(q))`` [kg.m^2], over postures one degree apart in q2.

    ``M`` depends on q2 only, through ``cos q2``.
    """
    a, b, c, _, _ = inertia_constants(p)
    lightest = math.inf
    for k in range(181):
        c2 = math.cos(math.pi * k / 180.0)
        m11, m12 = a + b * c2, c + 0.5 * b * c2
        lightest = min(lightest, 0.5 * (m11 + c) - math.hypot(0.5 * (m11 - c), m12))
    return lightest


def fastest_frequency(p: ArmParameters) -> float:
    """Estimate of the arm's fastest natural frequency [rad/s].

    The fastest mode is a motor swinging on its joint spring against the link
    side; per joint it is that of a two-mass oscillator::

        omega_i^2 = K_i / J_i + (K_i + d + 2 e) / min_q lambda_min(M(q))

    with the link side given its lightest inertia (:func:`lightest_link_inertia`)
    and gravity's largest stiffness ``d + 2 e`` (the norm bound of dG/dq)
    added to the spring's. It slightly overestimates the highest frequency of
    the arm linearised about any posture, the safe side for choosing an
    integration step: 106 rad/s against 103 for the defaults, 180 against 179
    at K = 300.
    """
    _, _, _, d, e = inertia_constants(p)
    lightest = lightest_link_inertia(p)
    return max(math.sqrt(p.K[i] / p.J[i] + (p.K[i] + d + 2.0 * e) / lightest) for i in (0, 1))


def coriolis_rate_gain(p: ArmParameters) -> float:
    """``b / min_q lambda_min(M)`` [1/rad]: how the arm's fastest rate grows with link speed.

    The Coriolis/centripetal torque ``Vm(q, q') q'`` is quadratic in q'; its
    Jacobian in q', scaled by ``M^-1``, has a norm of at most
    ``b (|q1'| + |q2'|) / lambda_min(M)``. Fast motion (or a diverging loop)
    makes this rate exceed the spring frequency, and the integrator's step
    must follow it.
    """
    _, b, _, _, _ = inertia_constants(p)
    return b / lightest_link_inertia(p)
