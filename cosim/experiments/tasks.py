"""The task of a sweep: one :class:`Sample`, co-simulated through our master into one row.

A sweep (any kind of :mod:`cosim.experiments.sweep`, and ``flexcosim learn``)
is a list of samples: a controller and the parameter values of one run.
:func:`run_sample` co-simulates a sample through our master and our FMUs and
returns its row, a pure function of the sample; :func:`run_sweep` runs every
sample in the place :func:`cosim.experiments.execution.run_tasks` is told.

Every process extracts the FMUs once and keeps one
:class:`~cosim.engine.Master` per controller, joint count and thread, re-used
by all its tasks. A run that leaves the divergence bound (or turns NaN) stops
early and is recorded as ``diverged`` with its time; it never breaks the sweep.
"""
from __future__ import annotations

import atexit
import dataclasses
import shutil
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np

from . import lookup
from .execution import ERROR, Outcome, run_tasks
from .metrics import DIVERGENCE_BOUND, sine, tracking_metrics
from .periods import PERIOD, learning_summary, period_metrics
from .runs import (CTRL, PLANT, RunSpecError, extra_outputs, loop_connections, recorded_table, reference_parameters,
                   reference_table)
from .scenarios import STEP, STOP_TIME

#: Nominal plant values of the paper's arm that the sweeps vary (docs/model.md, section 1.4).
NOMINAL: Dict[str, float] = {"l[1]": 1.0, "l[2]": 1.0, "m[1]": 0.8, "m[2]": 2.3,
                             "K[1]": 100.0, "K[2]": 100.0, "J[1]": 0.01, "J[2]": 0.01}
#: Per-joint metrics of :func:`cosim.experiments.metrics.tracking_metrics`, in table order.
METRICS = ("rms_e", "max_e", "rms_e_settled", "max_e_settled", "rms_tau", "peak_tau")
#: Values of :attr:`Sample.learning`: the per-period summary columns, and those with the periods' rows.
LEARNING_SUMMARY, LEARNING_CURVES = "summary", "curves"
#: The key of a row that carries the run's time series (:attr:`Sample.recording`); the caller takes it out.
RECORDED = "recorded"

_PLANT_FMU = "FlexibleJointRobot.fmu"


@dataclass(frozen=True)
class Recording:
    """What a task sends back of its run's time series (:func:`cosim.experiments.runs.recorded_table`).

    ``output``: the columns, named as the master knows them (``plant.q[1]``, ``ctrl.theta_norm``) or
    ``qd[i]`` for the reference; None for every output and ``qd[i]``. ``every``: communication
    steps between the rows (and the last row always).
    """

    output: Optional[tuple] = None
    every: int = 1


