"""The closed loop of :mod:`cosim.experiments.studysim`, plain Python that numba compiles.

A kernel module of :mod:`cosim.fmi.jit`, compiled only: the models' own
kernels (the plant's Runge-Kutta step, the composite law's sample and
advance, the AIM law's) are bound to the names below by
:func:`cosim.experiments.studysim.kernels` before the first call, so that a
whole loop of many communication steps is one compiled call, for one
configuration (:func:`run_one`) or many (:func:`run_many`, whose loop over
configurations :mod:`~cosim.experiments.studysim` compiles in parallel).

What a step does is what :func:`cosim.engine.loop.run_inprocess` does with
a :class:`plant_fmu.model.FlexibleJointArm` (behind the long-run study's
:class:`~cosim.experiments.longrun.NoisyMeasurement`) and a controller on
its compiled path, in the same order and with the same arithmetic; the
plant's switching (:class:`plant_fmu.integrator.SwitchedArm`: the located
friction events and the choice of modes at rest) is written out here for
the two-link arm, operation for operation.

Layout of a configuration
-------------------------
``f`` (F_SIZE + controller,) floats, ``k`` (K_SIZE,) integers; the
offsets are the constants below. The plant's part: the 21 constants of
``FlexibleJointArm._const``, then :data:`P_OMEGA` ... (the sub-step
bound's inputs, the breakaway torques), the state ``x`` (8,) and the noise
levels. The controller's part starts at :data:`F_CTRL`: for the composite
law ``phi`` (n,) then its buffer (:func:`controller_fmu._composite_kernels.layout`),
for AIM the block of :mod:`controller_fmu._aim_kernels`.
"""
import math

import numpy as np

# bound by cosim.experiments.studysim.kernels() to the models' compiled kernels
two_link_rk6 = two_link_rates = two_link_holds = two_link_substeps = illinois_trial = illinois_update = None
sample_buffer = advance_buffer = layout = None
aim_sample = aim_advance = None
#: numba's ``prange`` in the parallel build of :func:`run_many`
prange = range

# ------------------------------------------------------------------ the layout of f and k
P_OMEGA, P_SUBSTEP, P_INTERNAL, P_SPEED, P_BREAK, P_ACCURACY, P_GROWTH, P_GROWTH_C, P_MIN = (
    21, 22, 23, 24, 25, 27, 28, 29, 30)
P_X = 32
P_SIGMA = 40
F_CTRL = 42
K_FRICTIONAL, K_SLIDING, K_MODES, K_LAW, K_SIZES, K_NOISE, K_INTERNAL, K_DIVERGED, K_CAUSE, K_CLOCK = (
    0, 2, 4, 6, 7, 10, 11, 12, 13, 14)
K_SIZE = 15
#: ``k[K_CAUSE]`` of a stopped run: a value not finite, a read-out |q| above the bound, stopped by the caller.
NOT_FINITE, Q_BOUND, STOPPED = 1, 2, 3
LAW_COMPOSITE, LAW_AIM = 0, 1
#: Columns of a record row: true q (2), tau (2), two norms (|W0|, |W1| or |theta|, 0).
RECORD = 6
_LOCATE_RTOL = 1e-13
_LOCATE_MAXITER = 100


# ------------------------------------------------------------------ the plant
def _rk6(f, a, b, x0, h, u, s1, s2, k, stages, out):
    """``FlexibleJointArm._rk6`` on its compiled path: one step from ``x0`` into ``out``."""
    two_link_rk6(f[:21], a, b, x0, h, u[0], u[1], u[2], u[3], s1, s2, k[K_SLIDING] != 0 and s1 != 0,
                 k[K_SLIDING + 1] != 0 and s2 != 0, stages, out)


def _event_value(f, k, x, u, s1, s2, i):
    """Joint i's entry of ``FlexibleJointArm._event_values`` at ``x`` (8,) in the modes ``s1, s2``."""
    if k[K_FRICTIONAL + i] == 0:
        return 1.0
    s = s1 if i == 0 else s2
    if s != 0:
        return s * x[2 + i]
    hold1, hold2 = two_link_holds(f[:21], u[2], u[3], s1, s2, k[K_SLIDING] != 0 and s1 != 0,
                                  k[K_SLIDING + 1] != 0 and s2 != 0, x[0], x[1], x[2], x[3], x[4], x[5])
    hold = hold1 if i == 0 else hold2
    return f[P_BREAK + i] - abs(hold)


