"""The ``flexcosim`` commands of one closed loop: build, demo, run, report, ssp, container, simulate.

Each body checks what its options name (:mod:`cosim.tools.cli_inputs`) and
calls the library function that does the work (:mod:`cosim.experiments`,
:mod:`cosim.engine`).
"""
from __future__ import annotations

import math
import sys
import zipfile
from pathlib import Path
from typing import List

from .arguments import UsageError, check_horizon, check_output, one_line, unique
from .cli_inputs import (DEFAULT_FMU_DIR, build_into, check_readme, ensure_fmus, loop_fmus, overrides_of, progress,
                         recording_of, reference_of, tagged_folder)
from .cli_options import (arm_names, closed_loop_options, input_option, loop_options, master_option,
                          output_options, reference_option, robot_option, set_option)
from .readme import replace_between_markers

_BEGIN, _END = "<!-- report:begin (written by flexcosim report --readme) -->", "<!-- report:end -->"


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _run_lines(m: dict) -> List[str]:
    """What `run` prints of a run's metrics; a window without samples is said so, not printed as nan."""
    from ..experiments.metrics import SETTLED_FROM

    window = f"t >= {SETTLED_FROM:g} s"
    lines = []
    for i in range(1, sum(1 for key in m if key.startswith("joint")) + 1):
        j = m[f"joint{i}"]
        tau = f"peak |tau| {j['peak_tau']:.1f} N.m" if _finite(j["peak_tau"]) else "no torque samples"
        if _finite(j["rms_e_settled"]):
            lines.append(f"joint {i}: RMS |e| ({window}) {j['rms_e_settled']:.4f} rad, "
                         f"max {j['max_e_settled']:.4f} rad, {tau}")
            continue
        if m["diverged_at"] is not None:
            why = f"the run diverged at {m['diverged_at']:g} s"
        else:
            why = f"the run ends at {m['stop_time']:g} s"
        whole = (f"; over the whole run {j['rms_e']:.4f} rad, max {j['max_e']:.4f} rad"
                 if _finite(j["rms_e"]) else "")
        lines.append(f"joint {i}: RMS |e| over {window}: no samples ({why}){whole}, {tau}")
    lines.append(f"status: {m['status']}" + (f" at t = {m['diverged_at']:.3f} s ({m.get('cause', '')})"
                                             if m["diverged_at"] is not None else ""))
    return lines


def _inputs(args) -> list:
    """The tables of ``--input``, read (:func:`cosim.engine.read_input_csv`)."""
    from ..engine import read_input_csv

    try:
        return [read_input_csv(path) for path in args.input or ()]
    except ValueError as exc:
        raise UsageError(f"--input {one_line(exc)}") from None


def _fmi_versions(text: str) -> tuple:
    """``--fmi`` of `build`: "2", "3" or "2,3"."""
    parts = [p.strip() for p in str(text).split(",")]
    if not parts or any(p not in ("2", "3") for p in parts):
        raise UsageError(f"--fmi {text}: choose 2, 3 or 2,3")
    return tuple(sorted({int(p) for p in parts}))


def _cmd_build(args) -> int:
    versions, out = _fmi_versions(args.fmi), Path(args.out)
    if args.scalar_ports and 3 not in versions:
        raise UsageError("--scalar-ports is an FMI 3.0 option: give --fmi 3 or --fmi 2,3")
    if versions == (3,):
        # --out is the folder the FMUs go in; the default one is where `run --fmi 3` looks
        out = out if args.out_given else out / "fmi3"
        check_output(out, "--out")
        paths = build_into(args.arm, out, fmi=3, scalar_ports=args.scalar_ports)
    else:
        check_output(out, "--out")
        paths = args.arm.build(out, versions, scalar_ports=args.scalar_ports)
    if args.portable:
        from .cli_fmus import make_built_portable

        make_built_portable(paths)
    for path in paths:
        print(path)
    if versions == (2, 3):
        print(f"FMI 2.0 FMUs in {out}, FMI 3.0 FMUs in its subfolder {out / 'fmi3'}")
    return 0