@dataclass(frozen=True)
class Sample:
    """One task of a sweep: which controller runs on which plant values.

    ``id`` is unique within the sweep (the row of the table) and ``kind`` the
    sweep's (``"robustness"``, ``"stiffness"``, ``"gains"``, ``"payload"`` or
    ``"learn"``). ``controller`` names a controller of the registry
    :data:`controller_fmu.presets.CONTROLLERS` for the kind of arm
    ``arm_kind`` (default ``"paper"``, the paper's; ``"robot"`` for a robot's
    sweep, :attr:`Arm.KIND <cosim.experiments.arms.Arm>`). ``values`` are the sampled
    quantities as table columns (``{"K": 30.0, "J": 0.01}``) and ``plant``
    the plant FMU parameters they translate to (``{"K[1]": 30.0, "K[2]": 30.0}``).
    ``settings`` are controller FMU parameters set on top of the
    controller's preset (``{"k": 0.001, "hidden0": 40}``: the gains study).

    Every run starts from the plant values ``nominal`` (default
    :data:`NOMINAL`, the paper's arm; a robot's own for its sweeps) before
    ``plant``. The arm has ``joints`` joints and, without a user's
    ``reference``, tracks the FMU's own sine: the paper's when ``sine`` is
    None, a robot's :data:`~cosim.experiments.lookup.Sine` otherwise.
    ``reference`` is a user's reference, a
    :func:`~cosim.experiments.references.parse_reference` text, that the
    master feeds to the controller's external inputs and the metrics compare
    with. ``learning`` adds the per-period columns of
    :func:`cosim.experiments.periods.learning_summary` to the row
    (:data:`LEARNING_SUMMARY`), and with :data:`LEARNING_CURVES` the periods'
    own rows as ``period_rows`` too. ``recording`` adds the run's time series
    as the row's :data:`RECORDED` (a structured array), which is no column of any table.
    """

    id: int
    kind: str
    controller: str
    values: Dict[str, float]
    plant: Dict[str, float]
    settings: Dict[str, float] = field(default_factory=dict)
    nominal: Optional[Dict[str, float]] = None
    joints: int = 2
    sine: Optional[lookup.Sine] = None
    reference: Optional[str] = None
    learning: Optional[str] = None
    arm_kind: str = lookup.PAPER
    recording: Optional[Recording] = None

    def __post_init__(self):
        if self.sine is not None and len(self.sine[0]) != self.joints:
            raise ValueError(f"sample {self.id}: a sine of {len(self.sine[0])} joints on an arm of {self.joints}")

    @property
    def key(self) -> int:
        """The sample's key among the tasks of its sweep: its id."""
        return self.id

    def owns(self, row: Mapping[str, object]) -> bool:
        """Whether ``row`` (of a journal) is this sample's: same id, kind, controller and values."""
        return (row.get("sample") == self.id and row.get("kind") == self.kind
                and row.get("controller") == self.controller
                and all(row.get(k) == v for k, v in self.values.items()))

    def with_overrides(self, overrides: Mapping[str, object]) -> "Sample":
        """This sample with ``{"plant.K[1]": 300, "ctrl.k": 0.01}`` applied on top of its values.

        Raises
        ------
        ValueError
            For a name that is not ``plant.<variable>`` or ``ctrl.<variable>``.
        """
        plant, settings = dict(self.plant), dict(self.settings)
        for name, value in overrides.items():
            instance, _, variable = name.partition(".")
            if instance == "plant" and variable:
                plant[variable] = value
            elif instance == "ctrl" and variable:
                settings[variable] = value
            else:
                raise ValueError(f"{name!r}: a sweep sets plant.<variable> or ctrl.<variable>")
        return dataclasses.replace(self, plant=plant, settings=settings)


def sample_key(row: Mapping[str, object]) -> Optional[int]:
    """The key of the sample a journal row belongs to (None for the header)."""
    return row.get("sample")


def check_controllers(controllers: Sequence[str], arm=None) -> List[str]:
    """``controllers`` as a list, each checked to exist (on ``arm``) and none repeated."""
    for c in controllers:
        lookup.controller(c, arm)  # raises with the list of known names
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"controllers repeated: {list(controllers)}")
    return list(controllers)


# --------------------------------------------------- per-process FMU cache
# Per process: extracted FMU folders and one Master per (FMU files,
# controller, joints, thread). Masters are not thread-safe, hence the thread
# in the key; a worker normally runs one task at a time anyway.
_FOLDERS: Dict[tuple, str] = {}
_MASTERS: Dict[tuple, object] = {}
_LOCK = threading.Lock()


def _stamp(path: Path) -> tuple:
    """Identity of an FMU file: a rebuilt FMU gets a fresh extraction."""
    st = path.stat()
    return str(path.resolve()), st.st_mtime_ns, st.st_size


def _scratch() -> Optional[str]:
    """The dask worker's own scratch folder, or None outside a worker.

    The worker deletes that folder when it closes, and the next worker on the
    machine purges those of killed workers, so extracted FMUs never pile up.
    """
    try:
        from distributed import get_worker

        return get_worker().local_directory
    except (ImportError, ValueError):
        return None


def _extracted(path: Path, component: Optional[str] = None) -> str:
    from ..engine.fmufile import extract_fmu

    key = _stamp(path)
    with _LOCK:
        folder = _FOLDERS.get(key)
        if folder is None:
            folder = extract_fmu(path, component, prefix="flexcosim_sweep_", folder=_scratch())
            _FOLDERS[key] = folder
    return folder


