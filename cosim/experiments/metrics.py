"""Tracking metrics of docs/model.md, section 6.

Per joint: RMS and max of ``|e|`` over the whole run and over ``t >= 5 s``,
and RMS and peak of ``|tau|``. ``e = q_d - q`` is recomputed from the plant's
link angles and the reference, so every controller is judged the same way.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

# the reference of section 2 of docs/model.md: amplitudes [rad] and frequency [rad/s] of q_d
from controller_fmu.reference import DEFAULT_AMPLITUDE, DEFAULT_OMEGA

#: Start of the "after the transient" window [s].
SETTLED_FROM = 5.0
#: Beyond this |q| [rad] (or on NaN) a run counts as diverged.
DIVERGENCE_BOUND = 100.0


def sine(t: np.ndarray, amplitude: Sequence[float] = DEFAULT_AMPLITUDE, omega: float = DEFAULT_OMEGA,
         offset: Optional[Sequence[float]] = None) -> np.ndarray:
    """The controllers' internal reference ``q_d = offset + A sin(w t)`` at the times ``t``.

    A user's reference is a :class:`~cosim.experiments.references.Reference`
    instead. Without ``offset`` it is the paper's ``A sin(w t)``, with no zero added.

    Returns
    -------
    ndarray, shape (len(t), n)
        ``n = len(amplitude)``.
    """
    qd = np.outer(np.sin(omega * np.asarray(t)), np.asarray(amplitude, dtype=float))
    if offset is not None and any(offset):
        qd = qd + np.asarray(offset, dtype=float)
    return qd


def joint_count(result: np.ndarray, plant: str = "plant") -> int:
    """Number of joints of a result: how many ``<plant>.q[i]`` columns it has."""
    n = 0
    while f"{plant}.q[{n + 1}]" in result.dtype.names:
        n += 1
    return n


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def _max(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if x.size else float("nan")


def tracking_metrics(result: np.ndarray, plant: str = "plant", controller: str = "ctrl",
                     amplitude: Sequence[float] = DEFAULT_AMPLITUDE, omega: float = DEFAULT_OMEGA,
                     settled_from: float = SETTLED_FROM,
                     offset: Optional[Sequence[float]] = None,
                     qd: Optional[np.ndarray] = None) -> Dict[str, object]:
    """Metrics of one closed-loop run.

    Parameters
    ----------
    result : numpy structured array
        ``time`` first, columns ``<plant>.q[i]`` and ``<controller>.tau[i]``.
    plant, controller : str
        Instance names used in the column names.
    amplitude, omega, offset
        The internal reference (:func:`sine`); ``len(amplitude)`` joints.
    qd : ndarray, shape (rows, n), optional
        The reference at the result's times, instead of the sine (a user's reference).

    Returns
    -------
    dict
        ``{"joint1": {...}, ..., "jointn": {...}, "status": ..., "diverged_at": ...}``
        with keys ``rms_e``, ``max_e``, ``rms_e_settled``, ``max_e_settled``,
        ``rms_tau``, ``peak_tau`` per joint.
    """
    t = np.asarray(result["time"], dtype=float)
    qd = sine(t, amplitude, omega, offset) if qd is None else np.asarray(qd, dtype=float)
    status, diverged_at = divergence(result, plant)
    out: Dict[str, object] = {"status": status, "diverged_at": diverged_at,
                              "stop_time": float(t[-1]) if t.size else 0.0}
    ok = np.ones(t.shape, dtype=bool) if diverged_at is None else t < diverged_at
    late = ok & (t >= settled_from)
    for i in range(1, qd.shape[1] + 1):
        e = qd[:, i - 1] - np.asarray(result[f"{plant}.q[{i}]"], dtype=float)
        tau = np.asarray(result[f"{controller}.tau[{i}]"], dtype=float)
        out[f"joint{i}"] = {
            "rms_e": _rms(e[ok]), "max_e": _max(e[ok]),
            "rms_e_settled": _rms(e[late]), "max_e_settled": _max(e[late]),
            "rms_tau": _rms(tau[ok]), "peak_tau": _max(tau[ok]),
        }
    return out


def divergence(result: np.ndarray, plant: str = "plant", bound: float = DIVERGENCE_BOUND):
    """``("ok", None)`` or ``("diverged", time)`` of the first non-finite or out-of-bound angle."""
    t = np.asarray(result["time"], dtype=float)
    bad = np.zeros(t.shape, dtype=bool)
    for i in range(1, joint_count(result, plant) + 1):
        q = np.asarray(result[f"{plant}.q[{i}]"], dtype=float)
        bad |= ~np.isfinite(q) | (np.abs(q) > bound)
    if bad.any():
        return "diverged", float(t[np.argmax(bad)])
    return "ok", None
