"""Parameter sweeps of the closed loop, serially or on dask.distributed.

A sweep is a list of :class:`Sample` (a controller and plant parameter
values). Each sample is one co-simulation through our master and our FMUs,
run by :func:`run_sample`, a pure function of the sample: the same sample
gives the same metrics row wherever and however often it runs. That is what
makes the distributed sweep safe: when a worker process dies, the scheduler
runs its tasks again elsewhere, and the result of a sample is kept once,
keyed by its id.

Three kinds of sweep (``flexcosim sweep KIND``):

``robustness``
    Monte Carlo over the link lengths and masses, each uniform within
    +-20 % of its nominal value (docs/model.md, section 1.4), seeded.
``stiffness``
    Joint stiffness K (both joints) log-spaced from 10 to 1000 N.m/rad,
    optionally crossed with a grid of motor inertias J, for each controller:
    a stability map of where tracking stays bounded.
``gains``
    The composite controller's open settings (k, Gamma0, Gamma1, hidden
    sizes, V's range and seed, Ku, Kf, or any grid of settings) over several
    plants, for whole periods of the reference, scored against PD: the study
    of :mod:`cosim.experiments.gains`.

Every worker process extracts the FMUs once and keeps one
:class:`~cosim.engine.Master` per controller (and thread), re-used by all its
tasks. A run that leaves the divergence bound (or turns NaN) stops early and
is recorded as ``diverged`` with its time; it never breaks the sweep.
"""
from __future__ import annotations

import atexit
import contextlib
import dataclasses
import csv
import json
import math
import os
import shutil
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from . import scenarios as sc
from .jsonio import strict, write_json
from .learning import PERIOD, learning_summary, period_metrics
from .metrics import DIVERGENCE_BOUND, SETTLED_FROM, tracking_metrics

#: Nominal plant values of the swept parameters (docs/model.md, section 1.4).
NOMINAL: Dict[str, float] = {"l[1]": 1.0, "l[2]": 1.0, "m[1]": 0.8, "m[2]": 2.3,
                             "K[1]": 100.0, "K[2]": 100.0, "J[1]": 0.01, "J[2]": 0.01}
#: Relative half-width of the Monte Carlo distribution (the paper's ~20 % change).
SPREAD = 0.2
#: Parameters drawn by the robustness sweep.
ROBUSTNESS_PARAMETERS = ("l[1]", "l[2]", "m[1]", "m[2]")
#: Range of the stiffness sweep [N.m/rad].
K_RANGE = (10.0, 1000.0)
KINDS = ("robustness", "stiffness", "gains", "payload")
#: Kinds whose rows carry the per-period learning columns (``learn``: the runs of ``flexcosim learn``).
PERIODIC_KINDS = ("gains", "learn")
#: Controllers swept when none is given.
DEFAULT_CONTROLLERS = {"robustness": ("composite",), "stiffness": ("composite", "pd"),
                       "payload": ("composite", "pd")}
#: Payload masses [kg] and stiffness factors of the robot sweep (``payload``) when none are
#: given: from no load to the UR5's and Panda's rated 5 and 3 kg, and the catalogue's
#: harmonic-drive stiffness divided and multiplied by 3.
PAYLOADS = (0.0, 1.0, 3.0, 5.0)
K_SCALES = (1.0 / 3.0, 1.0, 3.0)
#: Samples when none is given.
DEFAULT_SAMPLES = {"robustness": 20, "stiffness": 13}
#: Per-joint metrics of :func:`cosim.experiments.metrics.tracking_metrics`, in table order.
METRICS = ("rms_e", "max_e", "rms_e_settled", "max_e_settled", "rms_tau", "peak_tau")

_PLANT_FMU = "FlexibleJointRobot.fmu"


# ----------------------------------------------------------------- samples
@dataclass(frozen=True)
class Sample:
    """One task of a sweep.

    Attributes
    ----------
    id : int
        Unique within the sweep; the row of the table.
    kind : str
        ``"robustness"`` or ``"stiffness"``.
    controller : str
        A name of :data:`cosim.experiments.scenarios.CONTROLLERS`.
    values : dict
        The sampled quantities as table columns, e.g. ``{"K": 30.0, "J": 0.01}``.
    plant : dict
        Plant FMU parameters they translate to, e.g. ``{"K[1]": 30.0, "K[2]": 30.0}``.
    settings : dict
        Controller FMU parameters set on top of the controller's preset,
        e.g. ``{"k": 0.001, "hidden0": 40}`` (the gains study).
    nominal : dict, optional
        Plant values every run starts from before ``plant`` (default
        :data:`NOMINAL`, the paper's arm); a robot's own for its sweeps.
    reference : (amplitude, offset, omega), optional
        The reference the metrics compare with (default the paper's); a
        robot's ``A``, ``offset`` and ``omega``, which also give its joints.
    trajectory : str, optional
        A user's reference (``--reference``, a
        :func:`~cosim.experiments.references.parse_reference` text): the master
        feeds it to the controller's external inputs and the metrics compare with it.
    """

    id: int
    kind: str
    controller: str
    values: Dict[str, float]
    plant: Dict[str, float]
    settings: Dict[str, float] = field(default_factory=dict)
    nominal: Optional[Dict[str, float]] = None
    reference: Optional[Tuple[Tuple[float, ...], Tuple[float, ...], float]] = None
    trajectory: Optional[str] = None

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