def _fmu_files(fmu_dir: Path, model: str) -> Dict[str, Path]:
    return {PLANT: Path(fmu_dir) / _PLANT_FMU, CTRL: Path(fmu_dir) / f"{model}.fmu"}


def _master(fmu_dir: Path, controller: str, joints: int, arm_kind: str):
    """``(key, master)``: the cached Master of ``controller`` (of arms of ``arm_kind``) on ``joints``
    joints in this process and thread."""
    from ..engine import Master, System

    model, preset = lookup.preset(controller, arm_kind)
    files = _fmu_files(fmu_dir, model)
    for path in files.values():
        if not path.exists():
            raise FileNotFoundError(f"{path} not found: run `flexcosim build --out {fmu_dir}` first")
    key = (tuple(_stamp(p) for p in files.values()), controller, joints, threading.get_ident())
    master = _MASTERS.get(key)
    if master is None:
        components = {name: _extracted(path, name) for name, path in files.items()}
        system = System(components=components, connections=loop_connections(joints),
                        parameters={f"{CTRL}.{k}": v for k, v in preset.items()})
        # keep the folders after a diverged run: the next sample re-instantiates
        master = Master(system, close_on_error=False)
        _MASTERS[key] = master
    return key, master


def cache_info() -> Dict[str, int]:
    """Sizes of this process's cache: ``{"folders": ..., "masters": ...}``."""
    return {"folders": len(_FOLDERS), "masters": len(_MASTERS)}


def release_cache() -> int:
    """Close this process's cached masters and delete its extracted FMUs.

    Returns
    -------
    int
        Number of masters closed.
    """
    with _LOCK:
        masters, folders = list(_MASTERS.values()), list(_FOLDERS.values())
        _MASTERS.clear()
        _FOLDERS.clear()
    for master in masters:
        try:
            master.close()
        except Exception:  # a broken instance must not keep the folders alive
            pass
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)
    return len(masters)


atexit.register(release_cache)


# -------------------------------------------------------------------- rows
def run_sample(sample: Sample, fmu_dir, stop_time: float = STOP_TIME, step: float = STEP,
               bound: float = DIVERGENCE_BOUND) -> Dict[str, object]:
    """Co-simulate one sample and return its row of the table.

    Parameters
    ----------
    sample : Sample
    fmu_dir : path-like
        Folder holding the built FMUs in the process running the task (a
        :class:`~cosim.experiments.workerplugins.ShippedFolder` on a worker).
    stop_time, step : float
        Horizon and communication step [s].
    bound : float
        |q| [rad] beyond which the run is stopped as diverged.

    Returns
    -------
    dict
        ``sample``, ``kind``, ``controller``, the sampled values, ``status``
        (``ok``, ``diverged`` or ``failed``), ``diverged_at`` (time [s] or
        None), ``cause``, ``stop_time`` (last time reached) and the metrics of
        docs/model.md, section 6, per joint as ``<metric>_<joint>``
        (over the run up to a divergence); the learning columns as
        :attr:`Sample.learning` says; the time series as :attr:`Sample.recording` says.
    """
    from ..engine import CosimulationError, DivergenceError

    key, master = _master(Path(fmu_dir), sample.controller, sample.joints, sample.arm_kind)
    # every swept plant parameter is set on every run, so a sample never
    # depends on which samples the same master ran before it
    nominal = NOMINAL if sample.nominal is None else sample.nominal
    overrides = {f"{PLANT}.{k}": v for k, v in {**nominal, **sample.plant}.items()}
    overrides.update({f"{CTRL}.{k}": v for k, v in sample.settings.items()})
    joints = range(1, sample.joints + 1)
    bounds = {f"{PLANT}.q[{i}]": bound for i in joints}
    status, at, cause = "ok", None, ""
    table = parsed = None
    if sample.reference is not None:
        from .references import parse_reference

        parsed = parse_reference(sample.reference, sample.joints)
        overrides.update(reference_parameters(parsed, sample.joints))
        table = reference_table(parsed, stop_time, step)
    recording = sample.recording
    extra = [] if recording is None else extra_outputs(master, recording.output, sample.joints)
    try:
        result = master.run(stop_time, step, parameters=overrides, bounds=bounds, progress=False, input=table,
                            outputs=master.default_outputs() + extra if extra else None)
    except DivergenceError as exc:
        result, status, at = exc.result, "diverged", float(exc.time)
        cause = str(exc).splitlines()[0][:300]
    except CosimulationError as exc:
        result, status = exc.result, "failed"
        at = None if exc.time is None else float(exc.time)
        cause = str(exc).splitlines()[0][:300]
    except BaseException:
        # an interrupted or broken master is not reused by the retry
        _MASTERS.pop(key, None)
        master.close()
        raise
    return sample_row(sample, result, status, at, cause, parsed, stop_time, step)