def _cmd_demo(args) -> int:
    from ..experiments.demo import demo
    from ..experiments.scenarios import STEP, STOP_TIME

    check_horizon(STOP_TIME if args.stop_time is None else args.stop_time, STEP)
    out = Path(args.out if args.out is not None else tagged_folder("results/demo", args.arm))
    check_output(out, "--out")
    check_output(args.fmu_dir, "--fmu-dir")
    return demo(out=out, stop_time=args.stop_time, fmu_dir=Path(args.fmu_dir),
                progress=progress(args), arm=args.arm)


def _cmd_run(args) -> int:
    from ..experiments.runs import RunSpecError, run_scenario

    check_horizon(args.stop_time, args.step)
    prefix = f"{args.arm.tag}-" if args.arm.tag else ""
    out = Path(args.out or f"results/{prefix}{args.scenario}-{args.controller}")
    check_output(out, "--out")
    reference = reference_of(args, args.arm.n)
    if reference is not None and reference.end_time() < args.stop_time:
        raise UsageError(f"--reference {args.reference}: ends at t = {reference.end_time():g} s, "
                         f"before --stop-time {args.stop_time:g}")
    if args.fmi == 3 and not args.fmu_dir_given:
        args.fmu_dir = str(Path(args.fmu_dir) / "fmi3")
    ensure_fmus(args, loop_fmus(args, [args.controller]))
    overrides = overrides_of(args, [args.controller])
    try:
        run = run_scenario(args.scenario, args.controller, Path(args.fmu_dir), args.stop_time, args.step,
                           args.master, out=out, progress=progress(args), overrides=overrides, arm=args.arm,
                           reference=reference, input=_inputs(args), **recording_of(args, args.step))
    except RunSpecError as exc:
        raise UsageError(one_line(exc)) from None
    for line in _run_lines(run.metrics):
        print(line)
    print(f"results in {out}/")
    return 0


def _cmd_report(args) -> int:
    from ..experiments.runs import RunSpecError, report

    check_readme(args.readme, _BEGIN, _END)
    check_horizon(args.stop_time, args.step)
    scenarios = unique(args.scenario) if args.scenario else None
    controllers = unique(args.controller) if args.controller else None
    out = Path(args.out if args.out is not None else tagged_folder("results/report", args.arm))
    check_output(out, "--out")
    ensure_fmus(args, loop_fmus(args, controllers or list(args.arm.controllers())))
    overrides = overrides_of(args, controllers or list(args.arm.controllers()))
    recording = recording_of(args, args.step, optional=True)
    try:
        report(out, Path(args.fmu_dir), scenarios, controllers, args.stop_time,
               args.step, args.master, overrides=overrides, progress=progress(args), arm=args.arm,
               input=_inputs(args) or None, **recording)
    except RunSpecError as exc:
        raise UsageError(one_line(exc)) from None
    table = (out / "report.md").read_text()
    print(table)
    if args.readme:
        replace_between_markers(Path(args.readme), table, _BEGIN, _END)
        print(f"updated the results section of {args.readme}")
    return 0


def _cmd_ssp(args) -> int:
    from ..engine.ssp import SSPError
    from ..experiments.runs import write_loop_ssp

    # an SSP archive is a .ssp file, as SSP tools write and look for them
    out = Path(args.out) if Path(args.out).suffix.lower() == ".ssp" else Path(f"{args.out}.ssp")
    check_output(out, "--out", "file")
    ensure_fmus(args, loop_fmus(args, [args.controller]))
    overrides = overrides_of(args, [args.controller])
    try:
        path = write_loop_ssp(out, args.scenario, args.controller, Path(args.fmu_dir),
                              overrides=overrides, arm=args.arm)
    except SSPError as exc:  # FMUs an SSP 1.0 file cannot name (FMI 3.0 arrays): bad input
        raise UsageError(str(exc)) from None
    print(path)
    return 0