def robustness_samples(n: int, seed: int = 0, controllers: Sequence[str] = DEFAULT_CONTROLLERS["robustness"],
                       spread: float = SPREAD) -> List[Sample]:
    """Monte Carlo samples of link lengths and masses.

    Parameters
    ----------
    n : int
        Number of parameter draws.
    seed : int, default 0
        Seed of ``numpy.random.default_rng``.
    controllers : sequence of str
        Every draw is run with each controller (common random numbers, so
        controllers are compared on the same plants).
    spread : float, default 0.2
        Each parameter is uniform on ``nominal * [1 - spread, 1 + spread]``.

    Returns
    -------
    list of Sample
        Ids ``0 .. n * len(controllers) - 1``, controller-major; the column
        ``draw`` pairs the runs of one plant.
    """
    if n < 1:
        raise ValueError(f"the number of samples must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    nominal = np.array([NOMINAL[p] for p in ROBUSTNESS_PARAMETERS])
    # one draw per plant, shared by all controllers: drawing per controller
    # would make the comparison noisier for no benefit
    draws = nominal * rng.uniform(1.0 - spread, 1.0 + spread, size=(n, len(nominal)))
    samples = []
    for controller in _check_controllers(controllers):
        for j, row in enumerate(draws):
            values = {"draw": j, **{p: float(v) for p, v in zip(ROBUSTNESS_PARAMETERS, row)}}
            plant = {p: float(v) for p, v in zip(ROBUSTNESS_PARAMETERS, row)}
            samples.append(Sample(len(samples), "robustness", controller, values, plant))
    return samples


def stiffness_samples(n: int = DEFAULT_SAMPLES["stiffness"],
                      controllers: Sequence[str] = DEFAULT_CONTROLLERS["stiffness"],
                      inertias: Optional[Sequence[float]] = None,
                      k_values: Optional[Sequence[float]] = None,
                      k_range: Tuple[float, float] = K_RANGE) -> List[Sample]:
    """Grid of joint stiffness (and motor inertia) for each controller.

    Parameters
    ----------
    n : int
        Number of K values, log-spaced over ``k_range`` (ignored with ``k_values``).
    controllers : sequence of str
    inertias : sequence of float, optional
        Motor inertias J [kg.m^2] crossed with K (default: the nominal J only).
    k_values : sequence of float, optional
        Explicit K values [N.m/rad] instead of the log-spaced grid.
    k_range : (float, float)
        Ends of the log-spaced grid.

    Returns
    -------
    list of Sample
        Ordered controller, then J, then K; K and J apply to both joints.
    """
    if k_values is None:
        if n < 1:
            raise ValueError(f"the number of samples must be >= 1, got {n}")
        k_values = np.logspace(math.log10(k_range[0]), math.log10(k_range[1]), n)
    inertias = [NOMINAL["J[1]"]] if not inertias else list(inertias)
    samples = []
    for controller in _check_controllers(controllers):
        for J in inertias:
            for K in k_values:
                K, J = float(K), float(J)
                samples.append(Sample(len(samples), "stiffness", controller, {"K": K, "J": J},
                                      {"K[1]": K, "K[2]": K, "J[1]": J, "J[2]": J}))
    return samples


def payload_samples(arm, payloads: Sequence[float] = PAYLOADS, k_scales: Sequence[float] = K_SCALES,
                    controllers: Sequence[str] = DEFAULT_CONTROLLERS["payload"]) -> List[Sample]:
    """Grid of payload mass and joint stiffness of a robot, for each controller.

    Parameters
    ----------
    arm : cosim.experiments.arms.Arm
        A robot (not the paper's arm, which has no payload).
    payloads : sequence of float
        Point masses [kg] at the tool frame, >= 0.
    k_scales : sequence of float
        Factors on every joint's stiffness ``K_i`` of the robot's spec, > 0.
    controllers : sequence of str
        Names of :data:`cosim.experiments.arms.ROBOT_CONTROLLERS`.

    Returns
    -------
    list of Sample
        Ordered controller, then stiffness factor, then payload; columns
        ``payload`` and ``k_scale``.
    """
    if arm.is_paper:
        raise ValueError("the payload sweep is for a robot: give --robot (ur5, panda or a URDF file)")
    bad = [m for m in payloads if not (math.isfinite(m) and m >= 0.0)]
    bad += [f for f in k_scales if not (math.isfinite(f) and f > 0.0)]
    if bad or not payloads or not k_scales:
        raise ValueError(f"payloads must be >= 0 and stiffness factors > 0, got {list(payloads)} and "
                         f"{list(k_scales)}")
    spec = arm.spec
    nominal = {"payload": float(spec.payload), **{f"K[{i}]": float(k) for i, k in enumerate(spec.K, start=1)}}
    reference = (tuple(arm.amplitude), tuple(arm.offset), float(arm.omega))
    samples = []
    for controller in controllers:
        arm.controller(controller)  # raises with the robot's controllers
    for controller in _check_controllers(controllers):
        for f in k_scales:
            for m in payloads:
                plant = {"payload": float(m), **{f"K[{i}]": float(f) * k for i, k in enumerate(spec.K, start=1)}}
                samples.append(Sample(len(samples), "payload", controller,
                                      {"payload": float(m), "k_scale": float(f)}, plant,
                                      nominal=nominal, reference=reference))
    return samples


def make_samples(kind: str, n: Optional[int] = None, seed: int = 0,
                 controllers: Optional[Sequence[str]] = None,
                 inertias: Optional[Sequence[float]] = None,
                 k_range: Tuple[float, float] = K_RANGE) -> List[Sample]:
    """The samples of a sweep ``kind`` with the command line's defaults."""
    if kind not in KINDS or kind in ("gains", "payload"):
        raise ValueError(f"unknown sweep kind {kind!r}; choose from robustness, stiffness")
    n = DEFAULT_SAMPLES[kind] if n is None else n
    controllers = list(controllers or DEFAULT_CONTROLLERS[kind])
    if kind == "robustness":
        if inertias:
            raise ValueError("--inertia only applies to the stiffness sweep")
        return robustness_samples(n, seed, controllers)
    if not 0.0 < k_range[0] <= k_range[1]:
        raise ValueError(f"the K range must satisfy 0 < K_min <= K_max, got {tuple(k_range)}")
    return stiffness_samples(n, controllers, inertias, k_range=k_range)


def _check_controllers(controllers: Sequence[str]) -> List[str]:
    for c in controllers:
        sc.controller(c)  # raises with the list of known names
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"controllers repeated: {list(controllers)}")
    return list(controllers)


# --------------------------------------------------- per-process FMU cache
# Per worker process: extracted FMU folders and one Master per
# (FMU files, controller, thread). Masters are not thread-safe, hence the
# thread in the key; a worker normally runs one task at a time anyway.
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


