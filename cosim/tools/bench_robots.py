"""``flexcosim bench --robot ROBOT``: the macro step of a robot's loop against the two-link loop.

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
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, List, Sequence

from .bench import H, _MasterCase, _per_step_us, peak_rss_mb

#: The target: a 6-joint Gauss-Seidel macro step within this many two-link steps.
TARGET_RATIO = 3.0


def _loop(fmu_dir: Path, robot: str):
    """The nominal composite loop of ``robot`` (``paper`` or a robot) on the FMUs in ``fmu_dir``."""
    from ..experiments.arms import arm
    from ..experiments.runs import loop_system

    return loop_system("nominal", "composite", fmu_dir, arm=arm(robot))


def _high_water_mb() -> float:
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


def _child(fmu_dir: str, robot: str, steps: int) -> None:
    """Child process: load one loop, run ``steps`` steps, print its peak RSS (JSON)."""
    case = _MasterCase(_loop(Path(fmu_dir), robot), "gauss-seidel")
    try:
        case.run(steps)
    finally:
        case.close()
    print(json.dumps({"robot": robot, "peak_rss_mb": _high_water_mb()}))


def _child_rss(fmu_dir: Path, robot: str, steps: int) -> float:
    out = subprocess.run([sys.executable, "-m", __name__, "--child", str(fmu_dir), robot, str(steps)],
                         check=True, capture_output=True, text=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1])["peak_rss_mb"])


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
    from ..experiments.arms import arm

    steps = int(round(stop_time / H))
    names = ["paper"] + [r for r in robots if r != "paper"]
    with tempfile.TemporaryDirectory(prefix="flexcosim-bench-robots-") as tmp:
        dirs = {}
        for name in names:
            dirs[name] = Path(tmp) / (name if name == "paper" else arm(name).name)
            log(f"building the FMUs of {name} into a temporary folder")
            arm(name).build(dirs[name])
        cases = {name: _MasterCase(_loop(dirs[name], name), "gauss-seidel") for name in names}
        times: Dict[str, List[float]] = {name: [] for name in names}
        try:
            for case in cases.values():  # warm-up: imports, first-call costs
                case.run(min(steps, 50))
            log(f"timing {', '.join(names)}: {repeats} x {steps} steps, interleaved")
            for _ in range(repeats):
                for name, case in cases.items():
                    times[name].append(_per_step_us(case, steps))
        finally:
            for case in cases.values():
                case.close()
        if rss:
            log("peak RSS: each loop in a child process of its own")
            rss = {name: _child_rss(dirs[name], name, steps) for name in names}
        else:
            rss = dict.fromkeys(names)
    loops = []
    for name in names:
        ratios = [t / p for t, p in zip(times[name], times["paper"])]
        loops.append({"robot": name, "joints": 2 if name == "paper" else arm(name).n,
                      "us_per_step": statistics.median(times[name]),
                      "samples_us": [round(x, 1) for x in times[name]],
                      "ratio": statistics.median(ratios),
                      "ratio_range": [round(min(ratios), 2), round(max(ratios), 2)],
                      "peak_rss_mb": None if rss[name] is None else round(rss[name], 1)})
    return {"loops": loops, "stop_time": stop_time, "repeats": repeats, "target_ratio": TARGET_RATIO}


def format_robot_bench(res: Dict[str, object]) -> str:
    """The table ``flexcosim bench --robot`` prints (Markdown)."""
    lines = ["| loop | joints | us per 1 ms step | x two-link (range) | peak RSS [MB] |",
             "|---|---|---|---|---|"]
    for loop in res["loops"]:
        low, high = loop["ratio_range"]
        lines.append(f"| {loop['robot']} | {loop['joints']} | {loop['us_per_step']:.0f} | "
                     f"{loop['ratio']:.2f} ({low:.2f}-{high:.2f}) | {loop['peak_rss_mb']:.0f} |")
    lines.append("")
    lines.append(f"Nominal scenario, composite controller, Gauss-Seidel, {res['repeats']} interleaved repeats of "
                 f"{res['stop_time']:g} s; target: a 6-joint step within {res['target_ratio']:g} x the "
                 "two-link step.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__" and len(sys.argv) == 5 and sys.argv[1] == "--child":
    _child(sys.argv[2], sys.argv[3], int(sys.argv[4]))
