"""Compiled kernels of the composite controller's sample and advance (numba).

A kernel module of :mod:`cosim.fmi.jit`: plain Python, compiled when
:func:`cosim.fmi.jit.load_kernels` loads it (the law loads it only so, and
the package works without numba). Each kernel does
what the numpy path of :class:`controller_fmu.composite.CompositeNNController`
does, operation for operation, in loops: only the order of the sums inside
the matrix-vector products (and the last bit of ``tanh``) may differ, which
keeps every result within a few ulps of the numpy path's.

Layouts
-------
Every array is flat, row-major in the shape given (numba's ``reshape`` is a
call into its C helpers, which cost more than the arithmetic of a small
network), and ``W^T`` of a layer is ``wt`` (n, hidden).
``inp`` (8, n): rows q, q', qf, qf', phi, q_d, q_d', q_d'' (the last three
written by :func:`sample` itself for the internal reference).
``ref`` (2, n): rows A, offset of the internal reference.
``gains`` (5, n): rows Lambda, Kv, Ku, Kf, K_nom.
``out`` (10 n + 3,): tau, e, r, phi, tau0, tau1, tauf, phi', v1, q_d (n each),
then |xi|, |W0|, |W1| -- the sample of one communication point.
"""
import math

import numpy as np


def _activate(half_vt, x, sigma):
    """sigma = tanh(half_vt x) / 2 + 1/2, with ``half_vt`` (len(sigma), len(x)) flat (row-major)."""
    m = x.shape[0]
    for j in range(sigma.shape[0]):
        a = 0.0
        row = j * m
        for i in range(m):
            a += half_vt[row + i] * x[i]
        sigma[j] = math.tanh(a) * 0.5 + 0.5


def _output(wt, sigma, i, w2):
    """Row i of ``W^T sigma``, ``wt`` (rows, len(sigma)) flat, and ``w2`` (the squared norm of the
    rows before) summed on over row i: one pass, so that the two sums overlap."""
    s = sigma.shape[0]
    f = 0.0
    for j in range(s):
        w = wt[i * s + j]
        f += w * sigma[j]
        w2 += w * w
    return f, w2


def sample(t, internal, n, ref, omega, offset, inp, gains, half_vt0, half_vt1, w0t, y, w1t, gamma, x,
           sigma0, sigma1, out):
    """One sample: the torque (55) and every signal of it, into ``out`` (module docstring).

    With ``internal``, the reference is that of
    :class:`controller_fmu.reference.SineReference` at ``t`` (``offset``:
    whether it has centres). Writes the activations into ``sigma0``,
    ``sigma1`` and the network inputs into ``x`` and ``y[:3n]``. Every array
    is flat (row-major) in the module docstring's shapes.
    """
    if internal:
        s = math.sin(omega * t)
        c = math.cos(omega * t)
        w2 = omega * omega
        for i in range(n):
            a = ref[i]
            # no "+ 0.0" without centres: it would turn a -0.0 into +0.0
            inp[5 * n + i] = ref[n + i] + a * s if offset else a * s
            inp[6 * n + i] = a * omega * c
            inp[7 * n + i] = -a * w2 * s
    for i in range(n):
        q, dq, qd, dqd, ddqd = inp[i], inp[n + i], inp[5 * n + i], inp[6 * n + i], inp[7 * n + i]
        x[i] = ddqd
        x[n + i] = dqd
        x[2 * n + i] = dq
        x[3 * n + i] = q
        x[4 * n + i] = 1.0 if dq > 0.0 else (-1.0 if dq < 0.0 else 0.0)
        e = qd - q
        out[9 * n + i] = qd
        out[n + i] = e
        out[2 * n + i] = (dqd - dq) + gains[i] * e
    x[5 * n] = 1.0
    _activate(half_vt0, x, sigma0)
    norm0 = 0.0
    for i in range(n):
        f, norm0 = _output(w0t, sigma0, i, norm0)
        tau0 = f + gains[n + i] * out[2 * n + i]
        out[4 * n + i] = tau0
        y[i] = tau0
        y[n + i] = inp[i]
        y[2 * n + i] = inp[n + i]
    _activate(half_vt1, y, sigma1)
    xi = 0.0
    for i in range(n):
        r = out[2 * n + i]
        xi += r * r
    norm1 = 0.0
    for i in range(n):
        f, norm1 = _output(w1t, sigma1, i, norm1)
        phi = inp[4 * n + i]
        tau0 = out[4 * n + i]
        tau1 = f + gains[2 * n + i] * phi
        tauf = -gains[3 * n + i] * (inp[3 * n + i] - inp[n + i])
        out[3 * n + i] = phi
        out[5 * n + i] = tau1
        out[6 * n + i] = tauf
        out[i] = tau0 + tauf if gamma == 0.0 else tau0 + gamma * tau1 + tauf
        out[7 * n + i] = tau0 - gains[4 * n + i] * (inp[2 * n + i] - inp[i])
        out[8 * n + i] = phi + out[2 * n + i]
        if gamma != 0.0:
            xi += phi * phi
    out[10 * n] = math.sqrt(xi)
    out[10 * n + 1] = math.sqrt(norm0)
    out[10 * n + 2] = math.sqrt(norm1)