def _master(fmu_dir: Path, controller: str, joints: int = 2):
    """The cached Master of ``controller`` on an arm of ``joints`` joints in this process and thread."""
    from .runs import CTRL, PLANT, loop_connections, loop_system
    from ..engine import Master, System

    model, _ = sc.controller(controller)
    files = {PLANT: Path(fmu_dir) / _PLANT_FMU, CTRL: Path(fmu_dir) / f"{model}.fmu"}
    for path in files.values():
        if not path.exists():
            raise FileNotFoundError(f"{path} not found: run `flexcosim build --out {fmu_dir}` first")
    key = (tuple(_stamp(p) for p in files.values()), controller, joints, threading.get_ident())
    master = _MASTERS.get(key)
    if master is None:
        template = loop_system("nominal", controller, fmu_dir)
        components = {name: _extracted(path, name) for name, path in files.items()}
        # a robot's controllers take the paper's presets (arms.ROBOT_CONTROLLERS), on n joints
        system = System(components=components, connections=loop_connections(joints),
                        parameters=template.parameters)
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


# -------------------------------------------------------------------- task
def run_sample(sample: Sample, fmu_dir, stop_time: float = sc.STOP_TIME, step: float = sc.STEP,
               bound: float = DIVERGENCE_BOUND) -> Dict[str, object]:
    """Co-simulate one sample and return its row of the table.

    Parameters
    ----------
    sample : Sample
    fmu_dir : path-like
        Folder holding the built FMUs (seen by the process running the task).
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
        (over the run up to a divergence).
    """
    from .runs import CTRL, PLANT
    from ..engine import CosimulationError, DivergenceError

    key, master = _master(Path(fmu_dir), sample.controller, len(_joints(sample)))
    # every swept plant parameter is set on every run, so a sample never
    # depends on which samples the same master ran before it
    nominal = NOMINAL if sample.nominal is None else sample.nominal
    overrides = {f"{PLANT}.{k}": v for k, v in {**nominal, **sample.plant}.items()}
    overrides.update({f"{CTRL}.{k}": v for k, v in sample.settings.items()})
    joints = _joints(sample)
    bounds = {f"{PLANT}.q[{i}]": bound for i in joints}
    status, at, cause = "ok", None, ""
    table = trajectory = None
    if sample.trajectory is not None:
        from .references import parse_reference
        from .runs import reference_parameters, reference_table

        trajectory = parse_reference(sample.trajectory, len(joints))
        overrides.update(reference_parameters(trajectory, len(joints)))
        table = reference_table(trajectory, stop_time, step)
    try:
        result = master.run(stop_time, step, parameters=overrides, bounds=bounds, progress=False, input=table)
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
    row: Dict[str, object] = {"sample": sample.id, "kind": sample.kind, "controller": sample.controller,
                              **sample.values, "status": status, "diverged_at": at, "cause": cause}
    if result is None or len(result) == 0:
        return _empty_row(row, sample)
    qd = None
    if trajectory is not None:
        qd = trajectory.sample(np.asarray(result["time"], dtype=float))[0]
        metrics = tracking_metrics(result, PLANT, CTRL, qd=qd)
    elif sample.reference is None:
        metrics = tracking_metrics(result, PLANT, CTRL)
    else:
        amplitude, offset, omega = sample.reference
        metrics = tracking_metrics(result, PLANT, CTRL, amplitude, omega, offset=offset)
    row["stop_time"] = metrics["stop_time"]
    for i in joints:
        joint = metrics[f"joint{i}"]
        row.update({f"{m}_{i}": joint[m] for m in METRICS})
    if sample.kind in PERIODIC_KINDS:
        period = PERIOD if trajectory is None or trajectory.period is None else trajectory.period
        periods = period_metrics(result, period, plant=PLANT, controller=CTRL, qd=qd)
        row.update(learning_summary(periods))
        if sample.kind == "learn":
            row["period_rows"] = periods
    return row


def _timed_task(sample: Sample, fmu_dir: str, stop_time: float, step: float,
                bound: float) -> Tuple[Dict[str, object], float, int]:
    """``(row, seconds, pid)``: timing kept out of the row so tables compare exactly."""
    started = time.perf_counter()
    row = run_sample(sample, fmu_dir, stop_time, step, bound)
    return row, time.perf_counter() - started, os.getpid()


def resumed_rows(path: Path, samples: Sequence[Sample],
                 header: Optional[Mapping[str, object]] = None) -> Dict[int, Dict[str, object]]:
    """Rows of ``path`` (a sweep's ``rows.jsonl``) that belong to ``samples``, by sample id.

    The file's first line is the header of the sweep that wrote it (kind,
    horizon, step, bound); with ``header`` given, a file of another sweep
    contributes nothing. JSON has no NaN: a ``null`` metric is read back as
    NaN (``diverged_at`` keeps None, meaning "did not diverge"). A truncated
    last line (the sweep was killed while writing it) is ignored.
    """
    path = Path(path)
    if not path.exists():
        return {}
    lines = path.read_text().splitlines()
    if header is not None:
        try:
            if not lines or json.loads(lines[0]) != strict(dict(header)):
                return {}
        except json.JSONDecodeError:
            return {}
    wanted = {s.id: s for s in samples}
    kept: Dict[int, Dict[str, object]] = {}
    for line in lines:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        s = wanted.get(row.get("sample"))
        if s is None or row.get("kind") != s.kind or row.get("controller") != s.controller:
            continue
        if any(row.get(k) != v for k, v in s.values.items()):
            continue
        kept[s.id] = {k: (math.nan if v is None and k not in ("diverged_at", "cause") else v)
                      for k, v in row.items()}
    return kept


def _lost_row(sample: Sample, error: BaseException) -> Dict[str, object]:
    """Row of a sample whose task could not run (e.g. it kept killing workers)."""
    row: Dict[str, object] = {"sample": sample.id, "kind": sample.kind, "controller": sample.controller,
                              **sample.values, "status": "error", "diverged_at": None,
                              "cause": f"{type(error).__name__}: {error}"[:300]}
    return _empty_row(row, sample)


