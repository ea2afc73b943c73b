"""Per-period metrics of a run: how the tracking error evolves period by period.

An adaptive controller that learns makes each period of the (periodic)
reference better than the one before; one that has stopped learning repeats
the same error every period. :func:`period_metrics` cuts a run into the
reference's periods (20 s by default: the paper's ``q_d = A sin(w t)`` with
``w = 0.1 pi``) and gives, per period and joint, the RMS and max of ``|e|``
and the RMS of ``|tau|``, with the norms of the adapted quantities (``W0``,
``W1`` of the NN controllers, ``theta^`` of the AIM baseline) at the period's
end. :func:`learning_summary` condenses those rows into the learning columns
of a row (first and last period, their ratio, whether the error fell in every
period): the columns of the gains study and of ``flexcosim learn``.
"""
from __future__ import annotations

import math
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from controller_fmu import laws

from .metrics import DEFAULT_AMPLITUDE, DEFAULT_OMEGA, divergence, sine

#: Period of the paper's reference [s]: 2 pi / w.
PERIOD = 2.0 * math.pi / DEFAULT_OMEGA
#: Relative tolerance of "no higher than the period before".
MONOTONE_TOLERANCE = 0.01
#: Outputs that measure how far the adaptation has gone, when the controller has them: the laws' norms.
NORMS = laws.NORMS
#: Band [Hz] and window [s] of the burst measure: the arm's motor-on-spring mode, 12-16 Hz at
#: the nominal stiffness, that the paper's feedback gains destabilise while the second link
#: is stretched out (docs/studies/bursts.md).
BURST_BAND = (8.0, 20.0)
BURST_WINDOW = 1.0


def horizon(periods: int) -> float:
    """Stop time [s] of ``periods`` whole periods of the reference."""
    if not (isinstance(periods, int) and periods >= 1):
        raise ValueError(f"periods = {periods!r} must be an integer >= 1")
    return periods * PERIOD


def period_metrics(result: np.ndarray, period: float = PERIOD, plant: str = "plant",
                   controller: str = "ctrl", amplitude: Sequence[float] = DEFAULT_AMPLITUDE,
                   omega: float = DEFAULT_OMEGA, qd: Optional[np.ndarray] = None) -> List[Dict[str, float]]:
    """Per-period metrics of one closed-loop run.

    Period ``p`` (1-based) is ``[(p - 1) T, p T)``; only periods that the run
    completed before a divergence are reported.

    Parameters
    ----------
    result : numpy structured array
        ``time`` first, columns ``<plant>.q[i]``, ``<controller>.tau[i]`` and
        optionally ``<controller>.W0_norm`` etc. (:data:`NORMS`).
    period : float
        T [s].
    amplitude, omega
        The sine ``A sin(omega t)`` the errors are taken against (the paper's reference).
    qd : ndarray, shape (rows, n), optional
        A user's reference at the result's times, instead of the sine.

    Returns
    -------
    list of dict
        One dict per complete period: ``period``, ``t_end``, per joint ``i``
        ``rms_e_i``, ``max_e_i``, ``rms_tau_i`` ([rad], [rad], [N.m]),
        ``burst_i`` (the largest RMS over 1 s windows of tau_i band-passed to
        :data:`BURST_BAND`, [N.m]; NaN when the rows are too sparse for that
        band), and each norm the result has, taken at the row nearest ``t_end``.
    """
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f"period = {period!r} must be finite and > 0")
    t = np.asarray(result["time"], dtype=float)
    if t.size == 0:
        return []
    names = result.dtype.names
    joints = [i for i in range(1, 10) if f"{plant}.q[{i}]" in names]
    qd = sine(t, amplitude, omega) if qd is None else np.asarray(qd, dtype=float)
    _, diverged_at = divergence(result, plant)
    reached = t[-1] if diverged_at is None else diverged_at
    # 1e-9 relative: the last row of a run of N periods is at N T up to rounding
    complete = int(math.floor(reached / period + 1e-9))
    if diverged_at is not None and complete * period >= diverged_at:
        complete -= 1  # the period in which it diverged is not complete
    eps = 1e-9 * period
    errors = {i: qd[:, i - 1] - np.asarray(result[f"{plant}.q[{i}]"], dtype=float) for i in joints}
    torques = {i: np.asarray(result[f"{controller}.tau[{i}]"], dtype=float) for i in joints}
    norms = {n: np.asarray(result[f"{controller}.{n}"], dtype=float) for n in NORMS
             if f"{controller}.{n}" in names}
    valid = int(np.searchsorted(t, reached, side="left")) if diverged_at is not None else t.size
    bursts = {i: _band_passed(t[:valid], torques[i][:valid]) for i in joints}
    rows = []
    for p in range(1, complete + 1):
        start, end = (p - 1) * period, p * period
        window = (t >= start - eps) & (t < end - eps)
        if not window.any():
            continue
        row: Dict[str, float] = {"period": p, "t_end": end}
        for i in joints:
            e, tau = errors[i][window], torques[i][window]
            row[f"rms_e_{i}"] = float(np.sqrt(np.mean(e * e)))
            row[f"max_e_{i}"] = float(np.max(np.abs(e)))
            row[f"rms_tau_{i}"] = float(np.sqrt(np.mean(tau * tau)))
            row[f"burst_{i}"] = _window_peak(t, bursts[i], start, end)
        last = int(np.searchsorted(t, end + eps, side="right")) - 1
        for name, values in norms.items():
            row[name] = float(values[last])
        rows.append(row)
    return rows


