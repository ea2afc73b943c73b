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

What a task cannot make a row of, it gets a row of from ``lost`` with one of
the statuses of :data:`LOST_STATUSES`: ``error`` (it raised on every try),
``crashed`` (every worker that ran it died: a segfault in an FMU, say) and
``timed out`` (it ran longer than ``task_timeout``; the worker running it is
stopped, its nanny starts a fresh one). A task whose worker died under it and
that then made its row on another worker is counted in
:attr:`Outcome.reruns`. An interruption (SIGINT, or SIGTERM turned into an
exception by the command) cancels every pending task and closes our client
and cluster, with their workers, before it goes on up.

The files of a study's tasks (its FMUs) reach the workers through dask
(``plugins``, :class:`cosim.experiments.workerplugins.Shipment`), so the workers
of a scheduler need not see the client's disk.
"""
from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable, Dict, Hashable, List, Mapping, Optional, Sequence, Tuple

Row = Dict[str, object]


#: Status of a task's row that ``lost`` made: the task raised on every try.
ERROR = "error"
#: ... every worker that ran it died (a crash in native code, a killed process).
CRASHED = "crashed"
#: ... it ran past ``task_timeout``.
TIMED_OUT = "timed out"
LOST_STATUSES = (ERROR, CRASHED, TIMED_OUT)
#: The topic of the scheduler's event log on which a task's watchdog says it timed out.
TIMEOUT_TOPIC = "flexcosim-task-timeout"
#: Seconds a timed-out worker waits for the scheduler to acknowledge its word before it exits.
_TIMEOUT_GRACE = 10.0
#: Exit status of a worker process stopped by a task's watchdog.
TIMEOUT_EXIT = 75


class TaskCrashed(RuntimeError):
    """Every worker that ran the task died while running it."""

    status = CRASHED


class TaskTimedOut(RuntimeError):
    """The task ran longer than its timeout; the worker running it was stopped."""

    status = TIMED_OUT


@dataclass
class Outcome:
    """What :func:`run_tasks` returns.

    ``rows`` holds one row per task in the order the tasks were given;
    ``wall_time`` [s] runs from the first task submitted to the last row
    (cluster start-up excluded, it is ``startup_time``); ``task_times`` and
    ``pids`` map a task's key to the seconds of its (last) run and to the
    process that made its row (-1 if none did); ``workers`` counts the worker
    processes (0: serial in this process); ``reruns`` maps the key of a task
    that made its row after a worker died under it to the number of such
    deaths (as the scheduler counted them).
    """

    rows: List[Row]
    wall_time: float
    task_times: Dict[Hashable, float] = field(default_factory=dict)
    workers: int = 0
    startup_time: float = 0.0
    pids: Dict[Hashable, int] = field(default_factory=dict)
    reruns: Dict[Hashable, int] = field(default_factory=dict)

    @property
    def busy_time(self) -> float:
        """Sum of the task times [s] (of the tasks that made their row: a lost one has none)."""
        return float(sum(t for t in self.task_times.values() if t == t))


def run_tasks(function: Callable[..., Row], tasks: Sequence, args: tuple = (), *,
              workers: Optional[int] = None, scheduler: Optional[str] = None, client=None,
              progress: bool = True, desc: str = "sweep", retries: int = 2,
              callback: Optional[Callable[[Row], None]] = None,
              lost: Optional[Callable[[object, BaseException], Row]] = None,
              teardown: Optional[Callable[[], object]] = None, plugins: Sequence = (),
              task_timeout: Optional[float] = None) -> Outcome:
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
        ``lost(task, error)``: the row of a task that made none on the
        workers; ``error`` is what it raised, a :class:`TaskCrashed` or a
        :class:`TaskTimedOut` (their ``status`` says which of
        :data:`LOST_STATUSES` the row is). Without it the error is raised here.
    teardown : callable, optional
        Run after the tasks in this process (serial), or on every worker of
        our local cluster or of ``scheduler`` when the tasks are done: a
        process cache's release.
    plugins : sequence of distributed.WorkerPlugin
        Registered on the cluster before the first task (an idempotent one
        once per cluster), such as the :class:`~cosim.experiments.workerplugins.Shipment`
        of the tasks' files; unregistered at the end on a ``scheduler``'s
        workers (those of a ``client`` keep them, those of our own cluster
        close).
    task_timeout : float, optional
        Seconds [s] a task may run on a worker before the worker is stopped
        and the task's row is ``lost``'s with a :class:`TaskTimedOut`
        (default: no limit). A task cannot be stopped in this process, so
        with ``workers=0`` a timeout is a ValueError.

    Returns
    -------
    Outcome
    """
    tasks = list(tasks)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("task keys must be unique")
    if task_timeout is not None and not task_timeout > 0:
        raise ValueError(f"task timeout {task_timeout!r}: must be > 0 seconds")
    if workers == 0 and scheduler is None and client is None:
        if task_timeout is not None:
            raise ValueError("a task timeout needs workers: a run that hangs cannot be stopped in this process")
        return _run_serial(function, tasks, args, progress, desc, callback, teardown)

    from distributed import Client

    # closed in reverse: the client, then the cluster, then the loggers as they were
    with contextlib.ExitStack() as stack:
        # on the way out after an interrupt, distributed's loggers here stay
        # silent: workers dying of the group's signal are no news
        silenced: Dict[str, int] = {}
        stack.callback(restore_logs, silenced)  # last, after the cluster closed
        started = time.perf_counter()
        ours = client is None
        if ours:
            if scheduler is not None:
                client = Client(scheduler)
                stack.callback(_close_quietly, client)
            else:
                from .workerplugins import IgnoreInterrupts

                n = workers if workers is not None else (os.cpu_count() or 1)
                cluster = stack.enter_context(local_cluster(n))
                client = Client(cluster)
                stack.callback(_close_quietly, client)
                client.register_plugin(IgnoreInterrupts())
        for plugin in plugins:
            client.register_plugin(plugin)
            if ours and scheduler is not None:
                stack.callback(_unregister, client, plugin.name)
        startup = time.perf_counter() - started
        try:
            outcome = _run_distributed(client, function, tasks, args, progress, desc, retries, callback, lost,
                                       task_timeout)
        except BaseException:
            silenced.update(quiet_logs())
            raise
        outcome.startup_time = startup
        if ours:
            # only after every task ended: a task still running after an
            # interruption must not have its master closed under it
            if teardown is not None:
                _run_on_workers(client, teardown)
            if scheduler is None:
                # our workers only: a user's scheduler's workers log where their owner chose
                _run_on_workers(client, quiet_logs)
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

    When the body raises (an interrupt), the worker processes are killed
    before the cluster closes, rather than left to finish their tasks.

    Yields
    ------
    distributed.LocalCluster
    """
    import dask
    from distributed import LocalCluster

    scratch = tempfile.mkdtemp(prefix="flexcosim_dask_")
    try:
        # read when the scheduler and the nannies start; a nanny hands its
        # folder on to the workers it (re)starts. One task at a time per
        # worker (none queued there besides), so that the tasks the scheduler
        # counts as lost with a dying worker are those it was running.
        with dask.config.set({"temporary-directory": scratch, "distributed.scheduler.worker-saturation": 1.0}):
            # one thread per process: the FMUs run Python under the GIL, so
            # only processes give parallel co-simulations. No dashboard; the
            # scheduler's HTTP server (health checks) takes a free port rather
            # than warn that 8787 is taken by another cluster.
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
        interrupted = False
        try:
            yield cluster
        except BaseException:
            interrupted = True
            raise
        finally:
            levels = quiet_logs()
            try:
                if interrupted:
                    # a worker asked to close first finishes its running task (a
                    # whole co-simulation) or waits out the nanny's timeout; what
                    # it would compute is not wanted any more
                    _kill_workers(cluster)
                cluster.close()
            finally:
                restore_logs(levels)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _kill_workers(cluster) -> None:
    """SIGKILL to the worker processes of our ``cluster`` (their nannies then close at once)."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(nanny, "pid", None)
        if pid:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)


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


