"""Learning curves: how the tracking error evolves period by period.

An adaptive controller that learns makes each period of the (periodic)
reference better than the one before; one that has stopped learning repeats
the same error every period. :func:`period_metrics` cuts a run into the
reference's periods (20 s by default: ``q_d = A sin(w t)`` with
``w = 0.1 pi``) and gives, per period and joint, the RMS and max of ``|e|``
and the RMS of ``|tau|``, with the norms of the adapted quantities (``W0``,
``W1`` of the NN controllers, ``theta^`` of the AIM baseline) at the period's
end. :func:`learning_summary` condenses those rows into the columns of the
gains study (first and last period, their ratio, whether the error fell in
every period).

:func:`learning_curves` (``flexcosim learn``) runs scenarios x controllers for
N periods through the sweep machinery (serially or on dask.distributed) and
writes ``learning.csv``, ``learning.md``, ``learning.json`` and one figure per
scenario.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from . import scenarios as sc
from .jsonio import write_json
from .metrics import DEFAULT_AMPLITUDE, DEFAULT_OMEGA, divergence, reference

#: Period of the reference [s]: 2 pi / w.
PERIOD = 2.0 * math.pi / DEFAULT_OMEGA
#: Periods of ``flexcosim learn`` when none is given (200 s).
DEFAULT_PERIODS = 10
#: Relative tolerance of "no higher than the period before".
MONOTONE_TOLERANCE = 0.01
#: Outputs that measure how far the adaptation has gone, when the controller has them.
NORMS = ("W0_norm", "W1_norm", "theta_norm")
#: Band [Hz] and window [s] of the burst measure: the arm's motor-on-spring mode, 12-16 Hz at
#: the nominal stiffness, that the paper's feedback gains destabilise while the second link
#: is stretched out (docs/studies/bursts.md).
BURST_BAND = (8.0, 20.0)
BURST_WINDOW = 1.0
#: Controllers of ``flexcosim learn`` when none is given: the NN controllers at the paper's and
#: at the tuned settings, and their references.
DEFAULT_CONTROLLERS = ("composite", "rigid", "composite-tuned", "rigid-tuned", "pd", "aim", "aim-true")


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
        The sine reference ``A sin(omega t)`` the errors are taken against.
    qd : ndarray, shape (rows, n), optional
        The reference at the result's times instead (a user's reference).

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
    qd = reference(t, amplitude, omega) if qd is None else np.asarray(qd, dtype=float)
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


# ---------------------------------------------------------------- the command
def learn_samples(scenarios: Sequence[str], controllers: Sequence[str], reference: Optional[str] = None) -> list:
    """One sweep task per scenario x controller (scenario-major), on ``reference`` if given."""
    from .sweep import Sample

    samples = []
    for s in scenarios:
        scenario = sc.scenario(s)
        for c in controllers:
            sc.controller(c)
            samples.append(Sample(len(samples), "learn", c, {"scenario": s}, dict(scenario.plant),
                                  dict(scenario.controller), trajectory=reference))
    return samples


def long_rows(rows: Sequence[Mapping[str, object]]) -> List[Dict[str, object]]:
    """One row per scenario x controller x period, for ``learning.csv``."""
    out = []
    for row in rows:
        for p in row.get("period_rows", []):
            out.append({"scenario": row["scenario"], "controller": row["controller"],
                        "status": row["status"], "diverged_at": row["diverged_at"], **p})
    return out


def _cell(v, fmt="{:.4f}") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def curves_table(rows: Sequence[Mapping[str, object]]) -> str:
    """Markdown: per scenario x controller x period, RMS and max |e|, RMS |tau| per joint and the norms."""
    lines = ["| scenario | controller | period | RMS e1 | max e1 | RMS e2 | max e2 | RMS tau1 | RMS tau2 "
             "| burst tau2 | W0 | W1 | theta |", "|---|---|---:|---|---|---|---|---|---|---|---|---|---|"]
    for p in long_rows(rows):
        lines.append(f"| {p['scenario']} | {p['controller']} | {p['period']} | {_cell(p['rms_e_1'])} "
                     f"| {_cell(p['max_e_1'])} | {_cell(p['rms_e_2'])} | {_cell(p['max_e_2'])} "
                     f"| {_cell(p['rms_tau_1'], '{:.2f}')} | {_cell(p['rms_tau_2'], '{:.2f}')} "
                     f"| {_cell(p.get('burst_2'), '{:.2f}')} | {_cell(p.get('W0_norm'), '{:.2f}')} | {_cell(p.get('W1_norm'), '{:.2f}')} "
                     f"| {_cell(p.get('theta_norm'), '{:.2f}')} |")
    return "\n".join(lines) + "\n"


def _status(row: Mapping[str, object]) -> str:
    if row["status"] == "ok":
        return "ok"
    at = row.get("diverged_at")
    return row["status"] if at is None else f"{row['status']} at t = {at:.1f} s"


def _norms(row: Mapping[str, object]) -> str:
    """The last period's adapted norms of a run: ``|W0| / |W1|`` or ``|theta^|``, ``-`` for none."""
    periods = row.get("period_rows") or []
    if not periods:
        return "-"
    last = periods[-1]
    if "W0_norm" in last:
        return f"{last['W0_norm']:.2f} / {last.get('W1_norm', math.nan):.2f}"
    return _cell(last.get("theta_norm"), "{:.2f}")