def _band_passed(t: np.ndarray, x: np.ndarray) -> Optional[np.ndarray]:
    """``x`` band-passed to :data:`BURST_BAND` (zero phase), or None if sampled too coarsely."""
    from scipy.signal import butter, sosfiltfilt

    if t.size < 64:
        return None
    fs = 1.0 / float(np.median(np.diff(t)))
    # relative slack: a grid of 0.02 s steps must count as 50 Hz, not 50.000000001
    if fs <= 2.5 * BURST_BAND[1] * (1.0 + 1e-9):
        return None
    sos = butter(4, BURST_BAND, btype="bandpass", fs=fs, output="sos")
    return sosfiltfilt(sos, x)


def _window_peak(t: np.ndarray, x: Optional[np.ndarray], start: float, end: float) -> float:
    """Largest RMS of ``x`` over :data:`BURST_WINDOW` windows of ``[start, end)``."""
    if x is None:
        return math.nan
    peak = 0.0
    n = max(1, int(round((end - start) / BURST_WINDOW)))
    for k in range(n):
        a, b = np.searchsorted(t[:x.size], (start + k * BURST_WINDOW, start + (k + 1) * BURST_WINDOW))
        if b > a:
            peak = max(peak, float(np.sqrt(np.mean(x[a:b] ** 2))))
    return peak


def is_monotone(rows: Sequence[Mapping[str, float]], joint: int,
                tolerance: float = MONOTONE_TOLERANCE) -> bool:
    """Whether every period's RMS |e| of ``joint`` is at most ``1 + tolerance`` times the one before."""
    values = [r[f"rms_e_{joint}"] for r in rows]
    return all(b <= a * (1.0 + tolerance) for a, b in zip(values, values[1:]))


def learning_summary(rows: Sequence[Mapping[str, float]], joints: Sequence[int] = (1, 2)
                     ) -> Dict[str, object]:
    """The study's columns from :func:`period_metrics` rows.

    Returns
    -------
    dict
        ``periods`` (complete periods), per joint ``rms_e_first_i``,
        ``rms_e_last_i``, ``max_e_last_i``, ``rms_tau_last_i``, ``burst_last_i``, ``learning_i``
        (last / first RMS |e|: below 1 means the error fell), ``monotone_i``
        (every period no worse than the one before, 1 % tolerance); and
        ``W_max``, the largest adapted-weight norm at a period's end. NaN
        (False for ``monotone_i``) where no period was completed.
    """
    out: Dict[str, object] = {"periods": len(rows)}
    for i in joints:
        if rows:
            first, last = rows[0][f"rms_e_{i}"], rows[-1][f"rms_e_{i}"]
            out.update({f"rms_e_first_{i}": first, f"rms_e_last_{i}": last,
                        f"max_e_last_{i}": rows[-1][f"max_e_{i}"],
                        f"rms_tau_last_{i}": rows[-1][f"rms_tau_{i}"],
                        f"burst_last_{i}": rows[-1].get(f"burst_{i}", math.nan),
                        f"learning_{i}": last / first if first > 0.0 else math.nan,
                        f"monotone_{i}": is_monotone(rows, i)})
        else:
            out.update({f"{m}_{i}": math.nan for m in ("rms_e_first", "rms_e_last", "max_e_last",
                                                        "rms_tau_last", "burst_last", "learning")})
            out[f"monotone_{i}"] = False
    norms = [r[n] for r in rows for n in NORMS if n in r and n != "theta_norm"]
    out["W_max"] = max(norms) if norms else math.nan
    out["W_growth"] = norm_growth(rows)
    return out


def norm_growth(rows: Sequence[Mapping[str, float]]) -> float:
    """Largest relative growth of an adapted norm over the last tenth of the periods.

    ``|W|(P) / |W|(P - m) - 1`` with ``m = max(1, P // 10)`` periods, the larger for W0 and W1
    (theta^ for AIM); 0 for norms that stay zero, NaN with fewer than two periods. A bounded law
    that has settled gives about 0; drift gives a steady positive value.
    """
    if len(rows) < 2:
        return math.nan
    m = max(1, len(rows) // 10)
    first, last = rows[-1 - m], rows[-1]
    growth = 0.0
    for name in NORMS:
        if name in last and first.get(name, 0.0) > 0.0:
            growth = max(growth, last[name] / first[name] - 1.0)
    return growth