def _joints(sample: Sample) -> range:
    """Joint numbers of a sample's metrics: 1, 2 on the paper's arm, 1..n on a robot."""
    return range(1, 3 if sample.reference is None else len(sample.reference[0]) + 1)


def _empty_row(row: Dict[str, object], sample: Sample) -> Dict[str, object]:
    """``row`` completed with the columns of a run that recorded nothing (NaN metrics)."""
    kind = sample.kind
    row["stop_time"] = 0.0
    row.update({f"{m}_{i}": float("nan") for i in _joints(sample) for m in METRICS})
    if kind in PERIODIC_KINDS:
        row.update(learning_summary([]))
        if kind == "learn":
            row["period_rows"] = []
    return row


# ------------------------------------------------------------------- sweep
@dataclass
class SweepResult:
    """Outcome of :func:`run_sweep`.

    Attributes
    ----------
    rows : list of dict
        One row per sample, ordered by sample id.
    wall_time : float
        From the first task submitted to the last result [s] (cluster
        start-up excluded).
    task_times : dict
        Sample id -> seconds of its (last) task.
    workers : int
        Worker processes (0: serial in this process).
    startup_time : float
        Seconds to start the cluster and connect to it.
    pids : dict
        Sample id -> process that produced its row (-1 if none did).
    """

    rows: List[Dict[str, object]]
    wall_time: float
    task_times: Dict[int, float] = field(default_factory=dict)
    workers: int = 0
    startup_time: float = 0.0
    pids: Dict[int, int] = field(default_factory=dict)

    @property
    def busy_time(self) -> float:
        """Sum of the task times [s]."""
        return float(sum(self.task_times.values()))


def run_sweep(samples: Sequence[Sample], fmu_dir, stop_time: float = sc.STOP_TIME,
              step: float = sc.STEP, workers: Optional[int] = None, scheduler: Optional[str] = None,
              client=None, bound: float = DIVERGENCE_BOUND, progress: bool = True,
              retries: int = 2, callback: Optional[Callable[[Dict[str, object]], None]] = None
              ) -> SweepResult:
    """Run every sample, serially or on dask.distributed.

    Parameters
    ----------
    samples : sequence of Sample
        Ids must be unique.
    fmu_dir : path-like
        Folder of the built FMUs; workers must see it at the same path.
    stop_time, step : float
        Horizon and communication step [s].
    workers : int, optional
        0 runs in this process (the reference for determinism); otherwise the
        size of a new LocalCluster of single-threaded worker processes
        (default: the number of CPUs).
    scheduler : str, optional
        Address of an existing dask scheduler to use instead.
    client : distributed.Client, optional
        An existing client to use (neither started nor closed here).
    bound : float
        Divergence bound on |q| [rad].
    progress : bool, default True
        tqdm bar over tasks.
    retries : int, default 2
        Re-runs of a task that raised. Tasks lost with a dying worker are
        re-run by the scheduler regardless (up to its ``allowed-failures``).
    callback : callable, optional
        Called with each row as it arrives.

    Returns
    -------
    SweepResult
    """
    samples = list(samples)
    ids = [s.id for s in samples]
    if len(set(ids)) != len(ids):
        raise ValueError("sample ids must be unique")
    fmu_dir = str(Path(fmu_dir).resolve())
    # a missing FMU would fail every task on the workers: say so once, here
    needed = [_PLANT_FMU] + [f"{sc.controller(c)[0]}.fmu" for c in dict.fromkeys(s.controller for s in samples)]
    for name in needed:
        if not (Path(fmu_dir) / name).exists():
            raise FileNotFoundError(f"{Path(fmu_dir) / name} not found: run `flexcosim build` first")
    if workers == 0 and scheduler is None and client is None:
        return _run_serial(samples, fmu_dir, stop_time, step, bound, progress, callback)

    from distributed import Client

    with contextlib.ExitStack() as stack:  # closed in reverse: workers tidied, client, cluster
        started = time.perf_counter()
        if client is None:
            if scheduler is not None:
                client = stack.enter_context(Client(scheduler))
            else:
                n = workers if workers is not None else (os.cpu_count() or 1)
                cluster = stack.enter_context(local_cluster(n))
                client = stack.enter_context(Client(cluster))
                stack.callback(_release_on_workers, client)
        startup = time.perf_counter() - started
        result = _run_distributed(client, samples, fmu_dir, stop_time, step, bound, progress,
                                  retries, callback)
        result.startup_time = startup
        return result


@contextlib.contextmanager
def local_cluster(n_workers: int):
    """A dask LocalCluster of ``n_workers`` single-threaded worker processes, closed on exit.

    dask keeps the scratch space of the scheduler and of every worker (a
    ``dask-scratch-space`` folder with lock files and the workers' folders,
    where the FMUs are extracted) in the temporary folder, and leaves the
    folder behind. Here it lives in a folder of its own, removed with the
    cluster.

    Parameters
    ----------
    n_workers : int

    Yields
    ------
    distributed.LocalCluster
    """
    import dask
    from distributed import LocalCluster

    scratch = tempfile.mkdtemp(prefix="flexcosim_dask_")
    try:
        # read when the scheduler and the nannies start; a nanny hands its
        # folder on to the workers it (re)starts
        with dask.config.set({"temporary-directory": scratch}):
            # one thread per process: the FMUs run Python under the GIL, so
            # only processes give parallel co-simulations
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
        try:
            yield cluster
        finally:
            cluster.close()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _release_on_workers(client) -> None:
    """Close the workers' cached masters and delete their extracted FMUs, if they still answer."""
    try:
        client.run(release_cache)
    except Exception:  # noqa: BLE001 - a dead worker's folder goes with the scratch space
        pass


def _bar(total: int, progress: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=not progress, dynamic_ncols=True)