def _layer_update(wt, sigma, v, rate, gamma_gain, h, bound, before):
    """:func:`controller_fmu.nn.robust_layer_update` for a dead-zone factor already in ``h``.

    ``wt`` (len(v), len(sigma)) and ``before`` flat. The sums of the projection (|W|^2 before the
    step, the step's outward part and |W|^2 after it) are taken in passes that each make several
    at once, every sum in the order of the numpy path's.
    """
    if rate > 0.0:
        decay = math.exp(-rate * h)
        gain = -math.expm1(-rate * h) / rate
    else:
        decay = 1.0
        gain = h
    g = gain * gamma_gain
    s = sigma.shape[0]
    if not bound > 0.0:
        for i in range(v.shape[0]):
            gv = g * v[i]
            for j in range(s):
                wt[i * s + j] = wt[i * s + j] * decay + gv * sigma[j]
        return
    w2 = 0.0
    outward = 0.0
    norm2 = 0.0
    for i in range(v.shape[0]):
        gv = g * v[i]
        for j in range(s):
            b = wt[i * s + j]
            w = b * decay + gv * sigma[j]
            before[i * s + j] = b
            wt[i * s + j] = w
            w2 += b * b
            d = w - b
            outward += d * b
            norm2 += w * w
    m2 = bound * bound
    f = ((1.0 + 0.1) * w2 - m2) / (0.1 * m2)
    if f > 0.0:
        c = min(f, 1.0) * outward / w2 if outward > 0.0 else 0.0
        norm2 = 0.0
        for k in range(wt.shape[0]):
            b = before[k]
            d = wt[k] - b
            if outward > 0.0:
                d -= c * b
            w = d + b
            wt[k] = w
            norm2 += w * w
    if norm2 > m2:
        scale = bound / math.sqrt(norm2)
        for k in range(wt.shape[0]):
            wt[k] *= scale


def advance(out, v0, w0t, sigma0, w1t, sigma1, leak0, leak1, gamma0, gamma1, h, kappa, m0, m1, gamma,
            before0, before1):
    """Move W0 (56) along ``v0`` (r, or the composite signal) and, unless ``gamma == 0``, W1 (57)
    over ``h`` with the sample ``out`` held."""
    if kappa <= 0.0:
        return
    n = v0.shape[0]
    step = h if kappa == 1.0 else kappa * h
    _layer_update(w0t, sigma0, v0, leak0, gamma0, step, m0, before0)
    if gamma != 0.0:
        _layer_update(w1t, sigma1, out[8 * n:9 * n], leak1, gamma1, step, m1, before1)


# ------------------------------------------------------------- one buffer, few arguments
# A call's cost is mostly numba's check of each argument, so the law keeps all
# its arrays as views of one buffer and each call passes that buffer and the sizes.
#: Scalars at the head of the buffer, in this order.
SCALARS = ("omega", "gamma", "Gamma0", "Gamma1", "k", "sigma_mod", "M0", "M1", "r_dead", "offset", "k_pred", "tau_lag")


def _offsets(n, s0, s1):
    """:func:`layout` as a tuple (no allocation: the kernels take it on every call)."""
    m0, m1 = 5 * n + 1, 3 * n + s1 * n + 1
    gains = len(SCALARS)
    ref = gains + 5 * n
    inp = ref + 2 * n
    x = inp + 8 * n
    y = x + m0
    sigma0 = y + m1
    sigma1 = sigma0 + s0
    out = sigma1 + s1
    w0t = out + 10 * n + 3
    before0 = w0t + n * s0
    before1 = before0 + n * s0
    half_vt0 = before1 + n * s1
    half_vt1 = half_vt0 + s0 * m0
    return (gains, ref, inp, x, y, sigma0, sigma1, out, w0t, before0, before1, half_vt0, half_vt1,
            half_vt1 + s1 * m1)


