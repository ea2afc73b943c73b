"""The plants' equations and Runge-Kutta steps, plain Python that numba compiles.

A kernel module of :mod:`cosim.fmi.jit`: imported as part of the package
(as :mod:`plant_fmu.model` does, numba or not) these are plain Python
functions, and the two-link arm's plain path calls :func:`two_link_rates`
and :func:`two_link_holds` as they are; loaded through
:func:`cosim.fmi.jit.load_kernels`, every function here is compiled, and
the compiled paths call the step kernels. Only floats, integers and arrays
pass in and out, and no kernel allocates: the caller passes every array
written to. Standard library only, so that the two-link plant needs
nothing else on its plain path.

The tableau is Butcher's sixth-order method of :mod:`plant_fmu.integrator`,
passed in as ``a`` (7 x 7, strictly lower) and ``b`` (7,). The compiled
step sums the stages in loops, the plain path of the two-link arm in its
unrolled ``FlexibleJointArm._rk6``: the two round differently, so each is
kept (the equations of the arm they step are these, on both).
"""
from __future__ import annotations

import math


def two_link_drive(c, tl1, tl2, s1, s2, fr1, fr2, q1, q2, v1, v2, x1, x2):
    """What drives the two links before their accelerations: ``(m11, m12, r1, r2, k1, k2)``.

    ``M`` of eq. (1) (``m22`` is ``c[2]``), ``r = K z - C q' - G - T_L``
    less the sliding friction of (3), and the spring torques ``K z``.

    Parameters
    ----------
    c : (21,) sequence of float
        The constants of ``FlexibleJointArm._const``.
    tl1, tl2 : float
        Load torques ``T_L`` [N.m].
    s1, s2 : int
        Friction modes (+1, -1 sliding, 0 stuck).
    fr1, fr2 : bool
        Whether joint i slides with friction (mode nonzero, friction nonzero).
    q1, q2, v1, v2, x1, x2 : float
        Link angles and rates, motor angles.
    """
    a, hb, cc, d, e = c[0], c[1], c[2], c[3], c[4]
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
    return m11, m12, r1, r2, k1, k2


def two_link_rates(c, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, q1, q2, v1, v2, x1, x2, w1, w2):
    """``x'`` of the two-link arm, eqs. (1)-(3), as a tuple of 8 floats.

    Arguments as :func:`two_link_drive`'s, with the motor torques ``tau_i``
    and motor rates ``w_i``; a stuck joint (mode 0) has ``q'' = 0`` and the
    other joint's acceleration is solved with it held.
    """
    cc = c[2]
    m11, m12, r1, r2, k1, k2 = two_link_drive(c, tl1, tl2, s1, s2, fr1, fr2, q1, q2, v1, v2, x1, x2)
    if s1 != 0 and s2 != 0:
        det = m11 * cc - m12 * m12
        acc1 = (cc * r1 - m12 * r2) / det
        acc2 = (m11 * r2 - m12 * r1) / det
    elif s2 != 0:  # joint 1 stuck
        acc1 = 0.0
        acc2 = r2 / cc
    elif s1 != 0:
        acc2 = 0.0
        acc1 = r1 / m11
    else:
        acc1 = acc2 = 0.0
    return (v1, v2, acc1, acc2, w1, w2,
            (tau1 - c[9] * w1 - k1) * c[7],
            (tau2 - c[10] * w2 - k2) * c[8])


def two_link_holds(c, tl1, tl2, s1, s2, fr1, fr2, q1, q2, v1, v2, x1, x2):
    """The friction torques that hold the stuck joints of the two-link arm (0 for a sliding one).

    What the rest of (1) leaves at a stuck joint, the other joint's
    acceleration solved first. Arguments as :func:`two_link_drive`'s.
    """
    if s1 != 0 and s2 != 0:
        return 0.0, 0.0
    m11, m12, r1, r2, _, _ = two_link_drive(c, tl1, tl2, s1, s2, fr1, fr2, q1, q2, v1, v2, x1, x2)
    if s2 != 0:
        return r1 - m12 * (r2 / c[2]), 0.0
    if s1 != 0:
        return 0.0, r2 - m12 * (r1 / m11)
    return r1, r2