def sample_row(sample: Sample, result: Optional[np.ndarray], status: str, at: Optional[float], cause: str,
               parsed, stop_time: float, step: float) -> Dict[str, object]:
    """The row of a sample from its run's ``result`` (``time``, ``plant.q[i]``, ``ctrl.tau[i]``, the
    law's norms; None or empty when nothing was recorded), its ``status``, time ``at`` and
    ``cause``, and its parsed reference (None: the FMU's sine); see :func:`run_sample`."""
    from ..engine.master import step_count

    joints = range(1, sample.joints + 1)
    recording = sample.recording
    row: Dict[str, object] = {"sample": sample.id, "kind": sample.kind, "controller": sample.controller,
                              **sample.values, "status": status, "diverged_at": at, "cause": cause}
    if result is None or len(result) == 0:
        return _empty_row(row, sample)
    qd = None
    if parsed is not None:
        qd = parsed.sample(np.asarray(result["time"], dtype=float))[0]
        metrics = tracking_metrics(result, PLANT, CTRL, qd=qd)
    elif sample.sine is None:
        metrics = tracking_metrics(result, PLANT, CTRL)
    else:
        amplitude, offset, omega = sample.sine
        metrics = tracking_metrics(result, PLANT, CTRL, amplitude, omega, offset=offset)
    row["stop_time"] = metrics["stop_time"]
    for i in joints:
        joint = metrics[f"joint{i}"]
        row.update({f"{m}_{i}": joint[m] for m in METRICS})
    if sample.learning is not None:
        period = PERIOD if parsed is None or parsed.period is None else parsed.period
        periods = period_metrics(result, period, plant=PLANT, controller=CTRL, qd=qd)
        row.update(learning_summary(periods))
        if sample.learning == LEARNING_CURVES:
            row["period_rows"] = periods
    if recording is not None:
        # the reference the metrics compared with, at the rows' times
        if qd is None:
            t = np.asarray(result["time"], dtype=float)
            if sample.sine is None:
                qd = sine(t)
            else:
                amplitude, offset, omega = sample.sine
                qd = sine(t, amplitude, omega, offset)
        row[RECORDED] = recorded_table(result, qd, recording.output, recording.every,
                                       step_count(0.0, stop_time, step))
    return row


def check_outputs(samples: Sequence[Sample], fmu_dir) -> None:
    """Each sample's :attr:`Sample.recording` names variables of its loop, checked on this process's
    masters before any sample runs.

    Raises
    ------
    cosim.experiments.runs.RunSpecError
        The first unknown or repeated name, with the close names.
    """
    seen = set()
    try:
        for s in samples:
            key = (s.controller, s.joints, s.arm_kind, None if s.recording is None else s.recording.output)
            if s.recording is None or s.recording.output is None or key in seen:
                continue
            seen.add(key)
            _, master = _master(Path(fmu_dir), s.controller, s.joints, s.arm_kind)
            try:
                extra_outputs(master, s.recording.output, s.joints)
            except RunSpecError as exc:
                raise RunSpecError(f"{s.controller}: {exc}") from None
    finally:
        # the study may run on other processes: this one keeps no FMU extracted for the check
        release_cache()