def _unregister(client, name: str) -> None:
    """Unregister the worker plugin ``name`` (its teardown removes what it left on the workers)."""
    try:
        client.unregister_worker_plugin(name)
    except Exception:  # noqa: BLE001 - a scheduler gone or a plugin already removed leaves nothing to do
        pass


def _timed(function: Callable[..., Row], task, args: tuple, timeout: Optional[float] = None
           ) -> Tuple[Row, float, int]:
    """``(row, seconds, pid)``: timing kept out of the row so tables compare exactly.

    With ``timeout`` (on a dask worker), a watchdog thread stops the worker
    process if the call has not returned after ``timeout`` seconds, once it
    has told the scheduler (:data:`TIMEOUT_TOPIC`): a thread stuck in an FMU
    cannot be stopped otherwise, and a worker whose only thread is stuck is
    lost to the cluster anyway.
    """
    watchdog = None if timeout is None else _watchdog(timeout)
    started = time.perf_counter()
    try:
        row = function(task, *args)
    finally:
        if watchdog is not None:
            watchdog.cancel()
    return row, time.perf_counter() - started, os.getpid()


def _watchdog(timeout: float) -> threading.Timer:
    """A started timer that, after ``timeout`` s, reports this worker's current task and ends the process."""
    from distributed import get_worker

    worker = get_worker()
    key = worker.get_current_task()
    scheduler, connection_args = worker.scheduler.address, worker.connection_args
    word = {"key": key, "timeout": timeout, "pid": os.getpid(), "worker": worker.address}

    def expire():
        _tell_scheduler(scheduler, connection_args, word)
        os._exit(TIMEOUT_EXIT)  # no clean-up: the task's thread holds what it holds

    timer = threading.Timer(timeout, expire)
    timer.daemon = True
    timer.start()
    return timer


