"""Compiled kernels of the plants' Runge-Kutta steps (numba).

Loaded only through :func:`cosim.fmi.jit.load_kernels` (never imported as
part of the package, so the package works without numba); the plants fall
back to their own pure-Python arithmetic, which these kernels reproduce to
rounding (the order of a few sums differs). Only floats, integers and numpy
arrays pass in and out, and no kernel allocates more than its result.

The tableau is Butcher's sixth-order method of :mod:`plant_fmu.model`,
passed in as ``a`` (7 x 7, strictly lower) and ``b`` (7,).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def two_link_field(c, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, x, out):
    """``x'`` of the two-link arm into ``out`` (the arithmetic of ``FlexibleJointArm._field``).

    ``c`` holds the 21 constants of ``FlexibleJointArm._const``; ``fr_i`` is
    1 when joint i slides with friction, ``s_i`` its mode.
    """
    a, hb, cc, d, e = c[0], c[1], c[2], c[3], c[4]
    q1, q2, v1, v2, x1, x2, w1, w2 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    c2 = math.cos(q2)
    hs = hb * math.sin(q2)
    m11 = a + 2.0 * hb * c2
    m12 = cc + hb * c2
    g12 = e * math.cos(q1 + q2)
    k1 = c[5] * (x1 - q1)
    k2 = c[6] * (x2 - q2)
    r1 = k1 + hs * (v2 * v1 + (v1 + v2) * v2) - d * math.cos(q1) - g12 - tl1
    r2 = k2 - hs * v1 * v1 - g12 - tl2
    if fr1:
        sp = v1 if v1 >= 0.0 else -v1
        r1 -= s1 * (c[11] + c[12] * math.exp(-c[13] * sp) + c[14] * (1.0 - math.exp(-c[15] * sp)))
    if fr2:
        sp = v2 if v2 >= 0.0 else -v2
        r2 -= s2 * (c[16] + c[17] * math.exp(-c[18] * sp) + c[19] * (1.0 - math.exp(-c[20] * sp)))
    if s1 != 0 and s2 != 0:
        det = m11 * cc - m12 * m12
        acc1 = (cc * r1 - m12 * r2) / det
        acc2 = (m11 * r2 - m12 * r1) / det
    elif s2 != 0:
        acc1 = 0.0
        acc2 = r2 / cc
    elif s1 != 0:
        acc2 = 0.0
        acc1 = r1 / m11
    else:
        acc1 = acc2 = 0.0
    out[0], out[1], out[2], out[3] = v1, v2, acc1, acc2
    out[4], out[5] = w1, w2
    out[6] = (tau1 - c[9] * w1 - k1) * c[7]
    out[7] = (tau2 - c[10] * w2 - k2) * c[8]


@njit(cache=True)
def two_link_rk6(c, a, b, x0, h, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2):
    """One Runge-Kutta step of the two-link arm from ``x0`` (8,) over ``h``; a new array."""
    k = np.empty((7, 8))
    xs = np.empty(8)
    for i in range(7):
        for m in range(8):
            acc = 0.0
            for j in range(i):
                acc += a[i, j] * k[j, m]
            xs[m] = x0[m] + h * acc
        two_link_field(c, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, xs, k[i])
    out = np.empty(8)
    for m in range(8):
        acc = 0.0
        for i in range(7):
            acc += b[i] * k[i, m]
        out[m] = x0[m] + h * acc
    return out


@njit(cache=True)
def chain_stage(c, ab, w, i, h, sliding):
    """Stage ``i`` of a step of the n-joint arm, all of it but the link accelerations.

    ``w`` (9, 4n) holds the stages' rates ``k`` in rows 0-6, the step's start
    ``x0`` in row 7 and the stage's state in row 8; ``ab`` (8, 7) the
    tableau's ``a`` and, in row 7, ``b``. Writes ``x0 + h sum_j ab[i, j] k[j]``
    into row 8 and, for ``i < 7``, into row ``i`` the rates ``q'``, ``qf'``,
    ``qf''`` and, where ``q''`` goes, the torque that drives the links:
    ``K z - T_L`` minus the sliding friction of eq. (3). ``i = 7`` is the end
    of the step. ``c`` has the rows K, 1/J, B/J, the constant part of the
    drive, tau/J, the signed alpha1, beta1, the signed alpha2, beta2.
    """
    n4 = w.shape[1]
    n = n4 // 4
    for m in range(n4):
        acc = 0.0
        for j in range(i):
            acc += ab[i, j] * w[j, m]
        w[8, m] = w[7, m] + h * acc
    if i == 7:
        return
    for j in range(n):
        q, v, f, r = w[8, j], w[8, n + j], w[8, 2 * n + j], w[8, 3 * n + j]
        spring = c[0, j] * (f - q)
        drive = spring + c[3, j]
        if sliding:
            sp = v if v >= 0.0 else -v
            drive -= c[5, j] * math.exp(-c[6, j] * sp) - c[7, j] * math.exp(-c[8, j] * sp)
        w[i, j] = v
        w[i, n + j] = drive
        w[i, 2 * n + j] = r
        w[i, 3 * n + j] = c[4, j] - c[2, j] * r - spring * c[1, j]