def illinois_trial(lo, hi, g_lo, g_hi):
    """The next trial step length of the Illinois regula falsi on the bracket ``[lo, hi]``.

    The secant through ``(lo, g_lo)``, ``(hi, g_hi)`` where it falls inside, else the midpoint
    (:func:`plant_fmu.integrator.locate_event`).
    """
    if g_lo > g_hi:
        t = hi - g_hi * (hi - lo) / (g_hi - g_lo)
        if not (lo < t < hi):
            t = 0.5 * (lo + hi)
    else:
        t = 0.5 * (lo + hi)
    return t


def illinois_update(lo, hi, g_lo, g_hi, side, t, gt):
    """The bracket after the trial ``t`` with value ``gt``: ``(lo, hi, g_lo, g_hi, side)``.

    The end kept twice in a row has its value halved (the Illinois modification).
    """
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
    return lo, hi, g_lo, g_hi, side


def two_link_field(c, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, x, out):
    """:func:`two_link_rates` at the state ``x`` (8,), into ``out`` (8,)."""
    rates = two_link_rates(c, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, x[0], x[1], x[2], x[3], x[4], x[5],
                           x[6], x[7])
    for m in range(8):
        out[m] = rates[m]


def two_link_rk6(c, a, b, x0, h, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, k, out):
    """One Runge-Kutta step of the two-link arm from ``x0`` (8,) over ``h``, into ``out`` (8,).

    ``k`` (8, 8) is scratch: the stages' rates in rows 0-6, a stage's state in row 7.
    """
    xs = k[7]
    for i in range(7):
        for m in range(8):
            acc = 0.0
            for j in range(i):
                acc += a[i, j] * k[j, m]
            xs[m] = x0[m] + h * acc
        two_link_field(c, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, xs, k[i])
    for m in range(8):
        acc = 0.0
        for i in range(7):
            acc += b[i] * k[i, m]
        out[m] = x0[m] + h * acc


def two_link_substeps(c, a, b, x, h, count, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, watch1, watch2,
                      break1, break2, k, x1):
    """Up to ``count`` steps of :func:`two_link_rk6` from ``x`` (8,), until a joint's friction mode ends.

    ``watch_i`` is joint i's mode where its friction can switch (0 for a
    frictionless joint); for a stuck one (mode 0) ``break_i`` is its
    breakaway torque, else negative. The first step after which a sliding
    joint has ``watch_i q'_i <= 0``, or a stuck one ``break_i - |hold_i| <=
    0``, is not taken (the caller locates its event). ``k`` (8, 8) and
    ``x1`` (8,) are scratch. Returns the number of steps taken; ``x`` holds
    their end.
    """
    stuck = break1 >= 0.0 or break2 >= 0.0
    for step in range(count):
        two_link_rk6(c, a, b, x, h, tau1, tau2, tl1, tl2, s1, s2, fr1, fr2, k, x1)
        if (watch1 != 0 and watch1 * x1[2] <= 0.0) or (watch2 != 0 and watch2 * x1[3] <= 0.0):
            return step
        if stuck:
            hold1, hold2 = two_link_holds(c, tl1, tl2, s1, s2, fr1, fr2, x1[0], x1[1], x1[2], x1[3], x1[4],
                                          x1[5])
            if (break1 >= 0.0 and break1 - abs(hold1) <= 0.0) or (break2 >= 0.0 and break2 - abs(hold2) <= 0.0):
                return step
        for m in range(8):
            x[m] = x1[m]
    return count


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


# Columns of the n-joint workspace ``ws`` (n, 6, WS_COLUMNS) of chain_aba, per
# joint: the motion transform from its parent (6 x 6), the articulated inertia
# (6 x 6), then 6-vectors: velocity, velocity-product acceleration, articulated
# bias force, I^A S, acceleration; column _DU holds D = S^T I^A S (row 0) and
# u = tau - S^T p^A (row 1); _TMP is scratch (6 x 6).
_X, _IA, _VEL, _CB, _PA, _U, _ACC, _DU, _TMP = 0, 6, 12, 13, 14, 15, 16, 17, 18
WS_COLUMNS = 24