def _tell_scheduler(address: str, connection_args: dict, word: dict) -> None:
    """Log ``word`` on the scheduler at ``address`` under :data:`TIMEOUT_TOPIC`; return once it is recorded.

    The word goes over a connection of the calling thread's own, and this
    returns only when the scheduler has answered (or after
    :data:`_TIMEOUT_GRACE` s, or when it cannot be reached): handed to the
    worker's event loop instead, it would wait behind whatever keeps that
    loop busy, and the process would end before the word left it. The
    scheduler would then know only that the worker died, run the task again
    on a fresh one, and after ``allowed-failures`` such deaths give it up as
    a crash (``KilledWorker``): a timed-out task reported as ``crashed``.
    """
    import asyncio

    from distributed.core import rpc

    async def tell():
        async with rpc(address, connection_args=connection_args) as scheduler:
            await scheduler.log_event(topic=TIMEOUT_TOPIC, msg=word)

    try:
        asyncio.run(asyncio.wait_for(tell(), _TIMEOUT_GRACE))
    except Exception:  # noqa: BLE001 - no scheduler to tell: the task's row is then a crash's
        pass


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


#: Seconds between two looks at the scheduler's word of timed-out tasks.
_POLL = 0.5


def _run_distributed(client, function, tasks, args, progress, desc, retries, callback, lost,
                     timeout=None) -> Outcome:
    from distributed import KilledWorker, wait

    by_key = {}
    token = uuid.uuid4().hex[:10]
    workers = len(client.scheduler_info().get("workers", {}))
    started = time.perf_counter()
    futures = []
    rows, times, pids, reruns = {}, {}, {}, {}
    pending = set()
    try:
        for task in tasks:
            # explicit, unique keys: a re-submitted run never picks up stale
            # results, and a key names its task in the dashboard and logs
            fut = client.submit(_timed, function, task, args, timeout,
                                key=f"flexcosim-{desc.replace(' ', '-')}-{token}-{task.key}",
                                retries=retries, pure=False)
            by_key[fut.key] = task
            futures.append(fut)
        pending = set(futures)

        def keep(task, row, seconds, pid):
            if task.key in rows:
                return  # one row per task, whatever the scheduler did
            rows[task.key], times[task.key], pids[task.key] = row, seconds, pid
            if callback is not None:
                callback(row)
            bar.update()

        with _bar(len(tasks), progress, f"{desc} ({workers} workers)") as bar:
            while pending:
                try:
                    done, pending = wait(pending, timeout=None if timeout is None else _POLL,
                                         return_when="FIRST_COMPLETED")
                except TimeoutError:
                    done = set()
                for fut in done:
                    task = by_key[fut.key]
                    try:
                        row, seconds, pid = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a lost task is recorded, never fatal
                        if isinstance(exc, KilledWorker):
                            # the word of a watchdog can reach us after the last of its
                            # workers' deaths: those deaths were its timeouts, not crashes
                            if timeout is not None and fut.key in _timed_out(client, {fut.key: task}):
                                exc = _timeout_error(timeout)
                            else:
                                exc = TaskCrashed(f"each of the {exc.allowed_failures + 1} workers that ran it "
                                                  "died while running it (a crash in native code, such as an "
                                                  "FMU's, or a killed process)")
                        if lost is None:
                            raise exc
                        row, seconds, pid = lost(task, exc), float("nan"), -1
                    keep(task, row, seconds, pid)
                if done:
                    reruns.update(_reruns(client, {f.key: by_key[f.key].key for f in done if f.status == "finished"}))
                    # a result kept on a worker that then dies would be computed again
                    for fut in done:
                        fut.release()
                if timeout is not None and pending:
                    gone = _timed_out(client, by_key)
                    expired = [f for f in pending if f.key in gone]
                    if expired:
                        client.cancel(expired)
                        pending.difference_update(expired)
                    for fut in expired:
                        error = _timeout_error(timeout)
                        if lost is None:
                            raise error
                        keep(by_key[fut.key], lost(by_key[fut.key], error), float("nan"), -1)
    except BaseException:
        # interrupted (or a task's error raised): nothing more is to run
        _cancel_quietly(client, list(pending))
        raise
    wall = time.perf_counter() - started
    missing = [t.key for t in tasks if t.key not in rows]
    if missing:
        raise RuntimeError(f"tasks without a row: {missing}")
    return Outcome([rows[t.key] for t in tasks], wall, times, workers, 0.0, pids, reruns)


