"""Where the tasks of a study run: in this process, on a local dask cluster or on a scheduler.

A *task* is one call ``function(task, *args)`` of a pure function: the same
task gives the same row wherever and however often it runs. That is what
makes the distributed run safe: when a worker process dies, the scheduler
runs its tasks again elsewhere, and the row of a task is kept once, keyed by
the task's ``key``. Every sweep kind, ``flexcosim learn`` and the long-run
study run their tasks through :func:`run_tasks`.

Three places, chosen by ``workers`` and ``scheduler``:

``workers=0``
    serially in this process (the reference for determinism);
``workers=n``
    a new :func:`local_cluster` of ``n`` single-threaded worker processes
    (default: one per CPU), closed at the end;
``scheduler=ADDRESS``
    the workers of an existing dask scheduler.

Closing a cluster is noisy in dask.distributed: a worker whose scheduler
closed first logs a ``CommClosedError`` traceback from its heartbeat, a nanny
warns that it killed a worker slow to stop. Neither says anything about the
study, so distributed's loggers are silenced while our own client and
cluster close (and only then: what goes wrong in a task comes back as that
task's row, see ``lost``).
"""
from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable, Dict, Hashable, List, Optional, Sequence, Tuple

Row = Dict[str, object]


@dataclass
class Outcome:
    """What :func:`run_tasks` returns.

    ``rows`` holds one row per task in the order the tasks were given;
    ``wall_time`` [s] runs from the first task submitted to the last row
    (cluster start-up excluded, it is ``startup_time``); ``task_times`` and
    ``pids`` map a task's key to the seconds of its (last) run and to the
    process that made its row (-1 if none did); ``workers`` counts the worker
    processes (0: serial in this process).
    """

    rows: List[Row]
    wall_time: float
    task_times: Dict[Hashable, float] = field(default_factory=dict)
    workers: int = 0
    startup_time: float = 0.0
    pids: Dict[Hashable, int] = field(default_factory=dict)

    @property
    def busy_time(self) -> float:
        """Sum of the task times [s]."""
        return float(sum(self.task_times.values()))


def run_tasks(function: Callable[..., Row], tasks: Sequence, args: tuple = (), *,
              workers: Optional[int] = None, scheduler: Optional[str] = None, client=None,
              progress: bool = True, desc: str = "sweep", retries: int = 2,
              callback: Optional[Callable[[Row], None]] = None,
              lost: Optional[Callable[[object, BaseException], Row]] = None,
              teardown: Optional[Callable[[], object]] = None) -> Outcome:
    """The row of ``function(task, *args)`` for every task, in the place ``workers``/``scheduler`` say.

    Parameters
    ----------
    function : callable
        A module-level function (workers import it by name) of a task and
        ``args`` returning the task's row.
    tasks : sequence
        Each has a hashable ``key``, unique among them.
    args : tuple
        The same further arguments for every task.
    workers : int, optional
        0 runs in this process; otherwise the size of a new local cluster
        (default: the number of CPUs). Ignored with ``scheduler`` or ``client``.
    scheduler : str, optional
        Address of an existing dask scheduler.
    client : distributed.Client, optional
        An existing client (neither started nor closed here).
    progress : bool
        A tqdm bar over the tasks, labelled ``desc``.
    retries : int
        Re-runs of a task that raised. Tasks lost with a dying worker are
        re-run by the scheduler regardless (up to its ``allowed-failures``).
    callback : callable, optional
        Called with each row as it arrives (a journal keeps it).
    lost : callable, optional
        ``lost(task, error)``: the row of a task that still raised on a
        worker; without it the error is raised here.
    teardown : callable, optional
        Run after the tasks in this process (serial) or on every worker of a
        local cluster before it closes: a process cache's release.

    Returns
    -------
    Outcome
    """
    tasks = list(tasks)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("task keys must be unique")
    if workers == 0 and scheduler is None and client is None:
        return _run_serial(function, tasks, args, progress, desc, callback, teardown)

    from distributed import Client

    # closed in reverse: the workers tidied and silenced, then the client, then the cluster
    with contextlib.ExitStack() as stack:
        started = time.perf_counter()
        if client is None:
            if scheduler is not None:
                client = Client(scheduler)
                stack.callback(_close_quietly, client)
            else:
                n = workers if workers is not None else (os.cpu_count() or 1)
                cluster = stack.enter_context(local_cluster(n))
                client = Client(cluster)
                stack.callback(_close_quietly, client)
                # our workers only: a user's scheduler's workers log where their owner chose
                stack.callback(_run_on_workers, client, quiet_logs)
                if teardown is not None:
                    stack.callback(_run_on_workers, client, teardown)
        startup = time.perf_counter() - started
        outcome = _run_distributed(client, function, tasks, args, progress, desc, retries, callback, lost)
        outcome.startup_time = startup
        return outcome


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
            # only processes give parallel co-simulations. No dashboard; the
            # scheduler's HTTP server (health checks) takes a free port rather
            # than warn that 8787 is taken by another cluster.
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
        try:
            yield cluster
        finally:
            levels = quiet_logs()
            try:
                cluster.close()
            finally:
                restore_logs(levels)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