def _joint_transform(geo, i, qi, ws):
    """The motion transform from joint i's parent frame to its own at angle ``qi``, into ``ws[i]``."""
    ax, ay, az = geo[i, 4, 0], geo[i, 4, 1], geo[i, 4, 2]
    cs, sn = math.cos(qi), math.sin(qi)
    t = 1.0 - cs
    # rotation about the axis (Rodrigues), after the placement's: E = Rp Rot
    r00, r01, r02 = cs + t * ax * ax, t * ax * ay - sn * az, t * ax * az + sn * ay
    r10, r11, r12 = t * ax * ay + sn * az, cs + t * ay * ay, t * ay * az - sn * ax
    r20, r21, r22 = t * ax * az - sn * ay, t * ay * az + sn * ax, cs + t * az * az
    for a in range(3):
        p0, p1, p2 = geo[i, a, 0], geo[i, a, 1], geo[i, a, 2]
        # X = [[E^T, 0], [-E^T [r]x, E^T]]: (E^T)[b, a] = E[a, b]
        e0 = p0 * r00 + p1 * r10 + p2 * r20
        e1 = p0 * r01 + p1 * r11 + p2 * r21
        e2 = p0 * r02 + p1 * r12 + p2 * r22
        ws[i, 0, _X + a], ws[i, 1, _X + a], ws[i, 2, _X + a] = e0, e1, e2
        ws[i, 3, _X + 3 + a], ws[i, 4, _X + 3 + a], ws[i, 5, _X + 3 + a] = e0, e1, e2
        ws[i, 0, _X + 3 + a], ws[i, 1, _X + 3 + a], ws[i, 2, _X + 3 + a] = 0.0, 0.0, 0.0
    rx, ry, rz = geo[i, 3, 0], geo[i, 3, 1], geo[i, 3, 2]
    for b in range(3):
        e0, e1, e2 = ws[i, b, _X], ws[i, b, _X + 1], ws[i, b, _X + 2]
        # row b of -E^T [r]x, with [r]x = [[0, -rz, ry], [rz, 0, -rx], [-ry, rx, 0]]
        ws[i, 3 + b, _X] = e2 * ry - e1 * rz
        ws[i, 3 + b, _X + 1] = e0 * rz - e2 * rx
        ws[i, 3 + b, _X + 2] = e1 * rx - e0 * ry