def _consistent(f, k, x, u, m1, m2, rest1, rest2):
    """Whether the modes ``m1, m2`` fit the set-valued friction at ``x`` (``SwitchedArm._settle_modes``)."""
    fr1 = k[K_SLIDING] != 0 and m1 != 0
    fr2 = k[K_SLIDING + 1] != 0 and m2 != 0
    rates = two_link_rates(f[:21], u[0], u[1], u[2], u[3], m1, m2, fr1, fr2, x[0], x[1], x[2], x[3], x[4], x[5],
                           x[6], x[7])
    hold1, hold2 = two_link_holds(f[:21], u[2], u[3], m1, m2, fr1, fr2, x[0], x[1], x[2], x[3], x[4], x[5])
    if rest1 and m1 == 0 and not abs(hold1) <= f[P_BREAK]:
        return False
    if rest2 and m2 == 0 and not abs(hold2) <= f[P_BREAK + 1]:
        return False
    if rest1 and m1 != 0 and not m1 * rates[2] > 0.0:
        return False
    if rest2 and m2 != 0 and not m2 * rates[3] > 0.0:
        return False
    return True


def _settle_modes(f, k, x, u):
    """``SwitchedArm._settle_modes`` of the two-link arm: the modes in ``k`` at the state ``x``."""
    rest1 = k[K_FRICTIONAL] != 0 and x[2] == 0.0
    rest2 = k[K_FRICTIONAL + 1] != 0 and x[3] == 0.0
    for i in range(2):
        if k[K_FRICTIONAL + i] == 0:
            k[K_MODES + i] = 1
        elif not (rest1 if i == 0 else rest2):
            k[K_MODES + i] = 1 if x[2 + i] > 0.0 else -1
    if not (rest1 or rest2):
        return
    m1, m2 = k[K_MODES], k[K_MODES + 1]
    # plant_fmu.integrator.mode_trials: none released, then one (in joint order, +1 before -1), then both
    h1 = 0 if rest1 else m1
    h2 = 0 if rest2 else m2
    if _consistent(f, k, x, u, h1, h2, rest1, rest2):
        k[K_MODES], k[K_MODES + 1] = h1, h2
        return
    for joint in range(2):
        if not (rest1 if joint == 0 else rest2):
            continue
        for sign in (1, -1):
            t1 = sign if joint == 0 else h1
            t2 = sign if joint == 1 else h2
            if _consistent(f, k, x, u, t1, t2, rest1, rest2):
                k[K_MODES], k[K_MODES + 1] = t1, t2
                return
    if rest1 and rest2:
        for sign1 in (1, -1):
            for sign2 in (1, -1):
                if _consistent(f, k, x, u, sign1, sign2, rest1, rest2):
                    k[K_MODES], k[K_MODES + 1] = sign1, sign2
                    return
    k[K_MODES], k[K_MODES + 1] = h1, h2


def _locate(f, k, a, b, x0, u, s1, s2, i, g_lo, g_hi, h, stages, xt):
    """``plant_fmu.integrator.locate_event`` for joint i's event value along a step from ``x0``."""
    lo, hi = 0.0, h
    side = 0
    for _ in range(_LOCATE_MAXITER):
        if hi - lo <= _LOCATE_RTOL * h:
            break
        t = illinois_trial(lo, hi, g_lo, g_hi)
        _rk6(f, a, b, x0, t, u, s1, s2, k, stages, xt)
        lo, hi, g_lo, g_hi, side = illinois_update(lo, hi, g_lo, g_hi, side, t,
                                                   _event_value(f, k, xt, u, s1, s2, i))
    return hi


