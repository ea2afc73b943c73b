"""Learning curves (``flexcosim learn``): scenarios x controllers for N periods of the reference.

An adaptive controller that learns makes each period of the (periodic)
reference better than the one before; one that has stopped learning repeats
the same error every period. :func:`learning_curves` runs scenarios x
controllers for N periods as samples of the task layer
(:func:`cosim.experiments.tasks.run_sweep`, serially or on dask.distributed),
each row with its periods' metrics (:mod:`cosim.experiments.periods`), and
writes ``learning.csv``, ``learning.md``, ``ablation.md``, ``learning.json``
and one figure per scenario.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

from ..fmi.atomic import write_text
from . import lookup
from .jsonio import write_json
from .periods import PERIOD, horizon
from .scenarios import STEP
from .sweepkind import legend_if_any, pyplot, save_figure
from .tables import write_table
from .tasks import LEARNING_CURVES, RECORDED, Recording, Sample, check_outputs, run_sweep

#: Periods of ``flexcosim learn`` when none is given (200 s).
DEFAULT_PERIODS = 10
#: Controllers of ``flexcosim learn`` when none is given: the NN controllers at the paper's and
#: at the tuned settings, and the baselines they are compared with.
DEFAULT_CONTROLLERS = ("composite", "rigid", "composite-tuned", "rigid-tuned", "pd", "aim", "aim-true")


# ---------------------------------------------------------------- the command
def learn_samples(scenarios: Sequence[str], controllers: Sequence[str],
                  reference: Optional[str] = None) -> List[Sample]:
    """One task per scenario x controller (scenario-major), on a user's ``reference`` if given."""
    samples = []
    for s in scenarios:
        plant, ctrl = lookup.scenario(s)
        for c in controllers:
            lookup.controller(c)
            samples.append(Sample(len(samples), "learn", c, {"scenario": s}, plant, ctrl, reference=reference,
                                  learning=LEARNING_CURVES))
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


def ablation_table(rows: Sequence[Mapping[str, object]], periods: Optional[int] = None) -> str:
    """Markdown: per scenario x controller, the first and last period's RMS |e|, the last's RMS |tau|.

    ``periods`` is the number of periods the runs were asked for (default: the
    most any row completed); a run that completed fewer has ``-`` for the last
    period. With one period, first and last are the same: one column per
    joint, no ratio and no growth (a table of ``P1/P1 = 1.000`` would read as a result).
    """
    if periods is None:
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


def plot_curves(rows: Sequence[Mapping[str, object]], path: Path, title: str, period: float = PERIOD,
                periods: Optional[int] = None) -> Path:
    """Per period: RMS |e| of joints 1 and 2, RMS |tau| and the adapted norms, one colour per controller.

    The bottom panel shows |W0| (solid) and |W1| (dashed) at each period's end (|theta^| for
    AIM, solid), so drift shows as a line that keeps rising. A run that diverged shows the
    periods it completed; one that completed none is named in a note on the top panel, with
    the time it diverged. The error panels are logarithmic when they have a positive value.
    The x axis spans the ``periods`` the runs were asked for (default: the most any completed).
    """
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(4, 1, figsize=(7.5, 10.5), sharex=True)
    unplotted = []
    for n, row in enumerate(rows):
        completed = row.get("period_rows", [])
        if not completed:
            unplotted.append(f"{row['controller']}: {_status(row)}, no complete period")
            continue
        label = row["controller"] if row["status"] == "ok" else f"{row['controller']} ({_status(row)})"
        x = [p["period"] for p in completed]
        color = f"C{n % 10}"
        for i, ax in enumerate(axes[:2], start=1):
            ax.plot(x, [p[f"rms_e_{i}"] for p in completed], "o-", ms=3, lw=1, color=color, label=label)
        axes[2].plot(x, [0.5 * (p["rms_tau_1"] + p["rms_tau_2"]) for p in completed], "o-", ms=3, lw=1,
                     color=color)
        for name, style in (("W0_norm", "o-"), ("W1_norm", "o--"), ("theta_norm", "o-")):
            values = [p[name] for p in completed if name in p]
            if values and max(values) > 0.0:
                # markers: a run of one period is a point, which a bare line does not draw
                axes[3].plot(x[:len(values)], values, style, ms=3, lw=1, color=color)
    for i, ax in enumerate(axes[:2], start=1):
        # a log axis without a positive value is an error in matplotlib, not an empty panel
        if any(np.any(np.asarray(line.get_ydata(), dtype=float) > 0.0) for line in ax.get_lines()):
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
    last = periods or max((p["period"] for row in rows for p in row.get("period_rows", [])), default=1)
    axes[3].set_xlim(0.5, last + 0.5)
    legend_if_any(axes[0], fontsize=7, loc="best")
    if unplotted:
        axes[0].text(0.02, 0.97, "\n".join(unplotted), transform=axes[0].transAxes, va="top", fontsize=8,
                     color="C3")
    fig.suptitle(title)
    return save_figure(fig, path)


