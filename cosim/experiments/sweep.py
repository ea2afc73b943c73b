"""Parameter sweeps of the closed loop (``flexcosim sweep KIND``), serially or on dask.distributed.

A sweep is a list of :class:`~cosim.experiments.tasks.Sample` (a controller
and plant parameter values), each co-simulated through our master and our
FMUs by :func:`~cosim.experiments.tasks.run_sample`. Four kinds, one module each:

``robustness`` (:mod:`cosim.experiments.robustness`)
    Monte Carlo over the link lengths and masses, each uniform within
    +-20 % of its nominal value (docs/model.md, section 1.4), seeded.
``stiffness`` (:mod:`cosim.experiments.stiffness`)
    Joint stiffness K (both joints) log-spaced from 10 to 1000 N.m/rad,
    optionally crossed with a grid of motor inertias J, for each controller:
    a stability map of where tracking stays bounded.
``gains`` (:mod:`cosim.experiments.gains`)
    The composite controller's open settings (k, Gamma0, Gamma1, hidden
    sizes, V's range and seed, Ku, Kf, or any grid of settings) over several
    plants, for whole periods of the reference, scored against PD.
``payload`` (:mod:`cosim.experiments.payload`)
    A robot's payload mass and joint stiffness.

:func:`sweep` runs any kind the same way: the kind's samples, the overrides
and a user's reference applied to each, the rows kept in the journal
``rows.jsonl`` as they arrive (and resumed from it), the table, the kind's
figures and ``summary.json``.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Dict, Mapping, Optional, Type

from . import payload, robustness, stiffness
from .execution import LOST_STATUSES, Outcome
from .gains import GainsSweep
from .journal import Journal
from .jsonio import write_json
from .metrics import DIVERGENCE_BOUND
from .payload import PayloadSweep
from .robustness import RobustnessSweep
from .scenarios import STEP
from .stiffness import StiffnessSweep
from .sweepkind import SweepKind, refused_set
from .tables import same_rows, write_table
from .tasks import run_sweep, sample_key

#: The sweep kinds by name, in the command line's order.
SWEEP_KINDS: Dict[str, Type[SweepKind]] = {k.name: k for k in (RobustnessSweep, StiffnessSweep, GainsSweep,
                                                                 PayloadSweep)}
KINDS = tuple(SWEEP_KINDS)
#: The options of the kinds that :func:`sweep` passes on (each kind takes its own).
KIND_OPTIONS = ("samples", "seed", "controllers", "inertias", "k_range", "grid", "plants", "select", "base",
                "periods", "arm", "payloads", "k_scales")
#: Controllers swept when none is given, by kind (the gains study varies ``--base`` instead).
DEFAULT_CONTROLLERS = {"robustness": robustness.DEFAULT_CONTROLLERS, "stiffness": stiffness.DEFAULT_CONTROLLERS,
                       "payload": payload.DEFAULT_CONTROLLERS}


def sweep_kind(kind: str, **options) -> SweepKind:
    """The sweep kind ``kind`` built from :func:`sweep`'s kind ``options`` (:data:`KIND_OPTIONS`).

    Raises
    ------
    ValueError
        For an unknown kind, or options the kind refuses.
    TypeError
        For an option of no kind.
    """
    try:
        chosen = SWEEP_KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown sweep kind {kind!r}; choose from {', '.join(KINDS)}") from None
    unknown = sorted(set(options) - set(KIND_OPTIONS))
    if unknown:
        raise TypeError(f"sweep() got unknown options {unknown}")
    return chosen.from_options(**options)


def sweep(kind: str, out, fmu_dir, *, stop_time: Optional[float] = None, step: float = STEP,
          workers: Optional[int] = None, scheduler: Optional[str] = None, speedup: bool = False,
          progress: bool = True, overrides: Optional[Mapping[str, object]] = None, resume: bool = False,
          reference: Optional[str] = None, task_timeout: Optional[float] = None, runner=None,
          **options) -> Dict[str, object]:
    """A whole sweep: samples, runs, table, figures and ``summary.json`` in ``out``.

    Parameters
    ----------
    kind : {"robustness", "stiffness", "gains", "payload"}
    out : path-like
        Output folder.
    fmu_dir : path-like
        Folder of the built FMUs.
    stop_time : float, optional
        Horizon [s] (default 40 s; ``gains`` runs ``periods`` periods instead).
    step : float
        Communication step [s].
    workers, scheduler
        Where the runs go (:func:`cosim.experiments.execution.run_tasks`).
    speedup : bool, default False
        First run the same sweep on one worker, then on ``workers`` (which
        must be > 1), record both wall times and check the tables agree.
    progress : bool
    overrides : dict, optional
        ``{"plant.K[1]": 300, "ctrl.k": 0.01}`` applied to every sample; one
        the kind varies (:meth:`SweepKind.varied
        <cosim.experiments.sweepkind.SweepKind.varied>`) is a ValueError.
    resume : bool, default False
        Keep the rows of an earlier, interrupted run of the same sweep in
        ``out`` (its ``rows.jsonl``) and run only the samples it lacks. A row
        is kept only if it is of the same sample (id, kind, controller and
        values); rows of samples not in this sweep are dropped, so a resumed
        sweep with fewer ``samples`` is the first configurations of the
        larger one. The journal survives a stop at any byte
        (:mod:`cosim.experiments.journal`), and a resumed sweep's table is
        the uninterrupted one's, byte for byte.
    task_timeout : float, optional
        Seconds a run may take on a worker (:func:`cosim.experiments.execution.run_tasks`).
    reference : str, optional
        A user's reference for every run (:attr:`Sample.reference
        <cosim.experiments.tasks.Sample>`); the gains study's periods are then
        that reference's (20 s if it has none).
    runner : callable, optional
        For the gains study with ``workers=0``: what runs the samples it covers
        (:func:`cosim.experiments.tasks.run_sweep`). The other kinds run through the FMUs.
    **options
        The kind's own (:data:`KIND_OPTIONS`): ``samples``, ``seed``,
        ``controllers`` (:class:`~cosim.experiments.robustness.RobustnessSweep`);
        ``samples``, ``controllers``, ``inertias``, ``k_range``
        (:class:`~cosim.experiments.stiffness.StiffnessSweep`); ``samples``,
        ``seed``, ``grid``, ``plants``, ``select``, ``base``, ``periods``
        (:class:`~cosim.experiments.gains.GainsSweep`); ``payloads``,
        ``k_scales``, ``controllers`` (:class:`~cosim.experiments.payload.PayloadSweep`).
        Every kind takes ``arm`` (an :class:`~cosim.experiments.arms.Arm`,
        None for the paper's; the payload sweep needs a robot) and refuses one
        it does not vary (:attr:`Arm.SWEEPS <cosim.experiments.arms.Arm>`).
        The gains study's ``plants``, ``select``, ``grid`` and ``periods``,
        and ``inertias`` outside the stiffness sweep, are refused by the
        other kinds (as are ``controllers`` by the gains study); the rest of
        another kind's options (which the command line always passes, such as
        ``seed``, ``k_range`` and ``base``) are ignored. An unknown name is a
        TypeError.

    Returns
    -------
    dict
        The summary (also written to ``summary.json``, last: it is there only when the files
        beside it are of one finished sweep).

    Raises
    ------
    OSError
        Naming the file that could not be written (a full disk, a read-only folder); each file is
        whole or absent (:func:`cosim.fmi.atomic.replaced`), and the journal holds whole rows.
    """
    study = sweep_kind(kind, **options)
    if overrides:
        clash = refused_set(study, [(name, f"{name}={value}") for name, value in overrides.items()])
        if clash:
            raise ValueError(clash)
    stop_time = study.stop_time(stop_time)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = study.samples()
    if overrides:
        todo = study.overridden(todo, overrides)
    if reference is not None:
        from .references import parse_reference

        parsed = parse_reference(reference, todo[0].joints if todo else 2)
        stop_time = study.referenced_stop_time(stop_time, parsed)
        if parsed.end_time() < stop_time:
            raise ValueError(f"the reference ends at t = {parsed.end_time():g} s, the runs need {stop_time:g} s")
        todo = [dataclasses.replace(s, reference=reference) for s in todo]
    speed = []
    if speedup:
        if scheduler is not None or workers == 0 or workers == 1:
            raise ValueError("the speed-up comparison needs a local cluster of 2 or more workers")
        # other load on the machine skews the comparison: record it
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        single = run_sweep(todo, fmu_dir, stop_time, step, workers=1, progress=progress)
    header = {"sweep": kind, "stop_time": stop_time, "step": step, "bound": DIVERGENCE_BOUND}
    if reference is not None:
        header["reference"] = reference
    journal = Journal(out / "rows.jsonl", sample_key)
    done = journal.rows(todo, header) if resume else {}
    # written last: a summary.json in out says that the files beside it are of one finished sweep
    (out / "summary.json").unlink(missing_ok=True)
    # each row as it arrives: a sweep stopped half-way keeps what it had
    with journal.writer(header, list(done.values())) as keep:
        missing = [s for s in todo if s.id not in done]
        if missing:
            result = run_sweep(missing, fmu_dir, stop_time, step, workers=workers, scheduler=scheduler,
                               progress=progress, callback=keep, task_timeout=task_timeout,
                               runner=runner if kind == "gains" else None)
        else:
            result = Outcome([], 0.0)
    if done:
        by_id = {**done, **{row["sample"]: row for row in result.rows}}
        result.rows = [by_id[s.id] for s in todo]
    if speedup:
        speed.append({"workers": result.workers, "wall_time_1_s": round(single.wall_time, 3),
                      "busy_time_1_s": round(single.busy_time, 3), "busy_time_s": round(result.busy_time, 3),
                      "wall_time_s": round(result.wall_time, 3),
                      "speedup": single.wall_time / result.wall_time,
                      "same_table": same_rows(single.rows, result.rows), "load_average": load,
                      "cpus": os.cpu_count()})
    figures, found = study.report(result.rows, out, stop_time)
    files = write_table(result.rows, out) + figures
    info = summary(kind, result, stop_time, step)
    info["resumed"] = len(done)
    info.update(found)
    if speed:
        info["speedup"] = speed
    info["files"] = [p.name for p in files]
    write_json(out / "summary.json", info)
    return info


def summary(kind: str, result: Outcome, stop_time: float, step: float) -> Dict[str, object]:
    """Counts and timing of a sweep's runs, JSON-ready (the kind adds its figures of merit).

    A sample whose task made no row (status ``error``: it raised on a worker
    on every try; ``crashed``: it killed the workers that ran it; ``timed
    out``) is listed under ``errors`` with its status and cause; one whose
    worker died under it and that made its row on another is listed under
    ``reruns`` (sample id: deaths).
    """
    counts: Dict[str, int] = {}
    for r in result.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    info = {"kind": kind, "samples": len(result.rows), "status": counts, "stop_time": stop_time, "step": step,
            "workers": result.workers, "wall_time_s": round(result.wall_time, 3),
            "busy_time_s": round(result.busy_time, 3), "startup_time_s": round(result.startup_time, 3)}
    errors = [{"sample": r["sample"], "controller": r["controller"], "status": r["status"], "cause": r["cause"]}
              for r in result.rows if r["status"] in LOST_STATUSES]
    if errors:
        info["errors"] = errors
    if result.reruns:
        info["reruns"] = {str(k): n for k, n in sorted(result.reruns.items())}
    return info


def format_summary(info: Mapping[str, object]) -> str:
    """Human-readable lines of a sweep's summary (:func:`sweep`'s result)."""
    lines = [f"{info['kind']}: {info['samples']} sample{'s' if info['samples'] != 1 else ''}, "
             + ", ".join(f"{n} {s}" for s, n in info["status"].items())
             + f" ({info['stop_time']:g} s at {info['step'] * 1e3:g} ms)"]
    where = "serial" if info["workers"] == 0 else f"{info['workers']} workers"
    lines.append(f"wall time {info['wall_time_s']:.1f} s on {where} (cluster start-up "
                 f"{info['startup_time_s']:.1f} s excluded); sum of task times {info['busy_time_s']:.1f} s")
    if info["workers"] > 0 and info["wall_time_s"] > 0:
        # unlike a ratio of two wall times, this is immune to the machine
        # getting faster or slower between two sweeps
        lines.append(f"parallel efficiency {info['busy_time_s'] / (info['workers'] * info['wall_time_s']):.0%} "
                     f"(sum of task times / (workers x wall time))")
    for e in info.get("errors", []):
        how = "did not run" if e.get("status", "error") == "error" else e["status"]
        lines.append(f"  sample {e['sample']} ({e['controller']}) {how}: {str(e['cause']).splitlines()[0]}")
    for sample, deaths in info.get("reruns", {}).items():
        lines.append(f"  sample {sample} ran again after {deaths} worker{'s' if deaths != 1 else ''} died under it")
    kind = SWEEP_KINDS.get(info["kind"])
    if kind is not None:
        lines += kind.lines(info)
    for s in info.get("speedup", []):
        lines.append(f"  speed-up {s['workers']} vs 1 worker: {s['speedup']:.2f}x "
                     f"({s['wall_time_1_s']:.1f} s -> {s['wall_time_s']:.1f} s; {s['cpus']} CPUs, load "
                     f"average {s['load_average']:.2f} before; tables "
                     f"{'identical' if s['same_table'] else 'DIFFERENT'})")
    return "\n".join(lines)