def _timeout_error(timeout: float) -> TaskTimedOut:
    """The error a task past its ``timeout`` [s] is lost with."""
    return TaskTimedOut(f"no row within the task timeout of {timeout:g} s; the worker running it was stopped")


def _timed_out(client, by_key: Mapping[str, object]) -> set:
    """The keys among ``by_key`` whose watchdog told the scheduler they timed out."""
    try:
        events = client.get_events(TIMEOUT_TOPIC)
    except Exception:  # noqa: BLE001 - no word this time; the next look asks again
        return set()
    return {msg.get("key") for _, msg in events if isinstance(msg, dict) and msg.get("key") in by_key}


def _suspicious(keys, dask_scheduler=None) -> Dict[str, int]:
    """On the scheduler: how many workers died while running each of ``keys`` (those with any)."""
    tasks = dask_scheduler.tasks
    return {k: tasks[k].suspicious for k in keys if k in tasks and tasks[k].suspicious}


def _reruns(client, keys: Mapping[str, Hashable]) -> Dict[Hashable, int]:
    """``{task key: deaths}`` of the finished futures ``keys`` (future key -> task key, still held) that
    a dying worker made run again; empty if the scheduler does not say."""
    if not keys:
        return {}
    try:
        counts = client.run_on_scheduler(_suspicious, list(keys))
    except Exception:  # noqa: BLE001 - a scheduler that refuses run_on_scheduler: the rows are what counts
        return {}
    return {keys[k]: n for k, n in counts.items()}


def _cancel_quietly(client, futures) -> None:
    """Cancel ``futures``, distributed's loggers silenced, whatever state the client is in."""
    if not futures:
        return
    levels = quiet_logs()
    try:
        client.cancel(futures)
    except BaseException:  # noqa: BLE001 - a second interrupt or a closed client: closing follows anyway
        pass
    finally:
        restore_logs(levels)
