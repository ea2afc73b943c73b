"""What every bench is built on: the step, a case kept open, repeats in turns, medians, ratios, memory.

A *case* is anything with ``run(steps)`` and ``close()``: a master kept open
over the repeats (:class:`MasterCase`), or the in-process loop. Its cost per
step is a run's time less the run's fixed cost (:func:`per_step_us`); cases
measured together take turns within each repeat (:func:`interleaved`), and
two of them compare through the median of their per-repeat ratios
(:func:`ratio_figures`): on a shared machine the speed of the moment varies
by tens of percent within a minute, and cases timed within one repeat share
the load of the same moment. What needs a process of its own (a host, a
first instantiation, a peak RSS) runs through the hosts' :func:`~cosim.tools.hosts.common.timed_process` or
:func:`child_json`, with a private temporary folder.
"""
from __future__ import annotations

import json
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from ..hosts.common import scratch_run

#: The communication step of every timed loop [s].
H = 1e-3
#: Model identifiers of the plant and controller FMUs the benches time.
PLANT_ID, CTRL_ID = "FlexibleJointRobot", "CompositeNNController"


class MasterCase:
    """A master kept open over the repeats, so FMUs are loaded once.

    Parameters
    ----------
    system : cosim.engine.System
        The loop to step.
    algorithm : str
        ``"gauss-seidel"`` or ``"jacobi"``.
    record_every : int
        Recording decimation of every run.
    """

    def __init__(self, system, algorithm: str, record_every: int = 1):
        from ...engine import Master

        self.master = Master(system)
        self.algorithm = algorithm
        self.record_every = record_every

    def run(self, steps: int):
        return self.master.run(steps * H, H, algorithm=self.algorithm, record_every=self.record_every,
                               progress=False)

    def close(self) -> None:
        self.master.close()


def per_step_us(case, steps: int) -> float:
    """Microseconds per step of one run of ``case``, less the run's fixed cost (a zero-step run)."""
    started = time.perf_counter()
    case.run(0)
    fixed = time.perf_counter() - started
    started = time.perf_counter()
    case.run(steps)
    total = time.perf_counter() - started
    return max(total - fixed, 1e-9) / steps * 1e6


def interleaved(cases: Dict[str, object], steps: int, repeats: int,
                between: Optional[Callable[[Dict[str, List[float]]], None]] = None) -> Dict[str, List[float]]:
    """Per-step times [us] of every case, one run of each per repeat, in turns.

    Every case first runs once untimed (imports, first-call costs).
    ``between(times)``, if given, runs after each repeat and may add entries
    of its own to ``times``.

    Returns
    -------
    dict
        ``{case name: [us per step of each repeat]}``, ``repeats`` values each.
    """
    times: Dict[str, List[float]] = {name: [] for name in cases}
    for case in cases.values():
        case.run(min(steps, 50))
    for _ in range(repeats):
        for name, case in cases.items():
            times[name].append(per_step_us(case, steps))
        if between is not None:
            between(times)
    return times


def close_all(cases: Dict[str, object]) -> None:
    """Close every case of ``cases``."""
    for case in cases.values():
        case.close()


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


def ratio_figures(numerators: Sequence[float], denominators: Sequence[float]) -> Tuple[float, List[float]]:
    """The median of the per-repeat ratios and their range (rounded to 2 decimals)."""
    values = [a / b for a, b in zip(numerators, denominators)]
    return median(values), [round(min(values), 2), round(max(values), 2)]


def peak_rss_mb() -> float:
    """Peak resident set size of this process [MB] (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def high_water_mb() -> float:
    """Peak RSS of this process since it started its program [MB].

    ``VmHWM`` of the memory map, not ``getrusage``'s ``ru_maxrss``: Linux
    carries ``ru_maxrss`` over from the parent across fork and exec, so a
    child started by a large parent would report the parent's peak.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return peak_rss_mb()


def child_json(code: str, args: Sequence[str] = (), what: str = "child", cwd: Optional[Path] = None,
               env: Optional[Dict[str, str]] = None, timeout: float = 600.0) -> dict:
    """Run ``code`` in a fresh interpreter (``sys.argv[1:]`` = ``args``); the last JSON line it prints.

    Measurements that need a process of their own (a library that crashes
    the interpreter at exit, a first instantiation, a peak RSS) print their
    figures as one line of JSON.

    Raises
    ------
    RuntimeError
        The child printed no JSON line (the message has its exit status and the end of its stderr).
    """
    proc, _ = scratch_run([sys.executable, "-c", code, *map(str, args)], cwd, timeout, env)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if not lines:
        raise RuntimeError(f"{what} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(lines[-1])