def _run_serial(samples, fmu_dir, stop_time, step, bound, progress, callback) -> SweepResult:
    rows, times, pids = {}, {}, {}
    started = time.perf_counter()
    try:
        with _bar(len(samples), progress, "sweep (serial)") as bar:
            for s in samples:
                row, seconds, pid = _timed_task(s, fmu_dir, stop_time, step, bound)
                rows[s.id], times[s.id], pids[s.id] = row, seconds, pid
                bar.update()
                if callback is not None:
                    callback(row)
    finally:
        release_cache()
    return SweepResult([rows[s.id] for s in samples], time.perf_counter() - started, times, 0, 0.0, pids)


def _run_distributed(client, samples, fmu_dir, stop_time, step, bound, progress, retries,
                     callback) -> SweepResult:
    from distributed import as_completed

    by_key = {}
    token = uuid.uuid4().hex[:10]
    workers = len(client.scheduler_info().get("workers", {}))
    started = time.perf_counter()
    futures = []
    for s in samples:
        # explicit, unique keys: a re-submitted sweep never picks up stale
        # results, and a key names its sample in the dashboard and logs
        fut = client.submit(_timed_task, s, fmu_dir, stop_time, step, bound, key=f"flexcosim-sweep-{token}-{s.id}",
                            retries=retries, pure=False)
        by_key[fut.key] = s
        futures.append(fut)
    rows, times, pids = {}, {}, {}
    with _bar(len(samples), progress, f"sweep ({workers} workers)") as bar:
        for fut in as_completed(futures):
            s = by_key[fut.key]
            try:
                row, seconds, pid = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost sample is recorded, never fatal
                row, seconds, pid = _lost_row(s, exc), float("nan"), -1
            if s.id in rows:
                continue  # one result per sample, whatever the scheduler did
            rows[s.id], times[s.id], pids[s.id] = row, seconds, pid
            bar.update()
            if callback is not None:
                callback(row)
    wall = time.perf_counter() - started
    missing = [s.id for s in samples if s.id not in rows]
    if missing:
        raise RuntimeError(f"samples without a result: {missing}")
    return SweepResult([rows[s.id] for s in samples], wall, times, workers, 0.0, pids)


# ------------------------------------------------------------------ tables
def columns(rows: Sequence[Mapping[str, object]]) -> List[str]:
    """Column names in first-seen order."""
    names: List[str] = []
    for row in rows:
        names.extend(k for k in row if k not in names)
    return names


def _csv_cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest exact round trip
    return str(value)


def write_table(rows: Sequence[Mapping[str, object]], out: Path, name: str = "sweep") -> List[Path]:
    """``<name>.csv`` always, ``<name>.parquet`` too when pyarrow is installed.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = columns(rows)
    path = out / f"{name}.csv"
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(names)
        for row in rows:
            writer.writerow([_csv_cell(row.get(c)) for c in names])
    written = [path]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    table = pa.table({c: [row.get(c) for row in rows] for c in names})
    pq.write_table(table, out / f"{name}.parquet")
    written.append(out / f"{name}.parquet")
    return written


def same_rows(a: Sequence[Mapping[str, object]], b: Sequence[Mapping[str, object]]) -> bool:
    """Whether two tables are equal value for value (NaN equal to NaN)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x.keys() != y.keys():
            return False
        for k in x:
            u, v = x[k], y[k]
            if isinstance(u, float) and isinstance(v, float) and math.isnan(u) and math.isnan(v):
                continue
            if u != v:
                return False
    return True


# ---------------------------------------------------------------- analysis
def stability_boundary(rows: Sequence[Mapping[str, object]]) -> List[Dict[str, object]]:
    """Where tracking stays bounded along K, per controller and motor inertia.

    Returns
    -------
    list of dict
        ``controller``, ``J``, ``stable_from`` (smallest K from which every
        larger K of the grid is ``ok``, or None), ``unstable_below`` (the
        largest K below it that is not ``ok``, or None) and ``stable`` (the
        ``ok`` K values).
    """
    groups: Dict[tuple, list] = {}
    for row in rows:
        if row.get("kind") == "stiffness":
            groups.setdefault((row["controller"], row["J"]), []).append(row)
    out = []
    for (controller, J), mine in groups.items():
        mine = sorted(mine, key=lambda r: r["K"])
        stable_from = unstable_below = None
        for row in reversed(mine):
            if row["status"] != "ok":
                unstable_below = row["K"]
                break
            stable_from = row["K"]
        out.append({"controller": controller, "J": J, "stable_from": stable_from,
                    "unstable_below": unstable_below,
                    "stable": [r["K"] for r in mine if r["status"] == "ok"]})
    return out


def error_metric(stop_time: float) -> Tuple[str, str]:
    """``(metric, window)`` a sweep of horizon ``stop_time`` reports: over t >= 5 s, or the whole run.

    A horizon that ends before the metric window has no samples in it. Such a
    sweep (a quick try of a set-up) reports the whole run's error instead,
    said so in every label, rather than NaN or a refusal: ``flexcosim run``
    answers a short run the same way.
    """
    if stop_time > SETTLED_FROM:
        return "rms_e_settled", f"t >= {SETTLED_FROM:g} s"
    return "rms_e", f"whole run; the runs end before t = {SETTLED_FROM:g} s"


def spread(rows: Sequence[Mapping[str, object]], metric: str = "rms_e_settled") -> List[Dict[str, object]]:
    """Mean, std, min and max of a metric per controller and joint over the ``ok`` samples."""
    out = []
    for controller in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == controller]
        ok = [r for r in mine if r["status"] == "ok"]
        for i in (1, 2):
            x = np.array([r[f"{metric}_{i}"] for r in ok], dtype=float)
            stats = dict(mean=float(x.mean()), std=float(x.std(ddof=1)) if x.size > 1 else float("nan"),
                         min=float(x.min()), max=float(x.max())) if x.size else \
                dict(mean=float("nan"), std=float("nan"), min=float("nan"), max=float("nan"))
            out.append({"controller": controller, "joint": i, "metric": metric, "n_ok": len(ok),
                        "n": len(mine), **stats})
    return out


