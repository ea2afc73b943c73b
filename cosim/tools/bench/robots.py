"""The robots' bench: the macro step of a robot's loop against the two-link loop.

Every loop is the nominal scenario with the composite controller, stepped by
our master (Gauss-Seidel, 1 ms, every step recorded), from FMUs built afresh
from the code being timed:

* time per step: all masters are opened in this process and timed in
  interleaved repeats (two-link, then each robot, per repeat), less the fixed
  cost of a run (a zero-step run); a robot's ratio is the median of its
  per-repeat ratios to the two-link loop, since cases timed within one repeat
  share the machine's load of the moment;
* peak memory: each loop once more in a child process of its own (the peak
  resident set size of a process only grows, so one process cannot tell the
  loops apart), as that child's peak RSS after loading the FMUs and running
  the same steps.

A figure to read, not a test: the target is a 6-joint step within
:data:`TARGET_RATIO` times the two-link step.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Dict, Sequence

from .timing import H, MasterCase, child_json, close_all, high_water_mb, interleaved, median, ratio_figures

#: The target: a 6-joint Gauss-Seidel macro step within this many two-link steps.
TARGET_RATIO = 3.0


def _loop(fmu_dir: Path, robot: str):
    """The nominal composite loop of ``robot`` (``paper`` or a robot) on the FMUs in ``fmu_dir``."""
    from ...experiments.arms import arm
    from ...experiments.runs import loop_system

    return loop_system("nominal", "composite", fmu_dir, arm=arm(robot))


def _child(fmu_dir: str, robot: str, steps: int) -> None:
    """Child process: load one loop, run ``steps`` steps, print its peak RSS (JSON)."""
    case = MasterCase(_loop(Path(fmu_dir), robot), "gauss-seidel")
    try:
        case.run(steps)
    finally:
        case.close()
    print(json.dumps({"robot": robot, "peak_rss_mb": high_water_mb()}))


def _child_rss(fmu_dir: Path, robot: str, steps: int) -> float:
    """Peak RSS [MB] of a process that loads the loop of ``robot`` and runs it ``steps`` steps."""
    code = ("import sys; from cosim.tools.bench.robots import _child; "
            "_child(sys.argv[1], sys.argv[2], int(sys.argv[3]))")
    return float(child_json(code, (fmu_dir, robot, steps), what=f"peak RSS child of {robot}")["peak_rss_mb"])


def run_robot_bench(robots: Sequence[str], stop_time: float = 1.0, repeats: int = 5,
                    log=print, rss: bool = True) -> Dict[str, object]:
    """Time the two-link loop and each robot's, interleaved; peak RSS per loop.

    Parameters
    ----------
    robots : sequence of str
        ``--robot`` values (``ur5``, ``panda``, a URDF file).
    stop_time : float
        Simulated seconds per timed run.
    repeats : int
        Interleaved repeats; medians are reported.
    rss : bool
        Also measure each loop's peak RSS (a child process per loop); without it ``peak_rss_mb`` is None.

    Returns
    -------
    dict
        ``{"loops": [{"robot", "joints", "us_per_step", "samples_us", "ratio", "ratio_range",
        "peak_rss_mb"}, ...], "stop_time", "repeats", "target_ratio"}``; the
        first loop is the two-link one (ratio 1).
    """
    from ...experiments.arms import arm

    steps = int(round(stop_time / H))
    names = ["paper"] + [r for r in robots if r != "paper"]
    with tempfile.TemporaryDirectory(prefix="flexcosim-bench-robots-") as tmp:
        dirs = {}
        for name in names:
            dirs[name] = Path(tmp) / (name if name == "paper" else arm(name).name)
            log(f"building the FMUs of {name} into a temporary folder")
            arm(name).build(dirs[name])
        cases = {name: MasterCase(_loop(dirs[name], name), "gauss-seidel") for name in names}
        try:
            log(f"timing {', '.join(names)}: {repeats} x {steps} steps, interleaved")
            times = interleaved(cases, steps, repeats)
        finally:
            close_all(cases)
        peaks = dict.fromkeys(names)
        if rss:
            log("peak RSS: each loop in a child process of its own")
            peaks = {name: _child_rss(dirs[name], name, steps) for name in names}
    loops = []
    for name in names:
        ratio, ratio_range = ratio_figures(times[name], times["paper"])
        loops.append({"robot": name, "joints": 2 if name == "paper" else arm(name).n,
                      "us_per_step": median(times[name]),
                      "samples_us": [round(x, 1) for x in times[name]],
                      "ratio": ratio, "ratio_range": ratio_range,
                      "peak_rss_mb": None if peaks[name] is None else round(peaks[name], 1)})
    return {"loops": loops, "stop_time": stop_time, "repeats": repeats, "target_ratio": TARGET_RATIO}