def lost_row(sample: Sample, error: BaseException) -> Dict[str, object]:
    """Row of a sample whose task made none: status ``error``, ``crashed`` or ``timed out``
    (``error``'s own ``status``, :data:`cosim.experiments.execution.LOST_STATUSES`), its cause, NaN metrics."""
    row: Dict[str, object] = {"sample": sample.id, "kind": sample.kind, "controller": sample.controller,
                              **sample.values, "status": getattr(error, "status", ERROR), "diverged_at": None,
                              "cause": f"{type(error).__name__}: {error}"[:300]}
    return _empty_row(row, sample)


def _empty_row(row: Dict[str, object], sample: Sample) -> Dict[str, object]:
    """``row`` completed with the columns of a run that recorded nothing (NaN metrics)."""
    row["stop_time"] = 0.0
    row.update({f"{m}_{i}": float("nan") for i in range(1, sample.joints + 1) for m in METRICS})
    if sample.learning is not None:
        row.update(learning_summary([]))
        if sample.learning == LEARNING_CURVES:
            row["period_rows"] = []
    return row


# ------------------------------------------------------------------- sweep
def run_sweep(samples: Sequence[Sample], fmu_dir, stop_time: float = STOP_TIME,
              step: float = STEP, workers: Optional[int] = None, scheduler: Optional[str] = None,
              client=None, bound: float = DIVERGENCE_BOUND, progress: bool = True,
              retries: int = 2, callback: Optional[Callable[[Dict[str, object]], None]] = None,
              task_timeout: Optional[float] = None, runner=None) -> Outcome:
    """Run every sample, serially or on dask.distributed.

    Parameters
    ----------
    samples : sequence of Sample
        Ids must be unique.
    fmu_dir : path-like
        Folder of the built FMUs, in this process. On dask, the FMUs the
        samples need are sent to every worker once (a
        :class:`~cosim.experiments.workerplugins.Shipment`), so the workers need not
        see the folder.
    stop_time, step : float
        Horizon and communication step [s].
    workers, scheduler, client, progress, retries, callback, task_timeout
        Where and how the samples run: see
        :func:`cosim.experiments.execution.run_tasks` (``workers=0``: serially
        in this process). A sample that made no row on the workers gets one
        of status ``error`` (it raised on every try), ``crashed`` (it killed
        the workers that ran it) or ``timed out`` (past ``task_timeout`` s).
    bound : float
        Divergence bound on |q| [rad].
    runner : callable, optional
        With ``workers=0``: ``runner(samples, stop_time, step, bound, through_fmus, callback)``
        runs the samples it covers and the rest ``through_fmus(rest)``, returning the Outcome
        (:func:`cosim.experiments.studysim.sweep_outcome`, the study simulator).

    Returns
    -------
    cosim.experiments.execution.Outcome
        ``rows`` in the order of ``samples``; times and processes by sample id.
    """
    samples = list(samples)
    ids = [s.id for s in samples]
    if len(set(ids)) != len(ids):
        raise ValueError("sample ids must be unique")
    fmu_dir = str(Path(fmu_dir).resolve())
    # a missing FMU would fail every task on the workers: say so once, here
    models = dict.fromkeys(lookup.preset(s.controller, s.arm_kind)[0] for s in samples)
    needed = [_PLANT_FMU] + [f"{model}.fmu" for model in models]
    for name in needed:
        if not (Path(fmu_dir) / name).exists():
            raise FileNotFoundError(f"{Path(fmu_dir) / name} not found: run `flexcosim build` first")

    def through_fmus(todo):
        plugins, where = (), fmu_dir
        if not (workers == 0 and scheduler is None and client is None):
            from .workerplugins import Shipment

            shipment = Shipment(fmu_dir, needed)
            plugins, where = (shipment,), shipment.folder
        return run_tasks(run_sample, todo, (where, stop_time, step, bound), workers=workers,
                         scheduler=scheduler, client=client, progress=progress, desc="sweep", retries=retries,
                         callback=callback, lost=lost_row, teardown=release_cache, plugins=plugins,
                         task_timeout=task_timeout)
    if runner is not None and workers == 0 and scheduler is None and client is None:
        return runner(samples, stop_time, step, bound, through_fmus, callback)
    return through_fmus(samples)