# ----------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_stiffness(rows: Sequence[Mapping[str, object]], out: Path, metric: str = "rms_e_settled") -> List[Path]:
    """RMS |e| over t >= 5 s (``metric="rms_e"``: the whole run) against K per controller (and J).

    An x marks a run that diverged.
    """
    plt = _plt()
    where = "t >= 5 s" if metric == "rms_e_settled" else "whole run"
    out = Path(out)
    groups: Dict[tuple, list] = {}
    for row in rows:
        groups.setdefault((row["controller"], row["J"]), []).append(row)
    several_j = len({j for _, j in groups}) > 1
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for n, ((controller, J), mine) in enumerate(groups.items()):
        mine = sorted(mine, key=lambda r: r["K"])
        label = f"{controller}, J = {J:g}" if several_j else controller
        color = f"C{n % 10}"
        for i, ax in enumerate(axes, start=1):
            # a horizon shorter than the settling time leaves NaN errors
            ok = [r for r in mine if r["status"] == "ok" and np.isfinite(r[f"{metric}_{i}"])]
            bad = [r for r in mine if r["status"] != "ok"]
            ax.plot([r["K"] for r in ok], [r[f"{metric}_{i}"] for r in ok], "o-", color=color,
                    ms=4, lw=1, label=label)
            if bad:
                # diverged runs have no settled error worth a y value: mark
                # them along the top edge instead, one row per line so that
                # controllers diverging at the same K stay visible
                ax.plot([r["K"] for r in bad], [0.97 - 0.04 * n] * len(bad), "x", color=color, ms=7,
                        transform=ax.get_xaxis_transform())
    for i, ax in enumerate(axes, start=1):
        ax.set_xscale("log")
        if any(np.isfinite(r[f"{metric}_{i}"]) and r[f"{metric}_{i}"] > 0 and r["status"] == "ok"
               for r in rows):
            ax.set_yscale("log")
        ax.set_xlabel("K [N.m/rad]")
        ax.set_ylabel(f"RMS |e{i}|, {where} [rad]")
        ax.grid(alpha=0.3, which="both")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8, loc="lower left")
    fig.suptitle("Stiffness sweep: tracking error (x: diverged)")
    fig.tight_layout()
    paths = [out / "rms_vs_K.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    if several_j:
        controllers = list(dict.fromkeys(c for c, _ in groups))
        fig, axes = plt.subplots(1, len(controllers), figsize=(5 * len(controllers), 4), squeeze=False)
        for ax, controller in zip(axes[0], controllers):
            mine = [r for r in rows if r["controller"] == controller]
            for status, marker, color in (("ok", "o", "C2"), (None, "x", "C3")):
                sel = [r for r in mine if (r["status"] == "ok") == (status == "ok")]
                ax.scatter([r["K"] for r in sel], [r["J"] for r in sel], marker=marker, c=color,
                           label="bounded" if status else "diverged")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("K [N.m/rad]")
            ax.set_ylabel("J [kg.m^2]")
            ax.set_title(controller)
            ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "stability_map.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def plot_robustness(rows: Sequence[Mapping[str, object]], out: Path, settled: bool = True) -> List[Path]:
    """Histograms of the Monte Carlo metrics (bounded runs) per joint and controller.

    The controllers of a panel share its bins; x ticks are few and without an
    offset (a narrow spread must not print ``0.02350.02375...`` or ``+1.45e2``),
    y ticks are whole sample counts. ``settled=False``: the errors over the
    whole run (a horizon that ends before t = 5 s).
    """
    plt = _plt()
    from matplotlib.ticker import MaxNLocator

    if settled:
        shown = (("rms_e_settled", "RMS |e|, t >= 5 s [rad]"), ("max_e_settled", "max |e|, t >= 5 s [rad]"),
                 ("peak_tau", "peak |tau| [N.m]"))
    else:
        shown = (("rms_e", "RMS |e|, whole run [rad]"), ("max_e", "max |e|, whole run [rad]"),
                 ("peak_tau", "peak |tau| [N.m]"))
    fig, axes = plt.subplots(2, len(shown), figsize=(12, 6))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    for i in (1, 2):
        for ax, (metric, label) in zip(axes[i - 1], shown):
            values = {c: [r[f"{metric}_{i}"] for r in rows if r["controller"] == c and r["status"] == "ok"
                          and np.isfinite(r[f"{metric}_{i}"])] for c in controllers}
            values = {c: x for c, x in values.items() if x}
            if values:
                bins = max(min(15, max(3, len(x) // 2)) for x in values.values())
                edges = np.histogram_bin_edges(np.concatenate(list(values.values())), bins=bins)
                for controller, x in values.items():
                    ax.hist(x, bins=edges, alpha=0.6, label=controller)
            ax.xaxis.set_major_locator(MaxNLocator(4))
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            ax.ticklabel_format(axis="x", style="plain", useOffset=False)
            ax.set_xlabel(f"joint {i}: {label}")
            ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("samples")
    axes[1][0].set_ylabel("samples")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Monte Carlo over l, m within +-{SPREAD:.0%} of nominal")
    fig.tight_layout()
    path = Path(out) / "histograms.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def plot_payload(rows: Sequence[Mapping[str, object]], out: Path, robot: str,
                 metric: str = "rms_e_settled") -> List[Path]:
    """Worst joint's RMS |e| over t >= 5 s (``metric="rms_e"``: the whole run) against payload.

    A line per stiffness factor, a panel per controller.
    """
    plt = _plt()
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scales = sorted({r["k_scale"] for r in rows})
    fig, axes = plt.subplots(1, len(controllers), figsize=(5 * len(controllers), 4), squeeze=False, sharey=True)
    for ax, controller in zip(axes[0], controllers):
        for n, f in enumerate(scales):
            mine = sorted((r for r in rows if r["controller"] == controller and r["k_scale"] == f),
                          key=lambda r: r["payload"])
            ok = [r for r in mine if r["status"] == "ok" and np.isfinite(worst_joint(r, metric))]
            ax.plot([r["payload"] for r in ok], [worst_joint(r, metric) for r in ok], "o-", color=f"C{n}", ms=4,
                    lw=1, label=f"K x {f:.3g}")
            bad = [r for r in mine if r["status"] != "ok"]
            if bad:
                ax.plot([r["payload"] for r in bad], [0.97 - 0.04 * n] * len(bad), "x", color=f"C{n}", ms=7,
                        transform=ax.get_xaxis_transform())
        ax.set_title(controller)
        ax.set_xlabel("payload [kg]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"worst joint's RMS |e|, {'t >= 5 s' if metric == 'rms_e_settled' else 'whole run'} [rad]")
    if axes[0][0].get_legend_handles_labels()[0]:
        axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{robot}: payload and joint stiffness (x: diverged)")
    fig.tight_layout()
    path = Path(out) / "rms_vs_payload.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def worst_joint(row: Mapping[str, object], metric: str = "rms_e_settled") -> float:
    """Largest ``<metric>_<i>`` of a row over its joints (NaN if one is NaN)."""
    values = [float(v) for k, v in row.items() if k.startswith(metric + "_") and k[len(metric) + 1:].isdigit()]
    return max(values) if values and all(np.isfinite(values)) else float("nan")


# ----------------------------------------------------------------- summary
def summary(kind: str, result: SweepResult, stop_time: float, step: float) -> Dict[str, object]:
    """Counts, timing and the kind's figures of merit, JSON-ready."""
    rows = result.rows
    counts: Dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    out: Dict[str, object] = {
        "kind": kind, "samples": len(rows), "status": counts, "stop_time": stop_time, "step": step,
        "workers": result.workers, "wall_time_s": round(result.wall_time, 3),
        "busy_time_s": round(result.busy_time, 3), "startup_time_s": round(result.startup_time, 3),
    }
    metric, window = error_metric(stop_time)
    if kind in ("robustness", "payload"):
        out["error_window"] = window
    if kind == "stiffness":
        out["stability"] = stability_boundary(rows)
    elif kind == "robustness":
        out["spread"] = spread(rows, metric)
    elif kind == "payload":
        out[f"worst_joint_{metric}"] = [
            {"controller": r["controller"], "payload": r["payload"], "k_scale": r["k_scale"],
             "status": r["status"], "rms": worst_joint(r, metric)} for r in rows]
    return out


def _ratio(x) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}x"


def format_summary(info: Mapping[str, object]) -> str:
    """Human-readable lines of :func:`summary`."""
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
    for b in info.get("stability", []):
        if b["stable_from"] is None:
            text = "diverges over the whole grid"
        elif b["unstable_below"] is None:
            text = f"bounded over the whole grid (K >= {b['stable_from']:.4g})"
        else:
            text = (f"bounded for K >= {b['stable_from']:.4g} N.m/rad, diverges at K = "
                    f"{b['unstable_below']:.4g}")
        lines.append(f"  {b['controller']}, J = {b['J']:g}: {text}")
    window = info.get("error_window", f"t >= {SETTLED_FROM:g} s")
    for s in info.get("spread", []):
        head = f"  {s['controller']} joint {s['joint']}: RMS |e| ({window})"
        bounded = f"({s['n_ok']}/{s['n']} bounded)"
        if not s["n_ok"]:
            lines.append(f"{head}: no bounded run {bounded}")
        elif s["n_ok"] == 1:
            lines.append(f"{head} {s['mean']:.4g} rad {bounded}")
        else:
            lines.append(f"{head} mean {s['mean']:.4g}, std {s['std']:.3g}, min {s['min']:.4g}, "
                         f"max {s['max']:.4g} rad {bounded}")
    for r in info.get("worst_joint_rms_e_settled", info.get("worst_joint_rms_e", [])):
        value = "diverged" if r["status"] != "ok" else f"worst joint's RMS |e| ({window}) {r['rms']:.4g} rad"
        lines.append(f"  {r['controller']}, payload {r['payload']:g} kg, K x {r['k_scale']:.3g}: {value}")
    for n, c in enumerate(info.get("best", []), start=1):
        settings = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                             for k, v in c.items()
                             if k not in ("config", "score", "held_out", "effort", "learning", "admissible"))
        lines.append(f"  #{n} {c['config']}{'' if c['admissible'] else ' (not admissible)'}: error "
                     f"{_ratio(c['score'])} of PD's on {', '.join(info['select'])}, {_ratio(c['held_out'])} "
                     f"held out; effort {_ratio(c['effort'])}; {settings}")
    for s in info.get("speedup", []):
        lines.append(f"  speed-up {s['workers']} vs 1 worker: {s['speedup']:.2f}x "
                     f"({s['wall_time_1_s']:.1f} s -> {s['wall_time_s']:.1f} s; {s['cpus']} CPUs, load "
                     f"average {s['load_average']:.2f} before; tables "
                     f"{'identical' if s['same_table'] else 'DIFFERENT'})")
    return "\n".join(lines)


def sweep(kind: str, out, fmu_dir, samples: Optional[int] = None, seed: int = 0,
          controllers: Optional[Sequence[str]] = None, inertias: Optional[Sequence[float]] = None,
          stop_time: Optional[float] = None, step: float = sc.STEP, workers: Optional[int] = None,
          scheduler: Optional[str] = None, speedup: bool = False, progress: bool = True,
          k_range: Tuple[float, float] = K_RANGE, plants: Optional[Sequence[str]] = None,
          select: Optional[Sequence[str]] = None, grid: Optional[Mapping[str, Sequence]] = None,
          base: str = "composite", periods: Optional[int] = None,
          overrides: Optional[Mapping[str, object]] = None, resume: bool = False,
          arm=None, payloads: Optional[Sequence[float]] = None,
          k_scales: Optional[Sequence[float]] = None, reference: Optional[str] = None) -> Dict[str, object]:
    """A whole sweep: samples, runs, table, figures and ``summary.json`` in ``out``.

    Parameters
    ----------
    kind : {"robustness", "stiffness", "gains", "payload"}
    out : path-like
        Output folder.
    fmu_dir : path-like
        Folder of the built FMUs.
    samples, seed, controllers, inertias, k_range
        See :func:`make_samples`; for ``gains``, ``samples`` and ``seed`` are
        the number and seed of the random configurations.
    stop_time : float, optional
        Horizon [s] (default 40 s; ``gains`` runs ``periods`` periods instead).
    step : float
    workers, scheduler
        See :func:`run_sweep`.
    speedup : bool, default False
        First run the same sweep on one worker, then on ``workers`` (which
        must be > 1), record both wall times and check the tables agree.
    progress : bool
    plants, select, grid, base, periods
        The gains study (:mod:`cosim.experiments.gains`): plants run, plants
        the configurations are ranked on, a grid of settings instead of
        random draws, the preset the settings modify, periods per run.
    overrides : dict, optional
        ``{"plant.K[1]": 300, "ctrl.k": 0.01}`` applied to every sample.
    resume : bool, default False
        Keep the rows of an earlier, interrupted run of the same sweep in
        ``out`` (its ``rows.jsonl``) and run only the samples it lacks. A row
        is kept only if it is of the same sample (id, kind, controller and
        values); rows of samples not in this sweep are dropped, so a resumed
        sweep with fewer ``samples`` is the first configurations of the
        larger one.
    arm, payloads, k_scales
        The robot sweep (``payload``): the robot
        (:func:`cosim.experiments.arms.arm`), payload masses [kg] and factors on
        its joint stiffness (:func:`payload_samples`).
    reference : str, optional
        A user's reference for every run (:attr:`Sample.trajectory`); the gains study's
        periods are then that reference's (20 s if it has none).

    Returns
    -------
    dict
        The summary (also written to ``summary.json``).
    """
    from . import gains as gs
    from .learning import horizon

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if kind == "gains":
        if controllers or inertias:
            raise ValueError("the gains study takes --base (the preset it varies), not --controller/--inertia")
        if stop_time is not None:
            raise ValueError("the gains study runs whole periods: give --periods, not --stop-time")
        periods = gs.DEFAULT_PERIODS if periods is None else periods
        stop_time = horizon(periods)
        plants = list(plants or gs.DEFAULT_PLANTS)
        select = list(select or [p for p in gs.DEFAULT_SELECT if p in plants] or plants[:1])
        unknown = [p for p in select if p not in plants]
        if unknown:
            raise ValueError(f"selection plants {unknown} are not among the plants run {plants}")
        todo = gs.gains_samples(gs.configurations(samples, seed, grid), plants, base)
    elif kind == "payload":
        if plants or select or grid or periods is not None or inertias:
            raise ValueError("--plant, --select, --grid, --periods and --inertia do not apply to the payload sweep")
        stop_time = sc.STOP_TIME if stop_time is None else stop_time
        if arm is None:
            raise ValueError("the payload sweep is for a robot: give --robot (ur5, panda or a URDF file)")
        todo = payload_samples(arm, PAYLOADS if payloads is None else payloads,
                               K_SCALES if k_scales is None else k_scales,
                               controllers or DEFAULT_CONTROLLERS["payload"])
    else:
        if plants or select or grid or periods is not None:
            raise ValueError("--plant, --select, --grid and --periods belong to the gains study")
        if arm is not None and not arm.is_paper:
            raise ValueError(f"the {kind} sweep varies the paper's arm; on a robot, sweep payload")
        stop_time = sc.STOP_TIME if stop_time is None else stop_time
        todo = make_samples(kind, samples, seed, controllers, inertias, k_range)
    if overrides and kind == "gains":
        clash = gs.override_clash(overrides, grid)
        if clash:
            raise ValueError(clash)
        pd_only = gs.baseline_overrides(overrides)
        todo = [s.with_overrides(pd_only if s.controller == gs.BASELINE else overrides) for s in todo]
    elif overrides:
        todo = [s.with_overrides(overrides) for s in todo]
    if reference is not None:
        from .references import parse_reference

        ref = parse_reference(reference, len(_joints(todo[0])) if todo else 2)
        if kind == "gains" and ref.period is not None:
            stop_time = horizon(periods) * ref.period / PERIOD
        if ref.end_time() < stop_time:
            raise ValueError(f"the reference ends at t = {ref.end_time():g} s, the runs need {stop_time:g} s")
        todo = [dataclasses.replace(s, trajectory=reference) for s in todo]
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
    done = resumed_rows(out / "rows.jsonl", todo, header) if resume else {}
    # each row as it arrives, one JSON line: a sweep stopped half-way keeps what it had
    with open(out / "rows.jsonl", "w") as partial:
        def keep(row):
            partial.write(json.dumps(strict(row), allow_nan=False) + "\n")
            partial.flush()

        keep(header)

        for row in done.values():
            keep(row)
        missing = [s for s in todo if s.id not in done]
        if missing:
            result = run_sweep(missing, fmu_dir, stop_time, step, workers=workers, scheduler=scheduler,
                               progress=progress, callback=keep)
        else:
            result = SweepResult([], 0.0)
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
    ranked = None
    if kind == "gains":
        gs.add_ratios(result.rows)
        ranked = gs.rank(result.rows, select)
    files = write_table(result.rows, out)
    metric, _ = error_metric(stop_time)
    if kind == "stiffness":
        files += plot_stiffness(result.rows, out, metric)
    elif kind == "payload":
        files += plot_payload(result.rows, out, arm.name, metric)
    elif kind == "gains":
        files += gs.plot_settings(result.rows, out)
        files += gs.write_best(ranked, out, select, plants, base, periods)
    else:
        files += plot_robustness(result.rows, out, settled=metric == "rms_e_settled")
    info = summary(kind, result, stop_time, step)
    info["resumed"] = len(done)
    if ranked is not None:
        info.update(base=base, periods=periods, plants=plants, select=select,
                    best=[{k: v for k, v in c.items() if k != "plants"} for c in ranked[:5]])
    if speed:
        info["speedup"] = speed
    info["files"] = [p.name for p in files]
    write_json(out / "summary.json", info)
    return info