def _substep_with_events(f, k, a, b, x, dt, u, stages, x0, x1):
    """``SwitchedArm._substep_with_events``: one sub-step of ``dt`` from ``x`` (8,), in place."""
    remaining = dt
    for _ in range(8):
        s1, s2 = k[K_MODES], k[K_MODES + 1]
        x0[:] = x
        _rk6(f, a, b, x0, remaining, u, s1, s2, k, stages, x1)
        end1 = _event_value(f, k, x1, u, s1, s2, 0)
        end2 = _event_value(f, k, x1, u, s1, s2, 1)
        fired1 = k[K_FRICTIONAL] != 0 and end1 <= 0.0
        fired2 = k[K_FRICTIONAL + 1] != 0 and end2 <= 0.0
        if not (fired1 or fired2):
            x[:] = x1
            return
        joint, t_event = -1, 0.0
        for i in range(2):
            if not (fired1 if i == 0 else fired2):
                continue
            t_i = _locate(f, k, a, b, x0, u, s1, s2, i, _event_value(f, k, x0, u, s1, s2, i),
                          end1 if i == 0 else end2, remaining, stages, x1)
            if joint < 0 or t_i < t_event:
                joint, t_event = i, t_i
        _rk6(f, a, b, x0, t_event, u, s1, s2, k, stages, x)
        was = s1 if joint == 0 else s2
        if was != 0:
            x[2 + joint] = 0.0
            k[K_MODES + joint] = 0
        _settle_modes(f, k, x, u)
        if was == 0 and k[K_MODES + joint] == 0:
            # a located breakaway the mode search did not confirm: release towards the holding torque
            m1, m2 = k[K_MODES], k[K_MODES + 1]
            hold1, hold2 = two_link_holds(f[:21], u[2], u[3], m1, m2, k[K_SLIDING] != 0 and m1 != 0,
                                          k[K_SLIDING + 1] != 0 and m2 != 0, x[0], x[1], x[2], x[3], x[4], x[5])
            hold = hold1 if joint == 0 else hold2
            k[K_MODES + joint] = 1 if hold > 0.0 else -1
        remaining -= t_event
        if remaining <= _LOCATE_RTOL * dt:
            return
    x0[:] = x
    _rk6(f, a, b, x0, remaining, u, k[K_MODES], k[K_MODES + 1], k, stages, x)


def _substep_bound(f, rate):
    """``plant_fmu.integrator.substep_bound`` at the rate ``rate`` [1/s]."""
    if not rate > 0.0:
        return f[P_INTERNAL]
    omega_h = min(f[P_ACCURACY], (f[P_GROWTH] / (f[P_GROWTH_C] * rate)) ** (1.0 / 7.0))
    return min(f[P_INTERNAL], max(omega_h / rate, f[P_MIN]))


def plant_advance(f, k, a, b, h, tau1, tau2, u, stages, x0, x1):
    """``SwitchedArm.advance`` of the two-link arm over ``h`` with ``tau`` held, no load, on ``f``'s state.

    ``u`` (4,), ``stages`` (8, 8), ``x0`` and ``x1`` (8,) are scratch.
    """
    x = f[P_X:P_X + 8]
    bound = f[P_SUBSTEP]
    rate = f[P_SPEED] * (abs(x[2]) + abs(x[3]))
    if rate > f[P_OMEGA]:
        bound = min(bound, _substep_bound(f, rate))
    count = max(1, math.ceil(h / bound - 1e-9))
    dt = h / count
    u[0], u[1], u[2], u[3] = tau1, tau2, 0.0, 0.0
    s1, s2 = k[K_MODES], k[K_MODES + 1]
    fr1, fr2 = k[K_FRICTIONAL] != 0, k[K_FRICTIONAL + 1] != 0
    done = two_link_substeps(f[:21], a, b, x, dt, count, tau1, tau2, 0.0, 0.0, s1, s2,
                             k[K_SLIDING] != 0 and s1 != 0, k[K_SLIDING + 1] != 0 and s2 != 0,
                             s1 if fr1 else 0, s2 if fr2 else 0,
                             f[P_BREAK] if fr1 and s1 == 0 else -1.0, f[P_BREAK + 1] if fr2 and s2 == 0 else -1.0,
                             stages, x1)
    for _ in range(count - done):
        if fr1 or fr2:
            _substep_with_events(f, k, a, b, x, dt, u, stages, x0, x1)
        else:
            x0[:] = x
            _rk6(f, a, b, x0, dt, u, k[K_MODES], k[K_MODES + 1], k, stages, x)


# ------------------------------------------------------------------ the loop
def _diverged(m, tau1, tau2, q_bound):
    """``cosim.engine.loop._check``: why the read-outs ``m`` (8,) or the torque end the run (0: they do not).

    In its order: the read-outs signal by signal, each one's values first finite then in bound, then the torque.
    """
    for j in range(8):
        if not math.isfinite(m[j]):
            return NOT_FINITE
        if j < 2 and abs(m[j]) > q_bound:
            return Q_BOUND
    if not (math.isfinite(tau1) and math.isfinite(tau2)):
        return NOT_FINITE
    return 0


