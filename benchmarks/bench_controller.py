"""Cost of one controller sample (output() + advance()) with numpy vs pure-Python floats.

Run ``python benchmarks/bench_controller.py`` from the repository root.

The FMU's doStep at 1 ms must cost tens of microseconds. At the default
sizes (2 joints, 10 + 10 hidden units, inputs of 11 and 27) the work is about
400 multiply-adds and 20 tanh per sample: too small for numpy to shine (each
call costs about a microsecond whatever the size), too large for plain float
loops to be free. Measured on the development machine (Python 3.11, numpy 2.4,
best of 5 x 20000 samples, one core):

                                    hidden 10 + 10    hidden 20 + 20
    numpy (CompositeNNController)       ~ 24 us           ~ 44 us
    pure-Python float loops             ~ 29 us           ~ 54 us
    (per output() + advance(); the machine is noisy, +-3 us)

so the controller uses numpy for the two networks and plain floats for the
n = 2 vectors around them (where numpy's per-call cost would dominate). The
margin is small at the default size; numpy's advantage is that it keeps the
hot path free of per-element Python work, and it allocates nothing per call. Both variants compute the same law; the script
checks that they agree before timing them.
"""
from __future__ import annotations

import math
import os
import sys
import timeit
from operator import mul

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from controller_fmu.composite import CompositeNNController, CompositeParams  # noqa: E402
from controller_fmu.reference import SineReference  # noqa: E402


class PurePythonComposite:
    """The same law as :class:`CompositeNNController`, with lists and float loops only."""

    def __init__(self, params: CompositeParams, V0, V1):
        self.p = params
        self.n = params.n
        # columns of V as tuples: sigma_j = sigma(sum_i V[i][j] x[i])
        self.V0c = [tuple(row[j] for row in V0) for j in range(len(V0[0]))]
        self.V1c = [tuple(row[j] for row in V1) for j in range(len(V1[0]))]
        # W^T row by row (one list per output), so W^T sigma is n dot products
        self.W0T = [[0.0] * len(self.V0c) for _ in range(self.n)]
        self.W1T = [[0.0] * len(self.V1c) for _ in range(self.n)]
        self.phi = [0.0] * self.n
        self.ref = SineReference(params.A, params.omega)

    def output(self, t, q, dq, qf, dqf):
        p, n, tanh = self.p, self.n, math.tanh
        qd, dqd, ddqd = self.ref.evaluate(t)
        e = [qd[i] - q[i] for i in range(n)]
        r = [(dqd[i] - dq[i]) + p.Lambda[i] * e[i] for i in range(n)]
        sg = [1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0) for v in dq]
        x = [*ddqd, *dqd, *dq, *q, *sg, 1.0]
        s0 = [0.5 + 0.5 * tanh(0.5 * sum(map(mul, c, x))) for c in self.V0c]
        tau0 = [sum(map(mul, s0, self.W0T[i])) + p.Kv[i] * r[i] for i in range(n)]
        y = [*tau0, *q, *dq, *(w for row in self.W1T for w in row), 1.0]
        s1 = [0.5 + 0.5 * tanh(0.5 * sum(map(mul, c, y))) for c in self.V1c]
        tau1 = [sum(map(mul, s1, self.W1T[i])) + p.Ku[i] * self.phi[i] for i in range(n)]
        tauf = [-p.Kf[i] * (dqf[i] - dq[i]) for i in range(n)]
        tau = [tau0[i] + p.gamma * tau1[i] + tauf[i] for i in range(n)]
        xi = math.sqrt(sum(v * v for v in r) + sum(v * v for v in self.phi))
        self._held = (s0, s1, r, xi, [tau0[i] - p.K_nom[i] * (qf[i] - q[i]) for i in range(n)])
        return tau

    def advance(self, h):
        p, n = self.p, self.n
        s0, s1, r, xi, rate = self._held
        v1 = [self.phi[i] + r[i] for i in range(n)]
        for WT, sigma, v, Gamma in ((self.W0T, s0, r, p.Gamma0), (self.W1T, s1, v1, p.Gamma1)):
            c = p.k * Gamma * xi
            decay, gain = (math.exp(-c * h), -math.expm1(-c * h) / c) if c > 0.0 else (1.0, h)
            for i in range(n):
                g = gain * Gamma * v[i]
                WT[i] = [decay * w + g * sj for w, sj in zip(WT[i], sigma)]
        self.phi = [self.phi[i] + h * rate[i] for i in range(n)]


def main(samples: int = 20000, repeat: int = 5) -> None:
    params = CompositeParams()
    fast = CompositeNNController(params)
    slow = PurePythonComposite(params, fast.V0.tolist(), fast.V1.tolist())
    # same law: compare a stretch of a closed-form trajectory
    worst = 0.0
    for step in range(2000):
        t = step * 1e-3
        u = (0.2 * math.sin(t), 0.3 * math.cos(t)), (0.1, -0.2), (0.21 * math.sin(t), 0.29), (0.0, 0.1)
        a, b = fast.output(t, *u), slow.output(t, *u)
        worst = max(worst, max(abs(x - y) / (1.0 + abs(x)) for x, y in zip(a, b)))
        fast.advance(1e-3)
        slow.advance(1e-3)
    print(f"largest relative difference between the two over 2000 samples: {worst:.1e}")
    u = (0.1, 0.2), (0.3, 0.1), (0.1, 0.25), (0.2, 0.1)
    for name, ctrl in (("numpy (CompositeNNController)", fast), ("pure-Python float loops", slow)):
        def one_sample(ctrl=ctrl):
            ctrl.output(0.5, *u)
            ctrl.advance(1e-3)
        best = min(timeit.repeat(one_sample, number=samples, repeat=repeat)) / samples
        print(f"{name:32s} {best * 1e6:6.1f} us per output() + advance()")


if __name__ == "__main__":
    main()
