"""Desired link trajectory of the paper's section 4 (docs/model.md, section 2).

::

    q_d(t)   =  A sin(w t)
    q_d'(t)  =  A w cos(w t)
    q_d''(t) = -A w^2 sin(w t)

with ``A = [2, 3]`` rad and ``w = 0.1 pi`` rad/s (period 20 s) by default.
The NN input x of (33) needs ``q_d''``; Theorems 3.1-3.2 also assume ``q_d'''``
bounded, which :meth:`SineReference.jerk` provides for checks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

Vec = Tuple[float, ...]

DEFAULT_AMPLITUDE = (2.0, 3.0)
DEFAULT_OMEGA = 0.1 * math.pi


@dataclass(frozen=True)
class SineReference:
    """``q_d = A sin(omega t)`` per joint and its derivatives.

    Parameters
    ----------
    A : (n,) tuple of float
        Amplitudes [rad].
    omega : float
        Angular frequency [rad/s], shared by all joints.
    """

    A: Vec = DEFAULT_AMPLITUDE
    omega: float = DEFAULT_OMEGA

    def evaluate(self, t: float) -> Tuple[Vec, Vec, Vec]:
        """Return ``(q_d, q_d', q_d'')`` at time ``t``, each a tuple of n floats."""
        w = self.omega
        s = math.sin(w * t)
        c = math.cos(w * t)
        w2 = w * w
        return (tuple([a * s for a in self.A]),
                tuple([a * w * c for a in self.A]),
                tuple([-a * w2 * s for a in self.A]))

    def jerk(self, t: float) -> Vec:
        """Third derivative ``q_d''' = -A w^3 cos(w t)``."""
        w = self.omega
        c = math.cos(w * t)
        return tuple([-a * w * w * w * c for a in self.A])