#: The loggers of dask.distributed and of the tornado server under it.
_NOISY = ("distributed", "tornado")


def quiet_logs() -> Dict[str, int]:
    """Silence distributed's and tornado's loggers in this process; returns their levels before.

    Every logger of those trees is set, not only the roots: a child with a
    level of its own (``distributed.client``) would still reach the root's
    handler.
    """
    names = [n for n in logging.Logger.manager.loggerDict if n.split(".", 1)[0] in _NOISY] + list(_NOISY)
    levels = {}
    for name in dict.fromkeys(names):
        logger = logging.getLogger(name)
        levels[name] = logger.level
        logger.setLevel(logging.CRITICAL + 1)
    return levels


def restore_logs(levels: Dict[str, int]) -> None:
    """The loggers' ``levels`` again, as :func:`quiet_logs` returned them."""
    for name, level in levels.items():
        logging.getLogger(name).setLevel(level)


def _close_quietly(client) -> None:
    """Close ``client`` with distributed's loggers silenced here."""
    levels = quiet_logs()
    try:
        client.close()
    finally:
        restore_logs(levels)


def _run_on_workers(client, function: Callable[[], object]) -> None:
    """``function()`` on every worker that still answers."""
    try:
        client.run(function)
    except Exception:  # noqa: BLE001 - a dead worker has nothing left to tidy or to say
        pass


def _timed(function: Callable[..., Row], task, args: tuple) -> Tuple[Row, float, int]:
    """``(row, seconds, pid)``: timing kept out of the row so tables compare exactly."""
    started = time.perf_counter()
    row = function(task, *args)
    return row, time.perf_counter() - started, os.getpid()


def _bar(total: int, progress: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=not progress, dynamic_ncols=True)


def _run_serial(function, tasks, args, progress, desc, callback, teardown) -> Outcome:
    rows, times, pids = {}, {}, {}
    started = time.perf_counter()
    try:
        with _bar(len(tasks), progress, f"{desc} (serial)") as bar:
            for task in tasks:
                row, seconds, pid = _timed(function, task, args)
                rows[task.key], times[task.key], pids[task.key] = row, seconds, pid
                # kept before it is counted: a row the bar shows is never lost to an interrupt
                if callback is not None:
                    callback(row)
                bar.update()
    finally:
        if teardown is not None:
            teardown()
    return Outcome([rows[t.key] for t in tasks], time.perf_counter() - started, times, 0, 0.0, pids)


def _run_distributed(client, function, tasks, args, progress, desc, retries, callback, lost) -> Outcome:
    from distributed import as_completed

    by_key = {}
    token = uuid.uuid4().hex[:10]
    workers = len(client.scheduler_info().get("workers", {}))
    started = time.perf_counter()
    futures = []
    for task in tasks:
        # explicit, unique keys: a re-submitted run never picks up stale
        # results, and a key names its task in the dashboard and logs
        fut = client.submit(_timed, function, task, args, key=f"flexcosim-{desc.replace(' ', '-')}-{token}-{task.key}",
                            retries=retries, pure=False)
        by_key[fut.key] = task
        futures.append(fut)
    rows, times, pids = {}, {}, {}
    with _bar(len(tasks), progress, f"{desc} ({workers} workers)") as bar:
        for fut in as_completed(futures):
            task = by_key[fut.key]
            try:
                row, seconds, pid = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost task is recorded, never fatal
                if lost is None:
                    raise
                row, seconds, pid = lost(task, exc), float("nan"), -1
            if task.key in rows:
                continue  # one row per task, whatever the scheduler did
            rows[task.key], times[task.key], pids[task.key] = row, seconds, pid
            if callback is not None:
                callback(row)
            bar.update()
    wall = time.perf_counter() - started
    missing = [t.key for t in tasks if t.key not in rows]
    if missing:
        raise RuntimeError(f"tasks without a row: {missing}")
    return Outcome([rows[t.key] for t in tasks], wall, times, workers, 0.0, pids)