def ablation_table(rows: Sequence[Mapping[str, object]]) -> str:
    """Markdown: per scenario x controller, the first and last period's RMS |e|, the last's RMS |tau|.

    With one period, first and last are the same: one column per joint, no
    ratio and no growth (a table of ``P1/P1 = 1.000`` would read as a result).
    """
    periods = max((r["periods"] for r in rows), default=0)
    if periods <= 1:
        lines = ["| scenario | controller | RMS e1, P1 | RMS e2, P1 | RMS tau1, P1 | RMS tau2, P1 "
                 "| burst tau1/tau2, P1 | W0, W1, P1 | status |", "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            done = r["periods"] == periods and periods == 1
            last = (lambda key: r[key] if done else math.nan)
            lines.append(f"| {r['scenario']} | {r['controller']} | {_cell(last('rms_e_first_1'))} "
                         f"| {_cell(last('rms_e_first_2'))} | {_cell(last('rms_tau_last_1'), '{:.2f}')} "
                         f"| {_cell(last('rms_tau_last_2'), '{:.2f}')} "
                         f"| {_cell(last('burst_last_1'), '{:.2f}')} / {_cell(last('burst_last_2'), '{:.2f}')} "
                         f"| {_norms(r) if done else '-'} | {_status(r)} |")
        return "\n".join(lines) + "\n"
    lines = [f"| scenario | controller | RMS e1, P1 | RMS e1, P{periods} | RMS e2, P1 | RMS e2, P{periods} "
             f"| P{periods}/P1 e1 | P{periods}/P1 e2 | RMS tau1, P{periods} | RMS tau2, P{periods} "
             f"| burst tau1/tau2, P{periods} | W0, W1, P{periods} | norm growth, last tenth | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        done = r["periods"] == periods
        last = (lambda key: r[key] if done else math.nan)
        lines.append(f"| {r['scenario']} | {r['controller']} | {_cell(r['rms_e_first_1'])} "
                     f"| {_cell(last('rms_e_last_1'))} | {_cell(r['rms_e_first_2'])} "
                     f"| {_cell(last('rms_e_last_2'))} | {_cell(last('learning_1'), '{:.3f}')} "
                     f"| {_cell(last('learning_2'), '{:.3f}')} | {_cell(last('rms_tau_last_1'), '{:.2f}')} "
                     f"| {_cell(last('rms_tau_last_2'), '{:.2f}')} "
                     f"| {_cell(last('burst_last_1'), '{:.2f}')} / {_cell(last('burst_last_2'), '{:.2f}')} "
                     f"| {_norms(r) if done else '-'} | {_cell(last('W_growth'), '{:+.2%}')} "
                     f"| {_status(r)} |")
    return "\n".join(lines) + "\n"


def plot_curves(rows: Sequence[Mapping[str, object]], path: Path, title: str, period: float = PERIOD) -> Path:
    """Per period: RMS |e| of joints 1 and 2, RMS |tau| and the adapted norms, one colour per controller.

    The bottom panel shows |W0| (solid) and |W1| (dashed) at each period's end (|theta^| for
    AIM, solid), so drift shows as a line that keeps rising.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(4, 1, figsize=(7.5, 10.5), sharex=True)
    for n, row in enumerate(rows):
        periods = row.get("period_rows", [])
        label = row["controller"] if row["status"] == "ok" else f"{row['controller']} ({_status(row)})"
        x = [p["period"] for p in periods]
        color = f"C{n % 10}"
        for i, ax in enumerate(axes[:2], start=1):
            ax.plot(x, [p[f"rms_e_{i}"] for p in periods], "o-", ms=3, lw=1, color=color, label=label)
        axes[2].plot(x, [0.5 * (p["rms_tau_1"] + p["rms_tau_2"]) for p in periods], "o-", ms=3, lw=1,
                     color=color)
        for name, style in (("W0_norm", "o-"), ("W1_norm", "o--"), ("theta_norm", "o-")):
            values = [p[name] for p in periods if name in p]
            if values and max(values) > 0.0:
                # markers: a run of one period is a point, which a bare line does not draw
                axes[3].plot(x[:len(values)], values, style, ms=3, lw=1, color=color)
    for i, ax in enumerate(axes[:2], start=1):
        ax.set_yscale("log")
        ax.set_ylabel(f"RMS |e{i}| per period [rad]")
        ax.grid(alpha=0.3, which="both")
    axes[2].set_ylabel("RMS |tau| per period,\nmean of joints [N.m]")
    axes[2].grid(alpha=0.3)
    axes[3].set_ylabel("|W0| (solid), |W1| (dashed)\nat the period's end")
    axes[3].grid(alpha=0.3)
    axes[3].set_xlabel(f"period of the reference ({period:g} s each)")
    # periods are whole numbers: no 0.96 ... 1.04 ticks around a single period
    axes[3].xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    last = max((p["period"] for row in rows for p in row.get("period_rows", [])), default=1)
    axes[3].set_xlim(0.5, last + 0.5)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def learning_curves(out, fmu_dir, scenarios: Sequence[str] = ("nominal",),
                    controllers: Sequence[str] = DEFAULT_CONTROLLERS, periods: int = DEFAULT_PERIODS,
                    step: float = sc.STEP, workers: Optional[int] = None, scheduler: Optional[str] = None,
                    progress: bool = True, overrides: Optional[Mapping[str, object]] = None,
                    reference: Optional[str] = None) -> Dict[str, object]:
    """Run scenarios x controllers for ``periods`` periods; write tables and figures to ``out``.

    Parameters
    ----------
    out : path-like
        Output folder: ``learning.csv`` (one row per period), ``learning.md``,
        ``ablation.md`` (first against last period), ``learning.json`` and
        ``learning_<scenario>.png``.
    fmu_dir : path-like
        Folder of the built FMUs.
    scenarios, controllers : sequence of str
        Names of :mod:`cosim.experiments.scenarios`.
    periods : int
        Periods of the reference per run (stop time ``periods * 20 s``).
    step : float
        Communication step [s].
    workers, scheduler
        As :func:`cosim.experiments.sweep.run_sweep` (0: serially in this process).
    progress : bool
    overrides : dict, optional
        ``{"plant.K[1]": 300, "ctrl.k": 0.01}``: parameter values applied to every run.
    reference : str, optional
        A user's reference (:func:`~cosim.experiments.references.parse_reference` text) instead
        of the paper's sine; a period is its period (20 s if it has none).

    Returns
    -------
    dict
        ``rows`` (one per run, with ``period_rows``), ``wall_time_s``, ``files``.
    """
    from .sweep import run_sweep, write_table

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    period, where = PERIOD, ""
    if reference is not None:
        from .references import parse_reference

        ref = parse_reference(reference)
        period = ref.period or PERIOD
        where = f" Reference: {ref.describe()}."
    samples = learn_samples(list(scenarios), list(controllers), reference)
    if overrides:
        samples = [s.with_overrides(overrides) for s in samples]
    stop = horizon(periods) * period / PERIOD
    result = run_sweep(samples, fmu_dir, stop, step, workers=workers, scheduler=scheduler,
                       progress=progress)
    rows = result.rows
    files = write_table(long_rows(rows), out, "learning")
    count = f"{periods} period{'s' if periods != 1 else ''}"
    (out / "learning.md").write_text(
        f"Per period of the reference ({period:g} s), {count} at a {step * 1e3:g} ms "
        f"communication step; |e| in rad, |tau| in N.m; W0, W1, theta: norms at the period's end.{where}\n\n"
        + curves_table(rows))
    if periods == 1:
        head = (f"One period ({period:g} s, {step * 1e3:g} ms communication step): nothing to compare it "
                f"with (two or more periods compare the first with the last). RMS |e| in rad, RMS |tau| "
                f"in N.m.")
    else:
        head = (f"First and last of {count} ({period:g} s each, {step * 1e3:g} ms communication "
                f"step); RMS |e| in rad, RMS |tau| in N.m; |W0|, |W1| growth over the last tenth of the "
                f"periods.")
    (out / "ablation.md").write_text(f"{head}{where}\n\n" + ablation_table(rows))
    files += [out / "learning.md", out / "ablation.md"]
    for s in scenarios:
        mine = [r for r in rows if r["scenario"] == s]
        files.append(plot_curves(mine, out / f"learning_{s}.png", f"{s}: learning curves", period))
    files.append(out / "learning.json")
    write_json(files[-1], {"periods": periods, "period": period, "reference": reference, "step": step,
                           "wall_time_s": round(result.wall_time, 3),
                           "workers": result.workers, "files": [p.name for p in files], "runs": rows})
    return {"rows": rows, "wall_time_s": result.wall_time, "files": files}