def run_one(f, k, a, b, t0, h, count, ref, noise, record, q_bound):
    """``count`` steps of the closed loop of one configuration from ``t0``; rows ``0 .. count`` into ``record``.

    Parameters
    ----------
    f : (F,) float array
    k : (K_SIZE,) int array
        The configuration (module docstring), its state updated in place;
        ``k[K_DIVERGED]`` becomes the row at which the run stopped (the
        offending row, the last written), -1 while it runs on, and
        ``k[K_CAUSE]`` why (:data:`NOT_FINITE`, :data:`Q_BOUND`). With ``k[K_CLOCK]``
        the controller samples at the FMUs' times (row ``n`` at ``(t0 + (n - 1) h) + h``).
    a, b : (7, 7), (7,) arrays
        The plant's Runge-Kutta tableau.
    t0, h : float
        The first communication point and the step [s]; row ``n`` is at ``t0 + n h``.
    count : int
    ref : (3, count + 1, n) array
        ``q_d, q_d', q_d''`` at the rows' points, for an external reference
        (the layout of :meth:`cosim.experiments.references.Reference.sample`).
    noise : (count + 1, 8) array
        The standard normal draws of the read-outs (``q, q', qf, qf'``), when ``k[K_NOISE]``.
    record : (count + 1, RECORD) array
    q_bound : float
        The read-out |q| at which the run stops [rad].
    """
    n = k[K_SIZES]
    stages = np.empty((8, 8))
    x0 = np.empty(8)
    x1 = np.empty(8)
    m = np.empty(8)
    u = np.empty(4)
    x = f[P_X:P_X + 8]
    ctrl = f[F_CTRL:]
    law = k[K_LAW]
    internal = k[K_INTERNAL] != 0
    s0, s1 = k[K_SIZES + 1], k[K_SIZES + 2]
    buf = ctrl[n:]
    if law == LAW_COMPOSITE:
        o = layout(n, s0, s1)
    else:
        o = np.zeros(14, np.int64)
    inp = buf[o[2]:o[2] + 8 * n]
    out = buf[o[7]:o[7] + 10 * n + 3]
    for step in range(count + 1):
        # the in-process loop's clock counts the points from t0; an FMU's is the last point plus h
        t = t0 + step * h if k[K_CLOCK] == 0 or step == 0 else (t0 + (step - 1) * h) + h
        if k[K_NOISE] != 0:
            sq, sd = f[P_SIGMA], f[P_SIGMA + 1]
            for j in range(8):
                m[j] = x[j] + (sq if (j // 2) % 2 == 0 else sd) * noise[step, j]
        else:
            m[:] = x
        if law == LAW_COMPOSITE:
            for j in range(4 * n):
                inp[j] = m[j]
            for j in range(n):
                inp[4 * n + j] = ctrl[j]
            if not internal:
                for r in range(3):
                    for j in range(n):
                        inp[(5 + r) * n + j] = ref[r, step, j]
            sample_buffer(t, internal, buf, n, s0, s1)
            tau1, tau2 = out[0], out[1]
            norm1, norm2 = out[10 * n + 1], out[10 * n + 2]
        else:
            tau1, tau2, norm1 = aim_sample(t, internal, ctrl, m, ref[:, step, :])
            norm2 = 0.0
        row = record[step]
        row[0], row[1], row[2], row[3], row[4], row[5] = x[0], x[1], tau1, tau2, norm1, norm2
        cause = _diverged(m, tau1, tau2, q_bound)
        if cause != 0:
            k[K_DIVERGED] = step
            k[K_CAUSE] = cause
            return
        if step == count:
            return
        plant_advance(f, k, a, b, h, tau1, tau2, u, stages, x0, x1)
        if law == LAW_COMPOSITE:
            advance_buffer(buf, n, s0, s1, h)
            for j in range(n):
                ctrl[j] = ctrl[j] + h * out[7 * n + j]
        else:
            aim_advance(ctrl, h)


def run_many(f, k, a, b, t0, h, count, refs, which_ref, noise, which_noise, records, q_bound):
    """:func:`run_one` for every configuration ``c`` not stopped yet (``k[c, K_DIVERGED] < 0``).

    ``f`` (C, F), ``k`` (C, K_SIZE) the configurations; ``refs`` (R, 3,
    count + 1, n) the external references, configuration ``c`` taking
    ``refs[which_ref[c]]``; ``noise`` (D, count + 1, 8) the draws,
    ``c`` taking ``noise[which_noise[c]]``; ``records`` (C, count + 1,
    RECORD). :mod:`~cosim.experiments.studysim` compiles this loop with
    numba's ``parallel``, the configurations spread over its threads.
    """
    for c in prange(f.shape[0]):
        if k[c, K_DIVERGED] < 0:
            run_one(f[c], k[c], a, b, t0, h, count, refs[which_ref[c]], noise[which_noise[c]], records[c], q_bound)
