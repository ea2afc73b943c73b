"""Compiled kernels of the AIM controller's sample and advance on one block (numba).

A kernel module of :mod:`cosim.fmi.jit`: plain Python, compiled when
:func:`cosim.fmi.jit.load_kernels` loads it. Each kernel does what
:class:`controller_fmu.aim.AdaptiveManifoldController` with the
:class:`~controller_fmu.aim.TwoLinkRegressor` does, operation for
operation and in the same order; the law's exactly rounded sums
(``math.fsum``) are exactly rounded here too (:func:`fsum`, the same
algorithm), so a sample agrees with the law's to the last bit but for the
last bit of ``sin`` and ``cos``.

Layout of a block ``c`` (:data:`SIZE`,)
--------------------------------------
Gains: ``Lambda`` (2) at 0, ``Kv`` (2) at 2, ``Kf`` (2) at 4, ``K_nom`` (2)
at 6, then ``gamma``, ``Gamma_theta``, ``theta_bound``, ``h0_filter`` (8-11)
and the internal reference ``omega``, ``A`` (2), ``offset`` (2), whether it
has centres (12-17). State: ``theta^`` (12) at :data:`THETA`, the filter's
``h0``, ``h0'`` of the last committed sample and whether there is one,
the step since then. Sample: ``h0``, ``h0'``, ``Y^T r`` (12), held for the
advance.
"""
import math

import numpy as np

P = 12
THETA = 18
H0_LAST, DH0_LAST, HAS_LAST, DT = 30, 32, 34, 35
H0, DH0, GRAD = 36, 38, 40
SIZE = 52


def fsum(values, count):
    """The exactly rounded sum of ``values[:count]``: CPython's ``math.fsum`` for finite values."""
    partials = np.empty(count + 1)
    m = 0
    for k in range(count):
        x = values[k]
        i = 0
        for j in range(m):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        m = i
        if x != 0.0:
            partials[m] = x
            m += 1
    hi = 0.0
    lo = 0.0
    if m > 0:
        m -= 1
        hi = partials[m]
        while m > 0:
            x = hi
            m -= 1
            y = partials[m]
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                break
        if m > 0 and ((lo < 0.0 and partials[m - 1] < 0.0) or (lo > 0.0 and partials[m - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            yr = x - hi
            if y == yr:
                hi = x
    return hi


def _sgn(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def _norm(c, at, scratch):
    """``sqrt(fsum(t * t))`` of the 12 entries of ``c`` from ``at``."""
    for j in range(P):
        scratch[j] = c[at + j] * c[at + j]
    return math.sqrt(fsum(scratch, P))


def sample_block(t, internal, c, m, ref):
    """One sample of the law: ``(tau1, tau2, |theta^|)``; ``h0``, ``h0'``, ``Y^T r`` kept in ``c``.

    Parameters
    ----------
    t : float
        The communication point [s] (read for the internal reference only).
    internal : bool
        Whether the reference is the block's sine, else ``ref``.
    c : (SIZE,) array
        The block (module docstring).
    m : (8,) array
        The read-outs ``q, q', qf, qf'`` (2 each).
    ref : (3, 2) array
        ``q_d, q_d', q_d''`` of an external reference.
    """
    qd = np.empty(2)
    dqd = np.empty(2)
    ddqd = np.empty(2)
    if internal:
        w = c[12]
        s = math.sin(w * t)
        co = math.cos(w * t)
        w2 = w * w
        for i in range(2):
            a = c[13 + i]
            qd[i] = c[15 + i] + a * s if c[17] != 0.0 else a * s
            dqd[i] = a * w * co
            ddqd[i] = -a * w2 * s
    else:
        for i in range(2):
            qd[i], dqd[i], ddqd[i] = ref[0, i], ref[1, i], ref[2, i]
    e = np.empty(2)
    r = np.empty(2)
    v = np.empty(2)
    acc = np.empty(2)
    for i in range(2):
        e[i] = qd[i] - m[i]
        de = dqd[i] - m[2 + i]
        r[i] = de + c[i] * e[i]
        v[i] = dqd[i] + c[i] * e[i]
        acc[i] = ddqd[i] + c[i] * de
    q1, q2, dq1, dq2 = m[0], m[1], m[2], m[3]
    v1, v2 = v[0], v[1]
    a1, a2 = acc[0], acc[1]
    c2, s2 = math.cos(q2), math.sin(q2)
    c1, c12 = math.cos(q1), math.cos(q1 + q2)
    # controller_fmu.aim.regressor, row by row
    y = np.zeros((2, P))
    y[0, 0] = a1
    y[0, 1] = c2 * (a1 + 0.5 * a2) - 0.5 * s2 * (dq2 * v1 + (dq1 + dq2) * v2)
    y[0, 2] = a2
    y[0, 3] = c1
    y[0, 4] = c12
    y[0, 6] = v1
    y[0, 8] = _sgn(dq1)
    y[0, 10] = dq1
    y[1, 1] = 0.5 * c2 * a1 + 0.5 * s2 * dq1 * v1
    y[1, 2] = a1 + a2
    y[1, 4] = c12
    y[1, 5] = a2
    y[1, 7] = v2
    y[1, 9] = _sgn(dq2)
    y[1, 11] = dq2
    scratch = np.empty(P)
    tau = np.empty(2)
    for i in range(2):
        for j in range(P):
            scratch[j] = y[i, j] * c[THETA + j]
        model = fsum(scratch, P)
        tau0 = model + c[2 + i] * r[i]
        j_hat = c[THETA + 5]
        b_hat = c[THETA + 6 + i]
        h0 = tau0 - j_hat * acc[i] - b_hat * m[2 + i]
        if c[HAS_LAST] == 0.0:
            dh0 = 0.0
        else:
            den = c[11] + c[DT]
            if den == 0.0:
                dh0 = c[DH0_LAST + i]
            else:
                dh0 = (c[11] * c[DH0_LAST + i] + (h0 - c[H0_LAST + i])) / den
        c[H0 + i] = h0
        c[DH0 + i] = dh0
        kf = c[4 + i]
        tauf = -kf * (m[6 + i] - m[2 + i])
        if c[8] == 0.0:
            tau[i] = tau0 + tauf
        else:
            tau[i] = tau0 + kf / c[6 + i] * dh0 + tauf
    for j in range(P):
        c[GRAD + j] = y[0, j] * r[0] + y[1, j] * r[1]
    return tau[0], tau[1], _norm(c, THETA, scratch)


def advance_block(c, h):
    """Advance over ``h`` with the sample held: ``theta^ <- P(theta^ + h Gamma_theta Y^T r)``, commit the filter."""
    k = h * c[9]
    for j in range(P):
        c[THETA + j] = c[THETA + j] + k * c[GRAD + j]
    scratch = np.empty(P)
    norm = _norm(c, THETA, scratch)
    bound = c[10]
    if not norm <= bound:
        scale = bound / norm
        for j in range(P):
            c[THETA + j] = c[THETA + j] * scale
    for i in range(2):
        c[H0_LAST + i] = c[H0 + i]
        c[DH0_LAST + i] = c[DH0 + i]
    c[HAS_LAST] = 1.0
    c[DT] = h