def _cmd_container(args) -> int:
    from ..experiments.container import ContainerError, write_loop_container

    check_output(args.out, "--out", "file")
    if Path(args.out).suffix != ".fmu" or not Path(args.out).stem.isidentifier():
        raise UsageError(f"--out {args.out}: the container's file name must be <identifier>.fmu "
                         "(its stem becomes the model identifier)")
    check_horizon(args.stop_time, args.step)
    ensure_fmus(args, loop_fmus(args, [args.controller]))
    overrides = overrides_of(args, [args.controller])
    try:
        path = write_loop_container(Path(args.out), args.scenario, args.controller, Path(args.fmu_dir),
                                    step=args.step, stop_time=args.stop_time, overrides=overrides, arm=args.arm,
                                    scheduling=args.scheduling)
    except ContainerError as exc:
        print(f"flexcosim container: {one_line(exc)}", file=sys.stderr)
        return 1
    print(path)
    return 0


def _bounded_outputs(system) -> List[str]:
    """Every output ``q[i]`` of the system's FMUs (the link angles of our plants), which `simulate` bounds."""
    from ..engine.fmufile import read_description
    from ..engine.instance3 import element_view
    from ..fmi.naming import split_element

    names = []
    for inst, fmu in system.components.items():
        for v in element_view(read_description(fmu, inst)).modelVariables:
            split = split_element(v.name)
            if v.causality == "output" and v.type == "Real" and split and split[0] == "q" and len(split[1]) == 1:
                names.append(f"{inst}.{v.name}")
    return names


def _chosen_rows(result, output, output_interval, step: float, n_steps: int):
    """The columns ``output`` (None: all) of ``result`` at every ``output_interval`` (None: every step)."""
    from numpy.lib.recfunctions import repack_fields

    from ..engine.master import interval_steps
    from ..engine.result import every_kth

    if output is not None:
        result = repack_fields(result[["time", *[name for name in output if name != "time"]]])
    if output_interval is not None:
        result = every_kth(result, interval_steps(output_interval, step), n_steps)
    return result


def _cmd_simulate(args) -> int:
    from ..engine import CosimulationError, DivergenceError, UnknownVariableError, simulate, write_result
    from ..engine.errors import CosimulationInterrupted
    from ..engine.master import step_count
    from ..engine.ssp import SSPError, read_ssp, unconnected_inputs

    if not Path(args.file).is_file():
        raise UsageError(f"{args.file}: no such file")
    check_output(args.out, "--out")
    if not (math.isfinite(args.bound) and args.bound > 0):
        raise UsageError(f"--bound {args.bound!r} must be a finite number > 0")
    if not zipfile.is_zipfile(args.file):
        raise UsageError(f"{args.file} is not an SSP archive: not a ZIP archive")
    try:
        system, experiment = read_ssp(args.file)
    except SSPError as exc:
        # every fault of the file on its own line, then the usual exit status of bad input
        for line in exc.problems[:-1]:
            print(f"flexcosim simulate: error: {one_line(line)}", file=sys.stderr)
        raise UsageError(exc.problems[-1]) from None
    except (zipfile.BadZipFile, KeyError) as exc:
        raise UsageError(f"{args.file} is not an SSP archive: {one_line(exc)}") from None
    stop = args.stop_time if args.stop_time is not None else experiment.stop_time
    step = args.step if args.step is not None else experiment.step_size
    if stop is None or step is None:
        raise UsageError(f"{args.file} has no default stop time/step size: give --stop-time and --step")
    start = experiment.start_time or 0.0
    try:
        step_count(start, stop, step)
    except ValueError as exc:
        raise UsageError(f"{args.file} with --stop-time {stop!r} and --step {step!r}: {exc}") from None
    free = unconnected_inputs(system)
    if free:
        print(f"note: {len(free)} input(s) without a connection keep their start value: {', '.join(free)}",
              file=sys.stderr)
    bounded = _bounded_outputs(system)
    recording = recording_of(args, step)
    out, path = Path(args.out), Path(args.out) / recording["results"]
    # As `run`: every step is recorded and checked against the bound, and the file keeps what was
    # asked for (the master checks bounds on the rows it records).
    chosen = recording["output"]
    recorded = None if chosen is None else unique(list(chosen) + bounded)
    status = "ok"
    try:
        result = simulate(system, stop_time=stop, step_size=step, start_time=start, algorithm=args.master,
                          loop_tolerance=args.loop_tolerance, loop_iterations=args.loop_iterations,
                          loop_method=args.loop_method, bounds={name: args.bound for name in bounded},
                          input=_inputs(args), output=recorded)
    except (UnknownVariableError, ValueError) as exc:
        # the master checks outputs and inputs before any FMU is initialized
        raise UsageError(one_line(exc)) from None
    except DivergenceError as exc:
        # a diverged run is a result, as for `run`: its rows up to the bound are kept
        result, status = exc.result, f"diverged at t = {exc.time:.3f} s ({one_line(exc)})"
    except CosimulationInterrupted as exc:
        # the rows so far as a whole run's would be written (not a failure), then the usual 130/143
        if exc.result is not None and len(exc.result):
            out.mkdir(parents=True, exist_ok=True)
            kept = _chosen_rows(exc.result, chosen, recording["output_interval"], step,
                                step_count(start, stop, step))
            write_result(kept, path)
            print(f"{len(kept)} rows, t = {kept['time'][0]:g} .. {kept['time'][-1]:g} s -> {path}")
            print(f"status: interrupted at t = {exc.time:.3f} s")
            exc.where = out
        raise
    except CosimulationError as exc:
        # keep what was computed before the failure
        if exc.result is not None and len(exc.result):
            out.mkdir(parents=True, exist_ok=True)
            write_result(exc.result, path)
            raise type(exc)(f"{exc} ({len(exc.result)} rows up to the failure in {path})") from None
        raise
    out.mkdir(parents=True, exist_ok=True)
    result = _chosen_rows(result, chosen, recording["output_interval"], step, step_count(start, stop, step))
    write_result(result, path)
    print(f"{len(result)} rows, t = {result['time'][0]:g} .. {result['time'][-1]:g} s -> {path}")
    print(f"bound: |q[i]| <= {args.bound:g} on " + (", ".join(bounded) if bounded else "nothing (no output q[i])"))
    print(f"status: {status}")
    return 0