def chain_aba(geo, inertia, grav, locked, q, v, tau, out, ws):
    """Forward dynamics of a serial chain of revolute joints: Featherstone's articulated-body algorithm.

    The compiled twin of Pinocchio's ``aba`` for the arms of
    :class:`plant_fmu.rigid_body.RigidBodyArm` (see its ``chain_arrays``),
    with joints held still where ``locked`` is nonzero: a held joint passes
    its whole articulated inertia on to its parent and gets ``q'' = 0``, the
    forward dynamics of the arm with that joint fixed at its angle
    (Pinocchio's reduced model). Spatial vectors have the angular part
    first, each in its joint's frame.

    Parameters
    ----------
    geo : (n, 5, 3) array
        Per joint: rows 0-2 the rotation of its placement in the parent's
        frame, row 3 the placement's translation, row 4 the unit axis.
    inertia : (n, 6, 6) array
        Spatial inertia of the body each joint carries, about its origin.
    grav : (3,) array
        Gravity [m/s^2] in the root link's frame.
    locked : (n,) int array
    q, v, tau : (n,) arrays
        Angles, rates and joint torques.
    out : (n,) array
        Receives ``q''``; may be ``tau`` itself (torques are all read first).
    ws : (n, 6, WS_COLUMNS) array
        Workspace.
    """
    n = q.shape[0]
    for i in range(n):
        ax, ay, az = geo[i, 4, 0], geo[i, 4, 1], geo[i, 4, 2]
        _joint_transform(geo, i, q[i], ws)
        qd = 0.0 if locked[i] else v[i]
        for r in range(6):
            acc = 0.0
            if i > 0:
                for c in range(6):
                    acc += ws[i, r, _X + c] * ws[i - 1, c, _VEL]
            ws[i, r, _VEL] = acc
        jx, jy, jz = ax * qd, ay * qd, az * qd
        ws[i, 0, _VEL] += jx
        ws[i, 1, _VEL] += jy
        ws[i, 2, _VEL] += jz
        wx, wy, wz = ws[i, 0, _VEL], ws[i, 1, _VEL], ws[i, 2, _VEL]
        lx, ly, lz = ws[i, 3, _VEL], ws[i, 4, _VEL], ws[i, 5, _VEL]
        # c = v x (S q'), where S q' is angular only
        ws[i, 0, _CB], ws[i, 1, _CB], ws[i, 2, _CB] = wy * jz - wz * jy, wz * jx - wx * jz, wx * jy - wy * jx
        ws[i, 3, _CB], ws[i, 4, _CB], ws[i, 5, _CB] = ly * jz - lz * jy, lz * jx - lx * jz, lx * jy - ly * jx
        # I^A = I, p^A = v x* (I v)
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += inertia[i, r, c] * ws[i, c, _VEL]
                ws[i, r, _IA + c] = inertia[i, r, c]
            ws[i, r, _TMP] = acc
        h0, h1, h2 = ws[i, 0, _TMP], ws[i, 1, _TMP], ws[i, 2, _TMP]
        h3, h4, h5 = ws[i, 3, _TMP], ws[i, 4, _TMP], ws[i, 5, _TMP]
        ws[i, 0, _PA] = wy * h2 - wz * h1 + ly * h5 - lz * h4
        ws[i, 1, _PA] = wz * h0 - wx * h2 + lz * h3 - lx * h5
        ws[i, 2, _PA] = wx * h1 - wy * h0 + lx * h4 - ly * h3
        ws[i, 3, _PA] = wy * h5 - wz * h4
        ws[i, 4, _PA] = wz * h3 - wx * h5
        ws[i, 5, _PA] = wx * h4 - wy * h3
    for i in range(n - 1, -1, -1):
        ax, ay, az = geo[i, 4, 0], geo[i, 4, 1], geo[i, 4, 2]
        for r in range(6):
            ws[i, r, _U] = ws[i, r, _IA] * ax + ws[i, r, _IA + 1] * ay + ws[i, r, _IA + 2] * az
        d = ax * ws[i, 0, _U] + ay * ws[i, 1, _U] + az * ws[i, 2, _U]
        u = tau[i] - (ax * ws[i, 0, _PA] + ay * ws[i, 1, _PA] + az * ws[i, 2, _PA])
        ws[i, 0, _DU], ws[i, 1, _DU] = d, u
        if i == 0:
            break
        # I^a and p^a in place of I^A and p^A, which are not needed again
        if not locked[i]:
            for r in range(6):
                for c in range(6):
                    ws[i, r, _IA + c] -= ws[i, r, _U] * ws[i, c, _U] / d
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += ws[i, r, _IA + c] * ws[i, c, _CB]
            if not locked[i]:
                acc += ws[i, r, _U] * u / d
            ws[i, r, _PA] += acc
        # the parent gains X^T I^a X and X^T p^a; the upper right block of X is zero
        # (rows 0-2, columns 3-5), and X^T I^a X is symmetric
        for r in range(6):
            for c in range(6):
                acc = 0.0
                for k in range(3 if c >= 3 else 0, 6):
                    acc += ws[i, r, _IA + k] * ws[i, k, _X + c]
                ws[i, r, _TMP + c] = acc
        for r in range(6):
            k0 = 3 if r >= 3 else 0
            acc = 0.0
            for k in range(k0, 6):
                acc += ws[i, k, _X + r] * ws[i, k, _PA]
            ws[i - 1, r, _PA] += acc
            for c in range(r, 6):
                acc = 0.0
                for k in range(k0, 6):
                    acc += ws[i, k, _X + r] * ws[i, k, _TMP + c]
                ws[i - 1, r, _IA + c] += acc
                if c != r:
                    ws[i - 1, c, _IA + r] += acc
    for i in range(n):
        for r in range(6):
            acc = ws[i, r, _CB]
            if i > 0:
                for c in range(6):
                    acc += ws[i, r, _X + c] * ws[i - 1, c, _ACC]
            else:
                # the fixed base accelerates against gravity: gravity for every link at once
                for c in range(3):
                    acc -= ws[i, r, _X + 3 + c] * grav[c]
            ws[i, r, _ACC] = acc
        if locked[i]:
            qdd = 0.0
        else:
            s = 0.0
            for r in range(6):
                s += ws[i, r, _U] * ws[i, r, _ACC]
            qdd = (ws[i, 1, _DU] - s) / ws[i, 0, _DU]
        out[i] = qdd
        ws[i, 0, _ACC] += geo[i, 4, 0] * qdd
        ws[i, 1, _ACC] += geo[i, 4, 1] * qdd
        ws[i, 2, _ACC] += geo[i, 4, 2] * qdd


