"""``flexcosim bench``: every bench in one run, with the figures they are compared by.

The cases of one macro step (floor, in-process, Gauss-Seidel FMI 2.0 and
3.0, Jacobi) take turns within each repeat, Ecos in process after each
repeat; then the ``ecos`` program, the memory check, the peers' whole
processes and instantiation, the robots' loops and the accuracy checks.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from ...experiments.jsonio import strict
from ...fmi.atomic import write_text
from ..readme import replace_between_markers
from .accuracy import plant_reference_error, tracking_check
from .floor import build_floor_fmus, floor_system, memory_check
from .loop import fmi3_folder, loop_cases
from .peers import ecos_unavailable, measure_ecos_cli, measure_ecospy, measure_instantiation, measure_peers
from .report import BEGIN, END, KEYS, format_robot_bench, markdown, print_report
from .robots import run_robot_bench
from .studysim import measure_studysim
from .timing import CTRL_ID, PLANT_ID, H, MasterCase, close_all, interleaved, median, peak_rss_mb, ratio_figures


def measure_ours(ssp: Path, floor: Dict[str, Path], steps: int, repeats: int,
                 between=None, fmi3_ssp: Optional[Path] = None,
                 report: Optional[Dict[str, object]] = None) -> Dict[str, List[float]]:
    """Floor, in-process loop, Gauss-Seidel (and its FMI 3.0 twin) and Jacobi, interleaved repeat by repeat.

    ``between(times)``, if given, runs after each repeat (the Ecos timings, so
    that every repeat sees the machine's load of the same moment) and may add
    its own entries to ``times``. With ``fmi3_ssp`` (the same loop of FMI 3.0
    FMUs) the case ``fmi3`` is timed too, right after ``gauss_seidel``, and
    ``report["fmi3_q_difference"]`` gets :func:`cosim.tools.bench.loop.fmi3_difference`.
    """
    cases = {"floor": MasterCase(floor_system(floor), "gauss-seidel")}
    try:
        ours, difference = loop_cases(ssp, fmi3_ssp)
        cases.update(ours)
        if difference is not None and report is not None:
            report["fmi3_q_difference"] = difference
        return interleaved(cases, steps, repeats, between)
    finally:
        close_all(cases)


def run_bench(fmu_dir: Optional[Path] = None, stop_time: float = 2.0, repeats: int = 5,
              memory_steps: int = 10 ** 6, accuracy_stop_time: float = 40.0,
              plant_check_time: float = 2.0, ecos: bool = True, cli_repeats: int = 3,
              workdir: Optional[Path] = None, log=print, peers: bool = True, peer_stop_time: float = 20.0,
              peer_repeats: int = 3, robots: Sequence[str] = ("ur5", "panda"),
              robot_stop_time: float = 1.0) -> Dict[str, object]:
    """Run every measurement; return the figures (see the module docstring).

    Parameters
    ----------
    fmu_dir : path, optional
        Where the project's FMUs are (built there if missing); default: built
        from the current code into a temporary folder.
    stop_time : float
        Simulated seconds per timed run.
    repeats, cli_repeats : int
        Repeats of the in-process measurements and of the ``ecos`` program.
    memory_steps : int
        Steps of the memory check (0 to skip).
    accuracy_stop_time, plant_check_time : float
        Horizons of the tracking run and of the plant's reference check.
    ecos : bool
        Also measure Ecos.
    peers : bool
        Also time whole processes of every host on the SSP (:mod:`cosim.tools.bench.peers`)
        and the controller FMU's instantiation.
    peer_stop_time, peer_repeats : float, int
        Horizon and repeats of those whole-process runs.
    robots : sequence of str
        Robots whose loops are timed against the two-link loop
        (:func:`cosim.tools.bench.robots.run_robot_bench`); skipped, with a
        note, without Pinocchio.
    robot_stop_time : float
        Simulated seconds per repeat of the robots' loops.
    """
    from ...experiments.runs import write_loop_ssp
    from ...fmi.export import build_all

    steps = int(round(stop_time / H))
    if steps < 1:
        raise ValueError(f"stop_time = {stop_time!r} is shorter than one {H * 1e3:g} ms step")
    skipped = None
    if ecos:
        skipped = ecos_unavailable()
        if skipped is not None:
            log(f"note: Ecos is not timed: {skipped}")
            ecos = False
    own_tmp = None
    if workdir is None:
        own_tmp = tempfile.TemporaryDirectory(prefix="flexcosim-bench-")
        workdir = Path(own_tmp.name)
    workdir = Path(workdir)
    try:
        if fmu_dir is None:
            # FMUs bundle the model code: build them from the code being timed
            fmu_dir = workdir / "fmus"
            build_all(fmu_dir, fmi=(2, 3))
        fmu_dir = Path(fmu_dir)
        if not all((fmu_dir / f"{m}.fmu").exists() for m in (PLANT_ID, CTRL_ID)):
            log(f"building the FMUs into {fmu_dir}")
            build_all(fmu_dir)
        ssp = write_loop_ssp(workdir / "nominal.ssp", "nominal", "composite", fmu_dir,
                             stop_time=stop_time, step=H)
        fmi3_dir, fmi3_skipped = fmi3_folder(fmu_dir, log)
        fmi3_ssp = None
        if fmi3_dir is None:
            log(f"note: the FMI 3.0 loop is not timed: {fmi3_skipped}")
        else:
            # read by our master only: its connectors are elements of the FMI 3.0 arrays
            fmi3_ssp = write_loop_ssp(workdir / "nominal_fmi3.ssp", "nominal", "composite", fmi3_dir,
                                      stop_time=stop_time, step=H, array_elements=True)
        floor = build_floor_fmus(fmu_dir, workdir)
        between = None
        if ecos:
            from ...engine.ssp import write_ssp
            from ...experiments.runs import CTRL, PLANT, loop_connections

            # Ecos's own cost per step: the same engine on the floor FMUs
            floor_ssp = write_ssp(workdir / "floor.ssp", {PLANT: floor[PLANT_ID], CTRL: floor[CTRL_ID]},
                                  loop_connections(), name="floor", stop_time=stop_time, step_size=H)

            def ecos_repeat(times):
                # one Ecos repeat (a child process each) after each of ours
                times.setdefault("ecos", []).extend(measure_ecospy(ssp, steps, 1, workdir))
                times.setdefault("ecos_floor", []).extend(measure_ecospy(floor_ssp, steps, 1, workdir, None))
            between = ecos_repeat

        log(f"timing floor, in-process, Gauss-Seidel{' (FMI 2.0 and 3.0)' if fmi3_ssp else ''}, Jacobi"
            f"{', Ecos in process' if ecos else ''}: {repeats} x {steps} steps, interleaved")
        res: Dict[str, object] = {}
        times = measure_ours(ssp, floor, steps, repeats, between, fmi3_ssp, res)
        res.update({f"{k}_us": median(v) for k, v in times.items()})
        if fmi3_skipped is not None:
            res["fmi3_skipped"] = fmi3_skipped
        res["samples_us"] = {k: [round(x, 2) for x in v] for k, v in times.items()}
        if ecos:
            log("timing the ecos program")
            v = measure_ecos_cli(ssp, steps, cli_repeats, workdir)
            res["ecos_cli_us"] = median(v)
            res["samples_us"]["ecos_cli"] = [round(x, 2) for x in v]
            v = measure_ecos_cli(ssp, steps, cli_repeats, workdir, ("--noParallel",))
            res["ecos_cli_noparallel_us"] = median(v)
            res["samples_us"]["ecos_cli_noparallel"] = [round(x, 2) for x in v]
        elif skipped is not None:
            res["ecos_skipped"] = skipped
        # Cases timed within one repeat share the machine's load of the
        # moment: the median of per-repeat ratios is steadier than a ratio
        # of medians on a busy machine.
        pairs = {"gs_floor": ("gauss_seidel", "floor"), "gs_inprocess": ("gauss_seidel", "inprocess"),
                 "fmi3_gs": ("fmi3", "gauss_seidel"), "gs_ecos": ("gauss_seidel", "ecos")}
        ranges = {}
        for key, (num, den) in pairs.items():
            if num in times and den in times:
                res[f"ratio_{key}"], ranges[key] = ratio_figures(times[num], times[den])
        res["ratio_ranges"] = ranges
        res["rtf"] = {k[:-3]: H * 1e6 / res[k] for k in KEYS if k in res}
        res["peak_rss_mb"] = peak_rss_mb()
        if memory_steps:
            log(f"memory check: {memory_steps} steps of the floor FMUs")
            res["memory"] = memory_check(floor, memory_steps)
        if peers:
            peer_ssp = write_loop_ssp(workdir / "peers.ssp", "nominal", "composite", fmu_dir,
                                      stop_time=peer_stop_time, step=H)
            res["peers"] = measure_peers(peer_ssp, peer_stop_time, H, peer_repeats, workdir / "peers", log)
            log("instantiation of the controller FMU: cold, first, warm")
            res["instantiation"] = measure_instantiation(fmu_dir / f"{CTRL_ID}.fmu", workdir)
        if robots:
            res["robots"] = _robot_figures(robots, robot_stop_time, repeats, log)
        res["studysim"] = measure_studysim(stop_time=stop_time, repeats=repeats, log=log)
        log("accuracy: plant against solve_ivp (friction off), nominal tracking metrics")
        res["plant_error"] = plant_reference_error(plant_check_time)
        res["tracking"] = tracking_check(fmu_dir, accuracy_stop_time)
        res.update(stop_time=stop_time, repeats=repeats, step=H, cores=os.cpu_count())
        res["peak_rss_mb"] = max(res["peak_rss_mb"], peak_rss_mb())
        return res
    finally:
        if own_tmp is not None:
            own_tmp.cleanup()


def _robot_figures(robots: Sequence[str], stop_time: float, repeats: int, log) -> Dict[str, object]:
    """The robots' loops against the two-link loop, or why they could not be timed."""
    import importlib.util

    if importlib.util.find_spec("pinocchio") is None:
        log("note: the robots are not timed: Pinocchio is missing (the robots extra)")
        return {"skipped": "Pinocchio is not installed (pip install flexjoint-cosim[robots])"}
    try:
        return run_robot_bench(list(robots), stop_time=stop_time, repeats=repeats, log=log, rss=False)
    except Exception as exc:  # a robot that cannot be built is a line of the report, not a traceback
        return {"skipped": f"{type(exc).__name__}: {exc}"}


def _write_files(args, res: Dict[str, object], table: str) -> None:
    """The figures as JSON (``--json``) and the table as Markdown (``--markdown``)."""
    # NaN is not JSON: strict() writes null, as every JSON file of the project does
    for path, text in ((args.json, json.dumps(strict(res), indent=2, allow_nan=False)), (args.markdown, table)):
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            write_text(path, text)


def main(args) -> int:
    """Entry of ``flexcosim bench`` (``args`` from the command-line parser)."""
    if getattr(args, "robots", None):
        res = run_robot_bench(args.robots, stop_time=args.stop_time, repeats=args.repeats,
                              log=lambda msg: print(msg, file=sys.stderr, flush=True))
        table = format_robot_bench(res)
        print(table, end="")
        _write_files(args, res, table)
        return 0
    res = run_bench(None if args.fmu_dir is None else Path(args.fmu_dir), stop_time=args.stop_time, repeats=args.repeats,
                    memory_steps=args.memory_steps, accuracy_stop_time=args.accuracy_stop_time,
                    ecos=not args.no_ecos, log=lambda msg: print(msg, file=sys.stderr, flush=True),
                    peers=not getattr(args, "no_peers", False),
                    peer_stop_time=getattr(args, "peer_stop_time", 20.0),
                    robots=() if getattr(args, "no_robots", False) else ("ur5", "panda"))
    print_report(res)
    table = markdown(res)
    _write_files(args, res, table)
    if args.readme:
        replace_between_markers(Path(args.readme), table, BEGIN, END)
        print(f"updated the speed section of {args.readme}")
    return 0