def add_loop_commands(sub) -> None:
    """The parsers of build, demo, run, report, ssp, container and simulate, in that order."""
    from ..experiments.metrics import DIVERGENCE_BOUND
    from ..experiments.scenarios import STEP, STOP_TIME

    p = sub.add_parser("build", help="build every FMU of the project (of one arm)")
    p.add_argument("--out", default=None,
                   help=f"output folder (default: {DEFAULT_FMU_DIR}, for a robot {DEFAULT_FMU_DIR}/ROBOT)")
    p.add_argument("--fmi", default="2", metavar="VERSIONS",
                   help="FMI versions: 2 (default), 3, or 2,3; --out is the folder the FMUs go in, but with 2,3 "
                        "the FMI 3.0 ones go into its subfolder fmi3 (--fmi 3 without --out: into "
                        f"{DEFAULT_FMU_DIR}/fmi3, where `run --fmi 3` looks)")
    p.add_argument("--scalar-ports", action="store_true",
                   help="FMI 3.0: one scalar variable per element (tau[1], tau[2]) instead of arrays (tau), for "
                        "hosts and SSP 1.0 files without FMI 3.0 arrays (`flexcosim ssp` needs them)")
    p.add_argument("--portable", action="store_true",
                   help="FMUs that carry their own Python runtime (libpython, the standard-library modules they "
                        "import, numpy; not numba), to run where no Python is installed: Linux x86_64, see "
                        "docs/guide/portable.md")
    robot_option(p)
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("demo", help="build the FMUs and co-simulate the nominal scenario")
    p.add_argument("--out", default=None,
                   help="output folder (default: results/demo, for a robot results/demo-ROBOT)")
    p.add_argument("--fmu-dir", default=None,
                   help=f"where the FMUs are built (default: {DEFAULT_FMU_DIR}, for a robot {DEFAULT_FMU_DIR}/ROBOT)")
    robot_option(p)
    p.add_argument("--stop-time", type=float, default=None, help=f"horizon [s] (default: {STOP_TIME:g})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("run", help="co-simulate one scenario with one controller")
    loop_options(p)
    p.add_argument("--fmi", type=int, default=2, choices=(2, 3),
                   help="FMI version of the FMUs: 2 (default) or 3 (then the default --fmu-dir is "
                        "the subfolder fmi3 of the usual one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (there is none unless "
                                                               "stderr is a terminal)")
    p.add_argument("--out", default=None, help="output folder (default: results/SCENARIO-CONTROLLER)")
    reference_option(p)
    output_options(p)
    input_option(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("report", help="every scenario x controller: Markdown table and figures")
    loop_options(p, scenario=False)
    scenarios, scenario_names = arm_names("scenarios")
    p.add_argument("--scenario", action="append", choices=scenarios,
                   metavar="SCENARIO", help="only these scenarios (repeatable; default: every one of the arm: "
                                            f"{scenario_names})")
    p.add_argument("--out", default=None,
                   help="output folder (default: results/report, for a robot results/report-ROBOT)")
    p.add_argument("--readme", default=None,
                   help="also write the table between the report markers of this Markdown file (docs/results.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (there is none unless "
                                                            "stderr is a terminal)")
    output_options(p, "also write each run's results file of this name into --out/SCENARIO-CONTROLLER/ (written "
                      "when one of --output, --output-interval, --results is given); its suffix chooses the format")
    input_option(p)
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("ssp", help="write the closed loop of a scenario as an SSP 1.0 archive")
    closed_loop_options(p)
    p.add_argument("--out", required=True,
                   help="the .ssp file to write (its folder is created; .ssp is added to a name without it)")
    set_option(p)
    p.set_defaults(func=_cmd_ssp)

    p = sub.add_parser("container", help="write the closed loop of a scenario as one FMI 2.0 Co-Simulation FMU "
                                          "whose parameters are the plant's and the controller's (plant.K[1], "
                                          "ctrl.Kv[1], ...; --set gives their start values) and whose outputs are "
                                          "q, dq, qf, dqf, tau and e (needs the [container] extra)")
    closed_loop_options(p)
    p.add_argument("--out", required=True, help="the container FMU to write, <identifier>.fmu (its folder is "
                                                "created)")
    p.add_argument("--step", type=float, default=STEP,
                   help=f"the container's communication step [s] (default: {STEP:g})")
    p.add_argument("--stop-time", type=float, default=STOP_TIME,
                   help=f"its default experiment's stop time [s] (default: {STOP_TIME:g})")
    p.add_argument("--scheduling", default="parallel", choices=("parallel", "sequential"),
                   help="parallel: every FMU steps on the previous point's values, our --master jacobi exactly; "
                        "sequential: plant, then controller, neither of our masters (default: parallel)")
    set_option(p)
    p.set_defaults(func=_cmd_container)

    p = sub.add_parser("simulate", help="co-simulate any SSP 1.0 file with our master")
    p.add_argument("file", metavar="FILE", help="the .ssp archive")
    p.add_argument("--stop-time", type=float, default=None, help="horizon [s] (default: the SSP's default "
                                                                   "experiment)")
    p.add_argument("--step", type=float, default=None, help="communication step [s] (default: the SSP's "
                                                              "default experiment)")
    master_option(p)
    p.add_argument("--loop-tolerance", type=float, default=1e-10,
                   help="algebraic loops: largest change of a torn variable in a pass, relative to "
                        "max(1, |value|), accepted as converged (default: %(default)g)")
    p.add_argument("--loop-iterations", type=int, default=100,
                   help="algebraic loops: passes allowed per communication point (default: %(default)s)")
    p.add_argument("--loop-method", default="auto", choices=["auto", "fixed-point", "newton", "none"],
                   help="algebraic loops: fixed-point iteration with Newton when it stalls (auto), one "
                        "of the two only, or refuse a system with a loop (none) (default: %(default)s)")
    p.add_argument("--bound", type=float, default=DIVERGENCE_BOUND,
                   help="the run counts as diverged, and stops, when an output q[i] of any component (the link "
                        "angles of our plants) leaves [-BOUND, BOUND] or is NaN, as in `run` "
                        "(default: %(default)g)")
    p.add_argument("--out", default="results/simulate", help="output folder (default: %(default)s)")
    output_options(p)
    input_option(p)
    p.set_defaults(func=_cmd_simulate)