def learning_curves(out, fmu_dir, scenarios: Sequence[str] = ("nominal",),
                    controllers: Sequence[str] = DEFAULT_CONTROLLERS, periods: int = DEFAULT_PERIODS,
                    step: float = STEP, workers: Optional[int] = None, scheduler: Optional[str] = None,
                    progress: bool = True, overrides: Optional[Mapping[str, object]] = None,
                    reference: Optional[str] = None, output: Optional[Sequence[str]] = None,
                    output_interval: Optional[float] = None, results: Optional[str] = None, runner=None,
                    task_timeout: Optional[float] = None) -> Dict[str, object]:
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
        Where the runs go: :func:`cosim.experiments.execution.run_tasks` (0: serially in this process).
    task_timeout : float, optional
        Seconds [s] a run may take on a worker; a run still going then is stopped and its row
        says ``timed out`` (:func:`cosim.experiments.tasks.run_sweep`; needs workers).
    runner : callable, optional
        With ``workers=0``, what runs the loops it covers (:func:`cosim.experiments.tasks.run_sweep`;
        the study simulator's covers no run that records its time series); the rest go through
        the FMUs.
    progress : bool
    overrides : dict, optional
        ``{"plant.K[1]": 300, "ctrl.k": 0.01}``: parameter values applied to every run.
    reference : str, optional
        A user's reference (:func:`~cosim.experiments.references.parse_reference` text) instead
        of the paper's sine; a period is its period (20 s if it has none).
    output, output_interval, results
        With ``results`` (a file name whose suffix chooses the format,
        :func:`cosim.engine.result.write_result`), each run's time series is also written to
        ``out/SCENARIO-CONTROLLER/results``: the variables ``output`` (default: every output and
        the reference ``qd[i]``), ``output_interval`` seconds apart (default: every step), as
        :func:`cosim.experiments.runs.run_scenario` writes them. The tables come from every step
        whatever is recorded. The series travel back from the workers with the rows; each file is
        written as its run arrives.

    Returns
    -------
    dict
        ``rows`` (one per run, with ``period_rows``), ``wall_time_s``, ``files``.

    Raises
    ------
    cosim.experiments.runs.RunSpecError
        An ``output`` that is no variable of a loop, an interval that is no multiple of ``step``,
        a ``results`` name of an unknown format; before any run.
    KeyboardInterrupt
        SIGINT or SIGTERM (:class:`cosim.engine.CosimulationInterrupted` from a run in this
        process): ``learning.json`` holds the runs that finished, with ``"status": "interrupted"``
        (and their time series files, with ``results``); ``where`` is set to ``out``.
    """
    from ..engine.master import interval_steps
    from ..engine.result import check_result_name, write_result
    from .runs import RunSpecError

    out = Path(out)
    period, where = PERIOD, ""
    if reference is not None:
        from .references import parse_reference

        parsed = parse_reference(reference)
        period = parsed.period or PERIOD
        where = f" Reference: {parsed.describe()}."
    samples = learn_samples(list(scenarios), list(controllers), reference)
    if overrides:
        samples = [s.with_overrides(overrides) for s in samples]
    write = None
    finished: List[Dict[str, object]] = []
    if results is not None:
        try:
            check_result_name(results)
            every = 1 if output_interval is None else interval_steps(output_interval, step)
        except ValueError as exc:
            raise RunSpecError(str(exc)) from None
        recording = Recording(None if output is None else tuple(output), every)
        samples = [dataclasses.replace(s, recording=recording) for s in samples]
        check_outputs(samples, fmu_dir)

        def write(row):
            # as each run arrives, so the client never holds every series at once
            series = row.pop(RECORDED, None)
            if series is not None:
                folder = out / f"{row['scenario']}-{row['controller']}"
                folder.mkdir(parents=True, exist_ok=True)
                write_result(series, folder / results)
    out.mkdir(parents=True, exist_ok=True)
    stop = horizon(periods) * period / PERIOD

    def arrived(row):
        if write is not None:
            write(row)
        finished.append(row)
    try:
        result = run_sweep(samples, fmu_dir, stop, step, workers=workers, scheduler=scheduler,
                           progress=progress, callback=arrived, runner=runner, task_timeout=task_timeout)
    except KeyboardInterrupt as exc:
        # the runs that finished are kept; the tables need every run, so they wait for a new one
        write_json(out / "learning.json", {"status": "interrupted", "periods": periods, "period": period,
                                           "reference": reference, "step": step, "finished": len(finished),
                                           "of": len(samples), "runs": finished})
        exc.where = out
        raise
    rows = result.rows
    files = write_table(long_rows(rows), out, "learning")
    count = f"{periods} period{'s' if periods != 1 else ''}"
    write_text(
        out / "learning.md", f"Per period of the reference ({period:g} s), {count} at a {step * 1e3:g} ms "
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
    write_text(out / "ablation.md", f"{head}{where}\n\n" + ablation_table(rows, periods))
    files += [out / "learning.md", out / "ablation.md"]
    for s in scenarios:
        mine = [r for r in rows if r["scenario"] == s]
        files.append(plot_curves(mine, out / f"learning_{s}.png", f"{s}: learning curves", period, periods))
    files.append(out / "learning.json")
    write_json(files[-1], {"periods": periods, "period": period, "reference": reference, "step": step,
                           "wall_time_s": round(result.wall_time, 3),
                           "workers": result.workers, "files": [p.name for p in files], "runs": rows})
    return {"rows": rows, "wall_time_s": result.wall_time, "files": files}