def chain_rk6(c, ab, w, h, sliding, geo, inertia, grav, locked, ws):
    """One Runge-Kutta step of the n-joint arm from row 7 of ``w`` over ``h``, into row 8.

    The stages of :func:`chain_stage` with the link accelerations of
    :func:`chain_aba` (none for held joints), so that a step is one call.
    """
    n = geo.shape[0]
    for i in range(7):
        chain_stage(c, ab, w, i, h, sliding)
        r = w[i, n:2 * n]
        chain_aba(geo, inertia, grav, locked, w[8, :n], w[8, n:2 * n], r, r, ws)
    chain_stage(c, ab, w, 7, h, sliding)


def chain_rnea(geo, inertia, grav, q, v, acc, out, ws):
    """Inverse dynamics of the chain, ``M q'' + C q' + G`` (recursive Newton-Euler), into ``out``.

    Arguments as :func:`chain_aba`'s, ``acc`` the link accelerations.
    """
    n = q.shape[0]
    for i in range(n):
        ax, ay, az = geo[i, 4, 0], geo[i, 4, 1], geo[i, 4, 2]
        _joint_transform(geo, i, q[i], ws)
        jx, jy, jz = ax * v[i], ay * v[i], az * v[i]
        for r in range(6):
            vel = 0.0
            a = 0.0
            if i > 0:
                for c in range(6):
                    vel += ws[i, r, _X + c] * ws[i - 1, c, _VEL]
                    a += ws[i, r, _X + c] * ws[i - 1, c, _ACC]
            else:
                for c in range(3):
                    a -= ws[i, r, _X + 3 + c] * grav[c]
            ws[i, r, _VEL], ws[i, r, _ACC] = vel, a
        ws[i, 0, _VEL] += jx
        ws[i, 1, _VEL] += jy
        ws[i, 2, _VEL] += jz
        wx, wy, wz = ws[i, 0, _VEL], ws[i, 1, _VEL], ws[i, 2, _VEL]
        lx, ly, lz = ws[i, 3, _VEL], ws[i, 4, _VEL], ws[i, 5, _VEL]
        # a = X a_parent + S q'' + v x (S q')
        ws[i, 0, _ACC] += ax * acc[i] + wy * jz - wz * jy
        ws[i, 1, _ACC] += ay * acc[i] + wz * jx - wx * jz
        ws[i, 2, _ACC] += az * acc[i] + wx * jy - wy * jx
        ws[i, 3, _ACC] += ly * jz - lz * jy
        ws[i, 4, _ACC] += lz * jx - lx * jz
        ws[i, 5, _ACC] += lx * jy - ly * jx
        # f = I a + v x* (I v)
        for r in range(6):
            hv = 0.0
            fa = 0.0
            for c in range(6):
                hv += inertia[i, r, c] * ws[i, c, _VEL]
                fa += inertia[i, r, c] * ws[i, c, _ACC]
            ws[i, r, _TMP] = hv
            ws[i, r, _PA] = fa
        h0, h1, h2 = ws[i, 0, _TMP], ws[i, 1, _TMP], ws[i, 2, _TMP]
        h3, h4, h5 = ws[i, 3, _TMP], ws[i, 4, _TMP], ws[i, 5, _TMP]
        ws[i, 0, _PA] += wy * h2 - wz * h1 + ly * h5 - lz * h4
        ws[i, 1, _PA] += wz * h0 - wx * h2 + lz * h3 - lx * h5
        ws[i, 2, _PA] += wx * h1 - wy * h0 + lx * h4 - ly * h3
        ws[i, 3, _PA] += wy * h5 - wz * h4
        ws[i, 4, _PA] += wz * h3 - wx * h5
        ws[i, 5, _PA] += wx * h4 - wy * h3
    for i in range(n - 1, -1, -1):
        out[i] = geo[i, 4, 0] * ws[i, 0, _PA] + geo[i, 4, 1] * ws[i, 1, _PA] + geo[i, 4, 2] * ws[i, 2, _PA]
        if i > 0:
            for r in range(6):
                f = 0.0
                for k in range(6):
                    f += ws[i, k, _X + r] * ws[i, k, _PA]
                ws[i - 1, r, _PA] += f


