"""The paper's experiments through our master and FMUs: runs, metrics, tables, figures.

``run_scenario`` is one closed loop (``flexcosim run``); ``report`` runs every
scenario x controller (``flexcosim report``) and writes a Markdown table and
comparison figures. A run always co-simulates every output at every
communication point (its metrics come from those); what it writes is the
user's choice of variables and interval (:meth:`Run.recorded`), with the
reference it tracked as the columns ``qd[i]``. A run that diverges is
reported with its time and cause, never raised. Every function takes the arm (:class:`~cosim.experiments.arms.Arm`,
default the paper's two-link arm) and works for any number of joints.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence

import numpy as np

from ..fmi.atomic import write_text
from . import scenarios as sc
from .arms import Arm, arm as _arm
from .jsonio import write_json
from .metrics import DIVERGENCE_BOUND, joint_count, sine, tracking_metrics
from .sweepkind import save_figure

PLANT, CTRL = "plant", "ctrl"


class RunSpecError(ValueError):
    """An output, input or result file that does not fit the loop; raised before anything runs."""


def reference_names(n: int) -> List[str]:
    """The columns of the reference ``q_d`` in a run's results: ``qd[1] .. qd[n]``.

    The name of the controller's reference inputs and of a reference CSV's columns; they carry no
    instance name because the run, not an FMU, supplies them.
    """
    return [f"qd[{i}]" for i in range(1, n + 1)]


def loop_connections(n: int = 2) -> List[tuple]:
    """The closed loop of docs/model.md, section 5, for ``n`` joints."""
    joints = range(1, n + 1)
    conns = [(PLANT, f"{v}[{i}]", CTRL, f"{v}[{i}]") for v in ("q", "dq", "qf", "dqf") for i in joints]
    conns += [(CTRL, f"tau[{i}]", PLANT, f"tau[{i}]") for i in joints]
    return conns


def loop_parameters(scenario: str, controller: str, arm: Optional[Arm] = None) -> Dict[str, object]:
    """``{"instance.variable": value}`` of one scenario x controller (on ``arm``, default the paper's)."""
    plant, ctrl = (arm or _arm()).parameters(scenario, controller)
    return {**{f"{PLANT}.{k}": v for k, v in plant.items()}, **{f"{CTRL}.{k}": v for k, v in ctrl.items()}}


def loop_system(scenario: str, controller: str, fmu_dir: Path,
                overrides: Optional[Mapping[str, object]] = None, arm: Optional[Arm] = None):
    """The :class:`~cosim.engine.System` of one scenario x controller.

    ``overrides`` (``{"plant.K[1]": 300.0, "ctrl.k": 0.01}``) are applied on
    top of the scenario's and the controller preset's parameters; ``arm``
    (default the paper's) says which arm the FMUs in ``fmu_dir`` are for.
    """
    from ..engine import System

    arm = arm or _arm()
    components = {instance: Path(fmu_dir) / f"{model}.fmu"
                  for instance, model in zip((PLANT, CTRL), arm.models(controller))}
    for path in components.values():
        if not path.exists():
            raise FileNotFoundError(f"{path} not found: run `flexcosim build --out {fmu_dir}` first")
    return System(components=components, connections=loop_connections(arm.n),
                  parameters={**loop_parameters(scenario, controller, arm), **(overrides or {})})


def write_loop_ssp(path: Path, scenario: str = "nominal", controller: str = "composite",
                   fmu_dir: Path = Path("build/fmus"), stop_time: float = sc.STOP_TIME,
                   step: float = sc.STEP, overrides: Optional[Mapping[str, object]] = None,
                   arm: Optional[Arm] = None, array_elements: bool = False) -> Path:
    """The closed loop of one scenario x controller as an SSP 1.0 archive (FMUs built if missing).

    ``overrides`` and ``arm`` as in :func:`loop_system`; the archive's
    ParameterSet carries them with the scenario's values. The folder of
    ``path`` is created. FMI 3.0 FMUs need scalar ports, unless
    ``array_elements`` (:func:`cosim.engine.ssp.write_ssp`).
    """
    from ..engine.ssp import write_ssp

    arm = arm or _arm()
    if not all((Path(fmu_dir) / f"{m}.fmu").exists() for m in arm.models(controller)):
        arm.build(fmu_dir)
    system = loop_system(scenario, controller, fmu_dir, overrides, arm)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_ssp(path, system.components, system.connections, system.parameters,
                     name=f"{scenario}_{controller}", stop_time=stop_time, step_size=step,
                     array_elements=array_elements)


def reference_parameters(reference, n: int) -> Dict[str, object]:
    """Parameters of a run on an external reference: the controller's switch, the arm at ``q_d(0)``.

    The plant starts at rest with its springs relaxed (``qf0 = q0 = q_d(0)``), as the paper's arm
    does at ``q_d(0) = 0``; a reference that starts moving still gives an initial rate error.
    """
    if reference.n != n:
        raise ValueError(f"the reference has {reference.n} joints, the arm {n}")
    q0 = reference.evaluate(0.0)[0]
    out: Dict[str, object] = {f"{CTRL}.external_reference": True}
    for i, v in enumerate(q0, start=1):
        out[f"{PLANT}.q0[{i}]"] = v
        out[f"{PLANT}.qf0[{i}]"] = v
    return out


def reference_table(reference, stop_time: float, step: float, t0: float = 0.0) -> np.ndarray:
    """The master's input table of ``reference`` at the communication points of a run."""
    n = int(round((stop_time - t0) / step))
    if reference.end_time() < stop_time - 1e-9 * max(1.0, stop_time):
        raise ValueError(f"the reference ends at t = {reference.end_time():g} s, the run needs {stop_time:g} s")
    times = t0 + step * np.arange(n + 1)
    times[-1] = stop_time
    return reference.input_table(times, CTRL)


@dataclass
class Run:
    """Outcome of one closed-loop run.

    Attributes
    ----------
    scenario, controller : str
        What ran.
    result : numpy structured array
        ``time`` and the loop's outputs, one row per communication point.
    metrics : dict
        :func:`~cosim.experiments.metrics.tracking_metrics` and what identifies the run.
    wall_time : float
        Seconds the co-simulation took.
    error : str or None
        Why the run stopped early, if it did.
    arm : Arm or None
        The arm it ran on (None: the paper's).
    reference : Reference or None
        A user's reference it tracked, or None for the controllers' internal sine.
    qd : ndarray of shape (rows, n) or None
        The reference ``q_d`` at the rows of ``result``.
    output : list of str or None
        The columns :meth:`recorded` keeps (None: every one).
    record_every : int
        Communication steps between the rows :meth:`recorded` keeps.
    n_steps : int
        Communication steps of the whole horizon.
    """

    scenario: str
    controller: str
    result: np.ndarray
    metrics: Dict[str, object]
    wall_time: float
    error: Optional[str] = None
    arm: Optional[Arm] = None
    reference: object = None
    qd: Optional[np.ndarray] = None
    output: Optional[Sequence[str]] = None
    record_every: int = 1
    n_steps: int = 0

    def recorded(self) -> np.ndarray:
        """What the run's results file holds: the chosen columns at the chosen interval.

        Returns
        -------
        numpy structured array
            ``time``, then ``output`` in its order (default: every column of ``result`` and
            ``qd[1] .. qd[n]``), at every ``record_every``-th communication point and the last.
        """
        return recorded_table(self.result, self.qd, self.output, self.record_every, self.n_steps)


def recorded_table(result: np.ndarray, qd: Optional[np.ndarray], output: Optional[Sequence[str]] = None,
                   every: int = 1, n_steps: int = 0) -> np.ndarray:
    """The chosen columns of a run at the chosen interval, the reference as ``qd[i]``.

    Parameters
    ----------
    result : numpy structured array
        ``time`` and the recorded variables, one row per communication point ``0 .. n_steps``.
    qd : ndarray of shape (rows, n), or None
        The reference at ``result["time"]`` (None: no ``qd[i]`` columns).
    output : list of str or None
        The columns to keep, in order (None: every column of ``result``, then ``qd[1] .. qd[n]``).
    every, n_steps : int
        Keep every ``every``-th communication point and the last (:func:`~cosim.engine.result.every_kth`).

    Returns
    -------
    numpy structured array
        ``time``, then the columns.
    """
    from ..engine.result import every_kth

    qd_names = reference_names(qd.shape[1]) if qd is not None else []
    names = list(output) if output is not None else list(result.dtype.names[1:]) + qd_names
    table = np.empty(len(result), dtype=[("time", np.float64)] + [
        (name, np.float64 if name in qd_names else result.dtype[name]) for name in names])
    table["time"] = result["time"]
    for name in names:
        table[name] = qd[:, qd_names.index(name)] if name in qd_names else result[name]
    return every_kth(table, every, n_steps) if every > 1 else table


def run_scenario(scenario: str, controller: str = "composite", fmu_dir: Path = Path("build/fmus"),
                 stop_time: float = sc.STOP_TIME, step: float = sc.STEP, master: str = "gauss-seidel",
                 out: Optional[Path] = None, progress: Optional[bool] = None,
                 overrides: Optional[Mapping[str, object]] = None, arm: Optional[Arm] = None,
                 reference=None, output: Optional[Sequence[str]] = None,
                 output_interval: Optional[float] = None, input=None,
                 results: str = "results.csv") -> Run:
    """Co-simulate one scenario x controller with our master.

    ``overrides`` and ``arm`` as in :func:`loop_system`; ``metrics["overrides"]`` records them.
    ``reference`` (a :class:`~cosim.experiments.references.Reference`) replaces the controller's
    internal sine: the master feeds it to the external inputs ``qd, dqd, ddqd`` at every
    communication point, and the arm starts at rest at ``q_d(0)`` (:func:`reference_parameters`).

    What the results file of ``out`` holds (:meth:`Run.recorded`): ``output``, names as the master
    knows them (``plant.q[1]``, ``ctrl.theta_norm``, any variable of the FMUs) and
    ``qd[i]`` (:func:`reference_names`), default every output and ``qd[i]``; ``output_interval``
    seconds apart, a whole multiple of ``step`` (default: every step). ``results`` is the file's
    name in ``out``; its suffix chooses the format (:func:`cosim.engine.result.write_result`).
    The metrics come from every step whatever is recorded.

    ``input``: a table of signals (or a sequence of tables) for unconnected inputs, such as
    ``plant.tau_load[1]``, in fmpy's ``input=`` convention (:func:`cosim.engine.read_input_csv`):
    linear between rows, and each table must cover ``[0, stop_time]``.

    A failing or diverging run returns its partial result, with ``metrics["status"]``
    set to ``"diverged"`` and ``metrics["diverged_at"]``/``cause`` explaining it.

    A run stopped by SIGINT or SIGTERM is no divergence: what it co-simulated is written to ``out``
    as a whole run's would be, with ``metrics["status"] = "interrupted"``,
    ``metrics["interrupted_at"]`` the time of the last row and ``metrics["signal"]`` its name, and
    the :class:`~cosim.engine.CosimulationInterrupted` is raised again, its ``where`` set to ``out``.

    Raises
    ------
    cosim.engine.CosimulationInterrupted
        SIGINT or SIGTERM while the run stepped (after ``out`` was written, see above).
    RunSpecError
        An unknown output (with the close names), an interval that is no multiple of ``step``, an
        input table that does not fit the loop, a result file name of an unknown format; before
        anything runs.
    """
    from ..engine import CosimulationError, CosimulationInterrupted, Master, UnknownVariableError
    from ..engine.interrupt import signal_name
    from ..engine.master import interval_steps, step_count
    from ..engine.result import check_result_name

    arm = arm or _arm()
    overrides = dict(overrides or {})
    tables = [] if input is None else [input] if isinstance(input, np.ndarray) else list(input)
    if reference is not None:
        overrides.update(reference_parameters(reference, arm.n))
        tables.insert(0, reference_table(reference, stop_time, step))
    try:
        check_result_name(results)
        every = 1 if output_interval is None else interval_steps(output_interval, step)
    except ValueError as exc:
        raise RunSpecError(str(exc)) from None
    system = loop_system(scenario, controller, fmu_dir, overrides, arm)
    started = time.perf_counter()
    error = interrupted = None
    with Master(system) as engine:
        extra = extra_outputs(engine, output, arm.n)
        try:
            result = engine.run(stop_time, step, algorithm=master, progress=progress,
                                outputs=engine.default_outputs() + extra if extra else None,
                                bounds={f"{PLANT}.q[{i}]": DIVERGENCE_BOUND for i in range(1, arm.n + 1)},
                                input=tables or None)
        except CosimulationError as exc:
            result, error = exc.result, str(exc)
        except CosimulationInterrupted as exc:
            result, interrupted = exc.result, exc
            if out is not None:
                exc.where = Path(out)
            if result is None or len(result) == 0:
                raise
        except (ValueError, UnknownVariableError) as exc:
            # the master checks its arguments before any FMU is initialized
            raise RunSpecError(str(exc)) from None
    wall = time.perf_counter() - started
    if result is None or len(result) == 0:
        raise RuntimeError(f"{scenario}/{controller}: no result: {error}")
    if reference is not None:
        qd = reference.sample(np.asarray(result["time"]))[0]
        metrics = tracking_metrics(result, PLANT, CTRL, qd=qd)
        metrics["reference"] = reference.describe()
    else:
        # the sine the controller FMU runs, with the values this loop gave it
        ctrl = {k[len(CTRL) + 1:]: v for k, v in system.parameters.items() if k.startswith(f"{CTRL}.")}
        metrics = tracking_metrics(result, PLANT, CTRL, **arm.sine(ctrl))
        qd = sine(np.asarray(result["time"], dtype=float), **arm.sine(ctrl))
    metrics.update(arm.labels())
    if error is not None:
        metrics["status"] = "diverged"
        metrics["diverged_at"] = float(result["time"][-1])
        metrics["cause"] = error.splitlines()[0][:300]
    if interrupted is not None:
        # the rows so far are as good as a whole run's, there are just fewer of them
        metrics["status"] = "interrupted"
        metrics["interrupted_at"] = float(result["time"][-1])
        metrics["signal"] = signal_name(interrupted.signum)
    metrics.update(scenario=scenario, controller=controller, master=master, step=step,
                   wall_time_s=round(wall, 3))
    if overrides:
        metrics["overrides"] = dict(overrides)
    run = Run(scenario, controller, result, metrics, wall, error, arm, reference, qd,
              None if output is None else list(output), every, step_count(0.0, stop_time, step))
    if out is not None:
        # no figures when stopped: the command is to end within a second or two
        write_run(run, Path(out), results, figures=interrupted is None)
    if interrupted is not None:
        interrupted.run = run
        raise interrupted
    return run


def extra_outputs(engine, output: Optional[Sequence[str]], n: int) -> List[str]:
    """The names of ``output`` the master does not record by default, each checked to exist.

    Raises
    ------
    RunSpecError
        A name that is no numeric variable of the loop's FMUs nor ``qd[i]``, with the close names.
    """
    import difflib

    from ..engine.system import _GROUP_OF_TYPE

    if output is None:
        return []
    default = engine.default_outputs()
    known = {f"{name}.{var}" for name, inst in engine.instances.items()
             for var, v in inst.variables.items() if v.type in _GROUP_OF_TYPE}
    for name in output:
        if name not in known and name not in reference_names(n):
            candidates = list(dict.fromkeys(default + reference_names(n) + sorted(known)))
            close = difflib.get_close_matches(name, candidates, n=3)
            raise RunSpecError(f"output {name!r}: no such variable in the loop"
                               + (f" (close: {', '.join(close)})" if close else ""))
    if len(set(output)) != len(output):
        raise RunSpecError(f"an output is named twice in {', '.join(output)}")
    return [name for name in output if name not in default and name not in reference_names(n)]


def write_run(run: Run, out: Path, results: str = "results.csv", figures: bool = True) -> None:
    """The results file (``results``: its name, whose suffix chooses the format), ``metrics.json``
    and, with ``figures``, the figures of one run."""
    from ..engine.result import write_result

    out.mkdir(parents=True, exist_ok=True)
    write_result(run.recorded(), out / results)
    write_json(out / "metrics.json", run.metrics)
    if not figures:
        return
    plot_runs([run], out / "tracking_error.png", f"{run.scenario}: tracking error q - q_d")
    plot_torques([run], out / "torque.png", f"{run.scenario}: motor torque")


# -------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_per_joint(runs: Sequence[Run], path: Path, title: str, signal, ylabel: str) -> None:
    """One panel per joint, one line per run; ``signal(run, i)`` gives the y values."""
    plt = _plt()
    n = joint_count(runs[0].result, PLANT)
    fig, axes = plt.subplots(n, 1, figsize=(8, 5.5 if n <= 2 else 1.6 * n + 1.0), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for run in runs:
        diverged = run.metrics.get("diverged_at")
        label = run.controller if diverged is None else f"{run.controller} (diverged at {diverged:.1f} s)"
        for i, ax in enumerate(axes, start=1):
            line, = ax.plot(run.result["time"], signal(run, i), lw=0.9, label=label)
            if diverged is not None:
                ax.axvline(diverged, color=line.get_color(), ls="--", lw=0.8)
    bounded = [run for run in runs if run.metrics.get("diverged_at") is None]
    for i, ax in enumerate(axes, start=1):
        ax.set_ylabel(ylabel.format(i=i))
        ax.grid(alpha=0.3)
        if bounded and len(bounded) < len(runs):
            # a diverged run would flatten the others to a line: scale to the bounded ones
            top = max(float(np.max(np.abs(signal(run, i)))) for run in bounded)
            ax.set_ylim(-1.2 * top, 1.2 * top)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    save_figure(fig, path)


def plot_runs(runs: Sequence[Run], path: Path, title: str) -> None:
    """Tracking error ``q_i - q_di`` per joint (the paper's Figs. 2, 4-6), one line per run."""
    def error(run, i):
        arm = run.arm or _arm()
        if run.qd is not None:
            qd = run.qd
        elif run.reference is not None:
            qd = run.reference.sample(np.asarray(run.result["time"], dtype=float))[0]
        else:
            qd = sine(run.result["time"], **arm.sine({}))
        return run.result[f"{PLANT}.q[{i}]"] - qd[:, i - 1]

    _plot_per_joint(runs, path, title, error, "q{i} - q{i}d [rad]")


def plot_torques(runs: Sequence[Run], path: Path, title: str) -> None:
    """Motor torque per joint, one line per run."""
    _plot_per_joint(runs, path, title, lambda run, i: run.result[f"{CTRL}.tau[{i}]"], "tau{i} [N.m]")


# --------------------------------------------------------------------- tables
def _cell(x: float, fmt: str = "{:.4f}") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


def markdown_table(runs: Iterable[Run]) -> str:
    """One row per run: RMS/max |e| over t >= 5 s per joint, peak |tau| per joint, status."""
    runs = list(runs)
    n = max((sum(1 for k in r.metrics if k.startswith("joint")) for r in runs), default=2)
    joints = range(1, n + 1)
    head = ([f"RMS e{i} | max e{i}" for i in joints] + [f"peak tau{i}" for i in joints])
    lines = ["| scenario | controller | " + " | ".join(head) + " | status |",
             "|---|---|" + "---|" * (3 * n) + "---|"]
    for run in runs:
        m = run.metrics
        at = m["diverged_at"] if m["diverged_at"] is not None else m.get("interrupted_at")
        status = m["status"] if at is None else f"{m['status']} at t = {at:.3f} s"
        cells = [f"{_cell(m[f'joint{i}']['rms_e_settled'])} | {_cell(m[f'joint{i}']['max_e_settled'])}"
                 for i in joints]
        cells += [_cell(m[f"joint{i}"]["peak_tau"], "{:.1f}") for i in joints]
        lines.append(f"| {run.scenario} | {run.controller} | " + " | ".join(cells) + f" | {status} |")
    return "\n".join(lines) + "\n"


def report(out: Path, fmu_dir: Path = Path("build/fmus"), scenarios: Optional[Sequence[str]] = None,
           controllers: Optional[Sequence[str]] = None, stop_time: float = sc.STOP_TIME,
           step: float = sc.STEP, master: str = "gauss-seidel",
           overrides: Optional[Mapping[str, object]] = None, progress: bool = True,
           arm: Optional[Arm] = None, output: Optional[Sequence[str]] = None,
           output_interval: Optional[float] = None, results: Optional[str] = None, input=None) -> List[Run]:
    """Every scenario x controller: ``report.md``, ``metrics.json`` and comparison figures per scenario.

    ``overrides`` (as in :func:`loop_system`) apply to every run; ``report.md``
    states them under its header. ``arm``: the arm (default the paper's).
    ``results``: also write each run's results file of that name into ``out/SCENARIO-CONTROLLER/``,
    with ``output`` and ``output_interval`` as in :func:`run_scenario` (default: no results files).
    ``input``: tables of signals fed to every run, as in :func:`run_scenario`; ``report.md`` names
    the inputs they drive.

    Raises
    ------
    KeyboardInterrupt
        SIGINT or SIGTERM (:class:`cosim.engine.CosimulationInterrupted` while a run steps): no
        further run starts; ``report.md`` and ``metrics.json`` hold the runs so far, a run stopped
        while it stepped last with the status ``interrupted``; ``where`` is set to ``out``.
    """
    from tqdm import tqdm

    from ..engine.interrupt import signal_name, signal_of
    from ..engine.result import write_result

    arm = arm or _arm()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenarios = list(scenarios or arm.scenarios())
    controllers = list(controllers or arm.controllers())
    runs: List[Run] = []
    pairs = [(s, c) for s in scenarios for c in controllers]

    def keep(run: Run) -> None:
        if results is not None:
            (out / f"{run.scenario}-{run.controller}").mkdir(exist_ok=True)
            write_result(run.recorded(), out / f"{run.scenario}-{run.controller}" / results)
        runs.append(run)
    try:
        for s, c in tqdm(pairs, desc="report", unit="run", disable=not progress):
            keep(run_scenario(s, c, fmu_dir, stop_time, step, master, progress=False, overrides=overrides,
                              arm=arm, output=output, output_interval=output_interval,
                              results=results or "results.csv", input=input))
    except KeyboardInterrupt as exc:
        # the runs so far, the stopped one last (its status says so), and no further run
        finished = len(runs)
        if getattr(exc, "run", None) is not None:
            keep(exc.run)
        if runs:
            (out / "report.md").write_text(f"Interrupted by {signal_name(signal_of(exc))} after {finished} of "
                                           f"{len(pairs)} runs.\n\n" + markdown_table(runs))
        write_json(out / "metrics.json", [r.metrics for r in runs])
        exc.where = out
        raise
    for s in scenarios:
        mine = [r for r in runs if r.scenario == s]
        where = f" ({arm.figure(s)})" if arm.figure(s) else ""
        plot_runs(mine, out / f"{s}_tracking_error.png", f"{arm.tag + ': ' if arm.tag else ''}"
                                                         f"{s}{where}: q - q_d")
        plot_torques(mine, out / f"{s}_torque.png", f"{s}: motor torque")
    table = markdown_table(runs)
    header = (f"Metrics of {stop_time:g} s runs at a {step * 1e3:g} ms communication step ({master}): RMS and "
              f"max of |e| over t >= 5 s [rad], peak |tau| over the whole run [N.m].\n\n")
    if overrides:
        header += ("Set on top of the scenarios' and controllers' values: "
                   + ", ".join(f"`{name} = {value}`" for name, value in overrides.items()) + ".\n\n")
    if input is not None:
        tables = [input] if isinstance(input, np.ndarray) else list(input)
        header += ("Inputs fed from tables: " + ", ".join(f"`{name}`" for table in tables
                                                           for name in table.dtype.names[1:]) + ".\n\n")
    write_text(out / "report.md", header + table)
    write_json(out / "metrics.json", [r.metrics for r in runs])
    return runs