def layout(n, s0, s1):
    """Offsets of the buffer's parts: gains, ref, inp, x, y, sigma0, sigma1, out, w0t,
    before0, before1, half_vt0, half_vt1, and the total size (14 entries). Every part is
    flat, row-major in the shape of the module docstring."""
    return np.array(_offsets(n, s0, s1), np.int64)


def sample_buffer(t, internal, buf, n, s0, s1):
    """:func:`sample` on the parts of ``buf`` (see :func:`layout`)."""
    o = _offsets(n, s0, s1)
    m0, m1 = 5 * n + 1, 3 * n + s1 * n + 1
    y = buf[o[4]:o[4] + m1]
    sample(t, internal, n, buf[o[1]:o[1] + 2 * n], buf[0], buf[9] != 0.0, buf[o[2]:o[2] + 8 * n],
           buf[o[0]:o[0] + 5 * n], buf[o[11]:o[11] + s0 * m0], buf[o[12]:o[12] + s1 * m1],
           buf[o[8]:o[8] + n * s0], y, y[3 * n:3 * n + s1 * n], buf[1], buf[o[3]:o[3] + m0],
           buf[o[5]:o[5] + s0], buf[o[6]:o[6] + s1], buf[o[7]:o[7] + 10 * n + 3])


def advance_buffer(buf, n, s0, s1, h):
    """:func:`advance` on the parts of ``buf``, with the leaks and the dead-zone factor of
    :meth:`controller_fmu.composite.CompositeNNController.advance` worked out here."""
    o = _offsets(n, s0, s1)
    out = buf[o[7]:o[7] + 10 * n + 3]
    xi = out[10 * n]
    gamma0, gamma1, k, sigma_mod, r_dead = buf[2], buf[3], buf[4], buf[5], buf[8]
    leak0 = k * gamma0 * xi
    leak1 = k * gamma1 * xi
    if sigma_mod != 0.0:
        leak0 += gamma0 * sigma_mod
        leak1 += gamma1 * sigma_mod
    kappa = 1.0
    if r_dead != 0.0:
        r2 = 0.0
        for i in range(n):
            r2 += out[2 * n + i] * out[2 * n + i]
        kappa = min(1.0, max(0.0, math.sqrt(r2) / r_dead - 1.0)) if r_dead > 0.0 else 1.0
    tau_lag = buf[11]
    if tau_lag != 0.0:
        # the lag normalisation (controller_fmu.composite.lag_scale) on phi' = tau0 - K_nom z
        lag2 = 0.0
        for i in range(n):
            lag2 += out[7 * n + i] * out[7 * n + i]
        kappa = kappa * (1.0 / (1.0 + lag2 / (tau_lag * tau_lag)))
    y = buf[o[4]:o[4] + 3 * n + s1 * n + 1]
    w0t = buf[o[8]:o[8] + n * s0]
    w1t = y[3 * n:3 * n + s1 * n]
    before0 = buf[o[9]:o[9] + n * s0]
    before1 = buf[o[10]:o[10] + n * s1]
    sigma0 = buf[o[5]:o[5] + s0]
    sigma1 = buf[o[6]:o[6] + s1]
    k_pred = buf[10]
    if k_pred == 0.0:
        advance(out, out[2 * n:3 * n], w0t, sigma0, w1t, sigma1, leak0, leak1, gamma0, gamma1, h, kappa, buf[6],
                buf[7], buf[1], before0, before1)
        return
    # composite adaptation: W0's signal is r less k_pred times the torque prediction error
    # W0^T sigma0 - K_nom z, which is phi' - Kv r (controller_fmu.composite.composite_signal)
    kv = buf[o[0] + n:o[0] + 2 * n]
    v0 = np.empty(n)
    for i in range(n):
        r = out[2 * n + i]
        v0[i] = r - k_pred * (out[7 * n + i] - kv[i] * r)
    advance(out, v0, w0t, sigma0, w1t, sigma1, leak0, leak1, gamma0, gamma1, h, kappa, buf[6], buf[7], buf[1],
            before0, before1)