def chain_holding(c, ab, w, sliding, geo, inertia, grav, locked, ws, out):
    """Friction torques that hold the ``locked`` joints still at the state in row 7 of ``w``, into ``out``.

    What the rest of eq. (1) leaves at those joints, ``K z - T_L - F_slide -
    (M q'' + C q' + G)``, with ``q''`` the accelerations of the arm with them
    held (0 at the other joints). Rows 0 and 8 of ``w`` are overwritten.
    """
    n = geo.shape[0]
    chain_stage(c, ab, w, 0, 0.0, sliding)
    r = w[0, n:2 * n]
    acc = w[8, 2 * n:3 * n]  # qf of the stage state is not needed again
    q, v = w[8, :n], w[8, n:2 * n]
    chain_aba(geo, inertia, grav, locked, q, v, r, out, ws)
    for j in range(n):
        acc[j] = out[j]
    chain_rnea(geo, inertia, grav, q, v, acc, out, ws)
    for j in range(n):
        out[j] = r[j] - out[j] if locked[j] else 0.0


def chain_substeps(c, ab, w, h, count, sliding, geo, inertia, grav, locked, ws, watch, breakaway, w2, hold):
    """Up to ``count`` Runge-Kutta steps of ``h`` from row 7 of ``w``, until a joint's friction mode ends.

    ``watch[j]`` is the mode (+1 or -1) of a sliding joint j whose friction
    can switch, else 0; a held joint (``locked``) breaks away when its
    holding torque exceeds ``breakaway[j]``. The first step after which
    ``watch[j] q'_j <= 0`` or a held joint's ``breakaway[j] - |hold_j| <= 0``
    is not taken: row 7 keeps the state before it, for the caller to locate
    the event. ``w2`` (9, 4n) and ``hold`` (n,) are scratch. Returns the
    number of steps taken; row 7 holds their end.
    """
    n = geo.shape[0]
    held = False
    for j in range(n):
        held = held or locked[j] != 0
    for k in range(count):
        chain_rk6(c, ab, w, h, sliding, geo, inertia, grav, locked, ws)
        for j in range(n):
            if watch[j] != 0 and watch[j] * w[8, n + j] <= 0.0:
                return k
        if held:
            for m in range(4 * n):
                w2[7, m] = w[8, m]
            chain_holding(c, ab, w2, sliding, geo, inertia, grav, locked, ws, hold)
            for j in range(n):
                if locked[j] and breakaway[j] - abs(hold[j]) <= 0.0:
                    return k
        for m in range(4 * n):
            w[7, m] = w[8, m]
    return count
