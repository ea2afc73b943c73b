"""Joint friction of the paper, eq. (3), and the quantities its stick/slip model needs.

Per joint i::

    F_i(v) = [alpha0_i + alpha1_i exp(-beta1_i |v|) + alpha2_i (1 - exp(-beta2_i |v|))] sgn(v)   (3)

``alpha0 + alpha1`` is the breakaway (static) friction, ``alpha2`` the extra
friction at high speed. ``sgn`` is discontinuous at v = 0, which is why the
plant integrates (3) as a set-valued law with explicit stick and slip modes
(see :mod:`plant_fmu.integrator`) instead of evaluating this function at v = 0.
"""
from __future__ import annotations

import math
from typing import Sequence, Tuple

from .dynamics import ArmParameters


def slip_magnitude(p: ArmParameters, joint: int, speed: float) -> float:
    """Magnitude ``|F_i|`` of (3) while joint ``joint`` (0-based) slides at ``speed = |v|``."""
    return (
        p.alpha0[joint]
        + p.alpha1[joint] * math.exp(-p.beta1[joint] * speed)
        + p.alpha2[joint] * (1.0 - math.exp(-p.beta2[joint] * speed))
    )


def breakaway(p: ArmParameters, joint: int) -> float:
    """Static friction ``alpha0 + alpha1``: the largest torque a stuck joint resists."""
    return p.alpha0[joint] + p.alpha1[joint]


def has_friction(p: ArmParameters, joint: int) -> bool:
    """Whether (3) is identically zero for this joint (then no stick/slip logic is needed)."""
    return (p.alpha0[joint], p.alpha1[joint], p.alpha2[joint]) != (0.0, 0.0, 0.0)


def friction(p: ArmParameters, dq: Sequence[float]) -> Tuple[float, float]:
    """Eq. (3) as printed, with ``sgn(0) = 0``: the torque while the joints slide.

    At v = 0 the physical friction is any value in ``[-breakaway, breakaway]``;
    the integrator resolves that case itself.
    """
    out = []
    for i, v in enumerate(dq):
        out.append(math.copysign(slip_magnitude(p, i, abs(v)), v) if v != 0.0 else 0.0)
    return (out[0], out[1])
