"""The ``flexcosim`` command line.

Each sub-command is a thin wrapper over a library function, so everything it
does is also available from Python. What the command line accepts and its
exit statuses (2: bad input, found before anything runs; 1: a failure while
running, or problems found by ``check``) are in :mod:`cosim.tools.arguments`.

FMUs: a command run without ``--fmu-dir`` builds the FMUs it needs into the
default folder (``build/fmus``, for a robot ``build/fmus/ROBOT``) when one is
missing, and says so on stderr; a folder given with ``--fmu-dir`` is only
read, unless ``--build`` asks for the missing FMUs to be built into it.
Every FMU is opened before the command runs: a missing, corrupt or non-FMU
file is reported with the component it is for (exit status 2).
"""
from __future__ import annotations

import math
import sys
import zipfile
from pathlib import Path
from typing import List, Optional, Sequence

from .. import __version__
from .arguments import Parser, UsageError, check_horizon, check_numbers, check_output, one_line, unique
from .readme import replace_between_markers

DEFAULT_FMU_DIR = Path("build/fmus")
PLANT_MODEL = "FlexibleJointRobot"
#: How the robots' dependencies are installed, from the package index and from a clone.
ROBOTS_EXTRA = "pip install 'flexjoint-cosim[robots]' (from a clone: pip install -e '.[robots]')"

EPILOG = """\
exit status: 0 done; 1 a failure while running, or problems found by `check`
(it prints how many); 2 bad input (a bad option value, a missing or corrupt
FMU), found before anything runs; 130 interrupted.

FMUs: without --fmu-dir, a command builds the FMUs it needs into build/fmus
(build/fmus/ROBOT for a robot) when one is missing; a folder given with
--fmu-dir is only read, unless --build is given too.
"""


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def _progress(args) -> bool:
    """Whether a command shows its progress bar: in a terminal, unless --no-progress.

    For `run` and `demo` that is the master's bar; `report`, `sweep` and
    `learn` show one bar over their runs.

    True rather than the master's None, which shows a bar only when the loop
    alone is expected to take more than 3 s: the loop of a 40 s nominal run
    takes about that, the whole command 4-6 s (extraction, CSV, figures), and
    the estimate left those seconds silent.
    """
    return not args.no_progress and _stderr_is_tty()


def _robot_option(p) -> None:
    """``--robot`` of the commands that build or run the FMUs of an arm."""
    p.add_argument("--robot", default="paper", metavar="ROBOT",
                   help="the arm: paper (the paper's two-link arm, analytic), an arm of example-robot-data "
                        f"(ur5, panda, ...) or a URDF file; robots need the [robots] extra: {ROBOTS_EXTRA} "
                        "(default: paper)")


def _build_option(p) -> None:
    """``--build``: the one way a command writes FMUs into a folder given with ``--fmu-dir``."""
    p.add_argument("--build", action="store_true",
                   help="build the FMUs missing from --fmu-dir into it (without --fmu-dir, missing FMUs "
                        f"are built into {DEFAULT_FMU_DIR} anyway)")


def _names(paper, robot) -> str:
    """``"the paper's arm: a, b; a robot (--robot): c, d"``."""
    return f"the paper's arm: {', '.join(paper)}; a robot (--robot): {', '.join(robot)}"


def _arm(args):
    """The arm of ``--robot``; a robot that cannot be used is a usage error naming it."""
    from ..experiments.arms import arm

    try:
        return arm(getattr(args, "robot", "paper"))
    except ValueError as exc:
        raise UsageError(f"--robot {args.robot}: {one_line(exc)}") from None


def _resolve_robot(args) -> None:
    """Fill ``args.arm`` and the FMU folder a robot's commands default to (build/fmus/ROBOT).

    ``args.fmu_dir_given`` records whether ``--fmu-dir`` was given: a folder of
    the user's is never written into without ``--build``.
    """
    args.fmu_dir_given = getattr(args, "fmu_dir", None) is not None
    if not hasattr(args, "robot"):
        if hasattr(args, "fmu_dir") and args.fmu_dir is None and args.command != "bench":
            args.fmu_dir = str(DEFAULT_FMU_DIR)
        return
    args.arm = _arm(args)
    for dest in ("fmu_dir", "out") if args.command == "build" else ("fmu_dir",):
        if getattr(args, dest, "") is None:
            setattr(args, dest, str(args.arm.fmu_dir(DEFAULT_FMU_DIR)))
    # `run` takes the scenario as its positional SCENARIO, the others as --scenario
    positional = args.command == "run"
    for dest, known in (("scenario", args.arm.scenarios()), ("controller", args.arm.controllers())):
        value = getattr(args, dest, None)
        for name in ([value] if isinstance(value, str) else value or ()):
            if name not in known and name != "all":
                what = "scenario" if positional and dest == "scenario" else f"--{dest}"
                raise UsageError(f"{what} {name} does not exist for --robot {args.robot}; "
                                 f"choose from {', '.join(known)}")


def _build_command(args) -> str:
    robot = getattr(args, "robot", "paper")
    return f"flexcosim build{'' if robot == 'paper' else f' --robot {robot}'} --out {args.fmu_dir}"


def _loop_fmus(args, controllers: Sequence[str]) -> dict:
    """``{model identifier: component}`` of the FMUs a run of ``controllers`` opens, plant first."""
    arm = getattr(args, "arm", None)
    by_model: dict = {}
    for name in controllers:
        model = arm.controller(name)[0] if arm is not None else _paper_controller_model(name)
        by_model.setdefault(model, []).append(name)
    out = {PLANT_MODEL: "plant"}
    for model, names in by_model.items():
        out[model] = f"ctrl, controller{'s' if len(names) > 1 else ''} {', '.join(names)}"
    return out


def _paper_controller_model(name: str) -> str:
    from ..experiments.scenarios import controller

    return controller(name)[0]


def _build_missing(arm, fmu_dir: Path, missing: Sequence[str], fmi: int = 2) -> None:
    """Build the FMUs ``missing`` (model identifiers) of ``arm`` into ``fmu_dir``; leave the others.

    ``fmi`` 3 builds FMI 3.0 FMUs, into ``fmu_dir`` itself.
    """
    from ..fmi.export import build_all

    if arm is None or arm.is_paper:
        from ..fmi.specs import FMUS

        specs = FMUS
    else:
        from ..fmi.specs import robot_fmus
        from ..robots import robot_spec, urdf_path

        name = arm.urdf or arm.name
        spec, text = robot_spec(name)
        specs = robot_fmus(spec, text, str(urdf_path(name)))
    if fmi == 3:
        from ..fmi.export import build_fmu

        for spec in [s for s in specs if s.model_identifier in missing]:
            build_fmu(spec, fmu_dir, fmi=3)
        return
    build_all(fmu_dir, [s for s in specs if s.model_identifier in missing])


def _fmus(args, models, read: bool = True) -> Path:
    """Make sure the FMUs ``models`` are in ``args.fmu_dir`` and are FMUs; return the folder.

    ``models`` is a sequence of model identifiers or ``{model: component}``
    (the component is named in errors). With ``read``, each one's
    modelDescription is read, and a file that is not an FMU is a usage error
    naming it. Missing FMUs are built when
    ``--fmu-dir`` was not given (the default folder, said on stderr) or
    ``--build`` was; otherwise they are a usage error with the command that
    builds them.
    """
    from ..engine.errors import UnsupportedFMUError
    from ..engine.fmufile import read_description

    components = dict(models) if isinstance(models, dict) else {m: None for m in models}
    fmu_dir = Path(args.fmu_dir)
    missing = [m for m in components if not (fmu_dir / f"{m}.fmu").exists()]
    if missing:
        names = ", ".join(f"{m}.fmu" for m in missing)
        if getattr(args, "fmu_dir_given", False) and not getattr(args, "build", False):
            raise UsageError(f"{names} not found in {fmu_dir}: run `{_build_command(args)}` first "
                             f"(or add --build to build {'them' if len(missing) > 1 else 'it'} there)")
        print(f"flexcosim {args.command}: {names} not in {fmu_dir}: building "
              f"{'them' if len(missing) > 1 else 'it'} there", file=sys.stderr, flush=True)
        _build_missing(getattr(args, "arm", None), fmu_dir, missing, getattr(args, "fmi", 2))
    for model, component in components.items() if read else ():
        try:
            read_description(fmu_dir / f"{model}.fmu", component)
        except UnsupportedFMUError as exc:
            hint = "" if getattr(args, "fmu_dir_given", False) else f"; rebuild it with `{_build_command(args)}`"
            raise UsageError(f"{exc}{hint}") from None
    return fmu_dir


def _overrides(args, controllers: Sequence[str]) -> dict:
    """The ``--set`` values of ``args`` for a run of ``controllers``, checked against their FMUs.

    Every command with --set goes through here and so through
    :func:`cosim.experiments.overrides.check_overrides`; a bad value is a
    usage error (exit status 2) that names it.
    """
    from ..experiments.overrides import OverrideError, check_overrides, parse_assignments

    if not args.set:
        return {}
    try:
        return check_overrides(parse_assignments(args.set), args.fmu_dir, controllers)
    except OverrideError as exc:
        raise UsageError(f"--set {exc}") from None


def _check_readme(path: Optional[str], begin: str, end: str) -> None:
    """A --readme that cannot take the table fails before the runs, not after them."""
    if path is None:
        return
    readme = Path(path)
    if not readme.is_file():
        raise UsageError(f"--readme {path}: no such file")
    check_output(readme, "--readme", "file")
    content = readme.read_text()
    if begin not in content or end not in content:
        raise UsageError(f"--readme {path} has no markers ({begin} ... {end})")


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


def _fmi_versions(text: str) -> tuple:
    """``--fmi`` of `build`: "2", "3" or "2,3"."""
    parts = [p.strip() for p in str(text).split(",")]
    if not parts or any(p not in ("2", "3") for p in parts):
        raise UsageError(f"--fmi {text}: choose 2, 3 or 2,3")
    return tuple(sorted({int(p) for p in parts}))


def _cmd_build(args) -> int:
    from ..fmi.export import build_all

    check_output(args.out, "--out")
    fmi = _fmi_versions(args.fmi)
    robot = "paper" if args.arm.is_paper else (args.arm.urdf or args.arm.name)
    paths = args.arm.build(Path(args.out)) if fmi == (2,) else build_all(Path(args.out), robot=robot, fmi=fmi)
    for path in paths:
        print(path)
    return 0


def _cmd_demo(args) -> int:
    from ..experiments.demo import demo
    from ..experiments.scenarios import STEP, STOP_TIME

    check_horizon(STOP_TIME if args.stop_time is None else args.stop_time, STEP)
    out = Path(args.out if args.out is not None else
               "results/demo" if args.arm.is_paper else f"results/demo-{args.arm.name}")
    check_output(out, "--out")
    check_output(args.fmu_dir, "--fmu-dir")
    return demo(out=out, stop_time=args.stop_time, fmu_dir=Path(args.fmu_dir),
                progress=_progress(args), arm=args.arm)


def _cmd_run(args) -> int:
    from ..experiments.runs import run_scenario

    check_horizon(args.stop_time, args.step)
    prefix = "" if args.arm.is_paper else f"{args.arm.name}-"
    out = Path(args.out or f"results/{prefix}{args.scenario}-{args.controller}")
    check_output(out, "--out")
    reference = _reference(args, args.arm.n)
    if reference is not None and reference.end_time() < args.stop_time:
        raise UsageError(f"--reference {args.reference}: ends at t = {reference.end_time():g} s, "
                         f"before --stop-time {args.stop_time:g}")
    if args.fmi == 3 and not args.fmu_dir_given:
        args.fmu_dir = str(Path(args.fmu_dir) / "fmi3")
    _fmus(args, _loop_fmus(args, [args.controller]))
    overrides = _overrides(args, [args.controller])
    run = run_scenario(args.scenario, args.controller, Path(args.fmu_dir), args.stop_time, args.step,
                       args.master, out=out, progress=_progress(args), overrides=overrides, arm=args.arm,
                       reference=reference)
    for line in _run_lines(run.metrics):
        print(line)
    print(f"results in {out}/")
    return 0


def _cmd_report(args) -> int:
    from ..experiments.runs import report

    _check_readme(args.readme, _BEGIN, _END)
    check_horizon(args.stop_time, args.step)
    scenarios = unique(args.scenario) if args.scenario else None
    controllers = unique(args.controller) if args.controller else None
    out = Path(args.out if args.out is not None else
               "results/report" if args.arm.is_paper else f"results/report-{args.arm.name}")
    check_output(out, "--out")
    _fmus(args, _loop_fmus(args, controllers or list(args.arm.controllers())))
    overrides = _overrides(args, controllers or list(args.arm.controllers()))
    report(out, Path(args.fmu_dir), scenarios, controllers, args.stop_time,
           args.step, args.master, overrides=overrides, progress=_progress(args), arm=args.arm)
    table = (out / "report.md").read_text()
    print(table)
    if args.readme:
        replace_between_markers(Path(args.readme), table, _BEGIN, _END)
        print(f"updated the results section of {args.readme}")
    return 0


_BEGIN, _END = "<!-- report:begin (written by flexcosim report --readme) -->", "<!-- report:end -->"
_LEARNING_MARKERS = ("<!-- learning:begin (written by flexcosim learn --readme) -->", "<!-- learning:end -->")


def _cmd_ssp(args) -> int:
    from ..experiments.runs import write_loop_ssp

    check_output(args.out, "--out", "file")
    _fmus(args, _loop_fmus(args, [args.controller]))
    overrides = _overrides(args, [args.controller])
    path = write_loop_ssp(Path(args.out), args.scenario, args.controller, Path(args.fmu_dir),
                          overrides=overrides, arm=args.arm)
    print(path)
    return 0


def _cmd_container(args) -> int:
    from ..experiments.container import ContainerError, write_loop_container

    check_output(args.out, "--out", "file")
    if Path(args.out).suffix != ".fmu" or not Path(args.out).stem.isidentifier():
        raise UsageError(f"--out {args.out}: the container's file name must be <identifier>.fmu "
                         "(its stem becomes the model identifier)")
    check_horizon(args.stop_time, args.step)
    _fmus(args, _loop_fmus(args, [args.controller]))
    overrides = _overrides(args, [args.controller])
    try:
        path = write_loop_container(Path(args.out), args.scenario, args.controller, Path(args.fmu_dir),
                                    step=args.step, stop_time=args.stop_time, overrides=overrides, arm=args.arm,
                                    scheduling=args.scheduling)
    except ContainerError as exc:
        print(f"flexcosim container: {one_line(exc)}", file=sys.stderr)
        return 1
    print(path)
    return 0


def _cmd_simulate(args) -> int:
    from ..engine import CosimulationError, simulate, write_csv
    from ..engine.master import step_count
    from ..engine.ssp import SSPError, read_ssp

    if not Path(args.file).is_file():
        raise UsageError(f"{args.file}: no such file")
    check_output(args.out, "--out")
    if not zipfile.is_zipfile(args.file):
        raise UsageError(f"{args.file} is not an SSP archive: not a ZIP archive")
    try:
        system, experiment = read_ssp(args.file)
    except SSPError as exc:
        raise UsageError(str(exc)) from None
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
    out = Path(args.out)
    try:
        result = simulate(system, stop_time=stop, step_size=step, start_time=start, algorithm=args.master,
                          loop_tolerance=args.loop_tolerance, loop_iterations=args.loop_iterations,
                          loop_method=args.loop_method)
    except CosimulationError as exc:
        # keep what was computed before the failure
        if exc.result is not None and len(exc.result):
            out.mkdir(parents=True, exist_ok=True)
            write_csv(exc.result, out / "results.csv")
            raise type(exc)(f"{exc} ({len(exc.result)} rows up to the failure in "
                            f"{out / 'results.csv'})") from None
        raise
    out.mkdir(parents=True, exist_ok=True)
    write_csv(result, out / "results.csv")
    print(f"{len(result)} rows, t = {result['time'][0]:g} .. {result['time'][-1]:g} s -> {out / 'results.csv'}")
    return 0


def _cmd_bench(args) -> int:
    from .bench import BEGIN, CTRL_ID, END, H, PLANT_ID
    from .bench import main as bench_main

    if args.robots and args.readme:
        raise UsageError("--readme writes the two-link speed table; with --robot use --markdown")
    if args.build and args.fmu_dir is None:
        raise UsageError("--build builds the FMUs into --fmu-dir: give the folder too")
    for robot in args.robots or ():
        args.robot = robot
        _arm(args)  # a robot that cannot be used fails before anything is built
    for dest in ("stop_time", "accuracy_stop_time"):
        value, steps = getattr(args, dest), round(getattr(args, dest) / H)
        if steps < 1 or abs(value / H - steps) > 1e-9 * steps:
            raise UsageError(f"--{dest.replace('_', '-')} {value!r} must be a whole number of the bench's "
                             f"{H * 1e3:g} ms steps")
    check_output(args.json, "--json", "file")
    check_output(args.markdown, "--markdown", "file")
    _check_readme(args.readme, BEGIN, END)
    if args.fmu_dir is not None and not args.robots:
        _fmus(args, {PLANT_ID: "plant", CTRL_ID: "ctrl, controller composite"})
    return bench_main(args)


def _sweep_grid_and_plants(args, gs):
    """``--grid`` parsed and ``--plant``/``--select`` checked, each bad value naming its option."""
    grid = None
    if args.grid:
        for item in args.grid:
            try:
                gs.parse_grid([item])
            except ValueError as exc:
                text = one_line(exc)
                raise UsageError(text if text.startswith("--grid") else f"--grid {item}: {text}") from None
        try:
            grid = gs.parse_grid(args.grid) or None
        except ValueError as exc:
            raise UsageError(one_line(exc)) from None
    for spec in args.plant or ():
        try:
            gs.plant_parameters(spec)
        except ValueError as exc:
            text = one_line(exc)
            prefix = f"plant {spec!r}: "
            raise UsageError(f"--plant {spec}: {text[len(prefix):] if text.startswith(prefix) else text}") from None
    plants = list(args.plant or gs.DEFAULT_PLANTS)
    for name in args.select or ():
        if name not in plants:
            raise UsageError(f"--select {name} is not among the plants run ({', '.join(plants)}); "
                             f"add it with --plant {name}")
    return grid


def _cmd_sweep(args) -> int:
    from ..experiments import gains as gs
    from ..experiments.learning import horizon
    from ..experiments.scenarios import STOP_TIME
    from ..experiments.sweep import DEFAULT_CONTROLLERS, format_summary, sweep

    if args.kind != "gains":
        given = [opt for opt, value in (("--grid", args.grid), ("--plant", args.plant), ("--select", args.select),
                                        ("--periods", args.periods)) if value is not None]
        if given:
            raise UsageError(f"{', '.join(given)} belong{'s' if len(given) == 1 else ''} to sweep gains")
    if args.kind != "stiffness" and args.inertia:
        raise UsageError("--inertia belongs to sweep stiffness")
    if args.k_range[0] > args.k_range[1]:
        raise UsageError(f"--k-range {args.k_range[0]:g} {args.k_range[1]:g}: KMIN must be <= KMAX")
    if args.speedup and (args.scheduler is not None or (args.workers is not None and args.workers < 2)):
        raise UsageError("--speedup compares 1 worker with a local cluster: give --workers 2 or more "
                         "(and no --scheduler)")
    grid = _sweep_grid_and_plants(args, gs)
    if args.kind == "gains":
        periods = gs.DEFAULT_PERIODS if args.periods is None else args.periods
        check_horizon(horizon(periods), args.step, f"--periods {periods} ({horizon(periods):g} s)")
        controllers = [args.base, gs.BASELINE]
    elif args.kind == "payload" and args.arm.is_paper:
        raise UsageError("sweep payload is for a robot: give --robot (ur5, panda or a URDF file)")
    else:
        check_horizon(STOP_TIME if args.stop_time is None else args.stop_time, args.step)
        controllers = args.controller or list(DEFAULT_CONTROLLERS[args.kind])
    if not args.arm.is_paper and args.kind != "payload":
        raise UsageError(f"sweep {args.kind} varies the paper's arm; on --robot {args.robot}, sweep payload")
    if args.kind != "payload" and (args.payload or args.k_scale):
        raise UsageError("--payload and --k-scale belong to sweep payload")
    reference = _reference(args, args.arm.n)
    out = Path(args.out or f"results/sweep-{args.kind}{'' if args.arm.is_paper else '-' + args.arm.name}")
    check_output(out, "--out")
    _fmus(args, _loop_fmus(args, controllers))
    # the gains study's PD baseline takes the plant's values only (gains.baseline_overrides)
    overrides = _overrides(args, [args.base] if args.kind == "gains" else controllers)
    if args.kind == "gains" and overrides:
        clash = gs.override_clash(overrides, grid)
        if clash:
            raise UsageError(clash)
    info = sweep(args.kind, out, Path(args.fmu_dir), samples=args.samples, seed=args.seed,
                 controllers=args.controller, inertias=args.inertia, stop_time=args.stop_time,
                 step=args.step, workers=args.workers, scheduler=args.scheduler, speedup=args.speedup,
                 progress=_progress(args), k_range=tuple(args.k_range), plants=args.plant,
                 select=args.select, grid=grid, base=args.base, periods=args.periods,
                 overrides=overrides, resume=args.resume, arm=None if args.arm.is_paper else args.arm,
                 payloads=args.payload, k_scales=args.k_scale,
                 reference=None if reference is None else args.reference)
    print(format_summary(info))
    print(f"table, figures and summary in {out}/")
    return 0


def _cmd_learn(args) -> int:
    from ..experiments.learning import DEFAULT_CONTROLLERS, PERIOD, horizon, learning_curves
    from ..experiments.scenarios import SCENARIOS

    _check_readme(args.readme, *_LEARNING_MARKERS)
    reference = _reference(args)
    period = PERIOD if reference is None or reference.period is None else reference.period
    stop = horizon(args.periods) * period / PERIOD
    check_horizon(stop, args.step, f"--periods {args.periods} ({stop:g} s)")
    if reference is not None and reference.end_time() < stop:
        raise UsageError(f"--reference {args.reference}: ends at t = {reference.end_time():g} s, "
                         f"before the {args.periods} periods ({stop:g} s)")
    scenarios = list(SCENARIOS) if "all" in args.scenario else unique(args.scenario)
    controllers = unique(args.controller) if args.controller else list(DEFAULT_CONTROLLERS)
    out = Path(args.out or f"results/learn-{'-'.join(scenarios) if len(scenarios) < 3 else 'all'}")
    check_output(out, "--out")
    _fmus(args, _loop_fmus(args, controllers))
    overrides = _overrides(args, controllers)
    done = learning_curves(out, Path(args.fmu_dir), scenarios, controllers,
                           args.periods, args.step, workers=args.workers, scheduler=args.scheduler,
                           progress=_progress(args), overrides=overrides, reference=args.reference)
    table = (out / "ablation.md").read_text()
    print(table)
    if args.readme:
        replace_between_markers(Path(args.readme), table, *_LEARNING_MARKERS)
        print(f"updated the learning section of {args.readme}")
    print(f"{len(done['rows'])} runs in {done['wall_time_s']:.1f} s; tables and figures in {out}/")
    return 0


def _cmd_longrun(args) -> int:
    import dataclasses

    from ..experiments.longrun import DEFAULT_PLAN, study

    if not (math.isfinite(args.horizon) and args.horizon > 0.0):
        raise UsageError(f"--horizon {args.horizon!r}: must be a finite number of seconds > 0")
    if args.workers < 0:
        raise UsageError(f"--workers {args.workers}: must be >= 0")
    plan = dataclasses.replace(DEFAULT_PLAN, horizon=args.horizon, finalists=args.finalists)
    out = Path(args.out)
    check_output(out, "--out")
    info = study(out, plan, workers=args.workers, progress=_progress(args))
    print((out / "ranking.md").read_text())
    print((out / "heldout.md").read_text().split("\n\n")[2])
    print(f"{info['runs']} runs, {info['task_seconds']:.0f} s of task time "
          f"({info['task_seconds_per_simulated_second'] * 1e3:.0f} ms per simulated second); "
          f"finalists {', '.join(info['finalists'])}; tables and figures in {out}/")
    return 0


def _check_paths(names: Sequence[str]) -> List[Path]:
    """The FMU files of ``check FMU...``: files as given, folders by their ``*.fmu``."""
    paths: List[Path] = []
    for name in names:
        path = Path(name)
        if path.is_dir():
            found = sorted(path.glob("*.fmu"))
            if not found:
                raise UsageError(f"{name}: a folder without .fmu files")
            paths += found
        elif path.is_file():
            paths.append(path)
        else:
            raise UsageError(f"{name}: no such file or folder")
    return unique(paths)


def _cmd_check(args) -> int:
    from .check import check_fmus
    from ..fmi.specs import FMUS

    if args.fmu:
        if args.build or args.fmu_dir_given:
            raise UsageError("--fmu-dir and --build are for the project's FMUs: give either FMU files or --fmu-dir")
        paths = _check_paths(args.fmu)
    else:
        models = [spec.model_identifier for spec in FMUS]
        _fmus(args, models, read=False)  # a corrupt one is a problem check reports
        paths = [Path(args.fmu_dir) / f"{m}.fmu" for m in models]
    problems = check_fmus(paths, c_host=not args.no_c_host, timeout=args.timeout)
    # 1, not the count (which check_fmus prints): 2 is bad input in every command
    return 1 if problems else 0


def _reference_option(p) -> None:
    """``--reference``: a user's trajectory instead of the controller's internal sine."""
    p.add_argument("--reference", default=None, metavar="REF",
                   help="the trajectory to track, instead of the paper's sine: "
                        "'sine:A=1,1.5;omega=0.628;offset=0,0', "
                        "'multisine:omega=0.314,0.942;A1=1,0.3;A2=1.5,0.2[;phase1=..;phase2=..]', "
                        "'random:SEED[;period=P]' (a random multi-sine within the arm's limits) or a CSV "
                        "file with columns time, qd[1], qd[2] (optionally dqd[i], ddqd[i]; otherwise "
                        "differentiated from a smoothing spline)")


def _reference(args, n: int = 2):
    """The parsed ``--reference`` of ``args`` (None if not given); a bad one is a usage error."""
    from ..experiments.references import ReferenceError, parse_reference

    if args.reference is None:
        return None
    try:
        return parse_reference(args.reference, n)
    except ReferenceError as exc:
        text = one_line(exc)
        raise UsageError(text if text.startswith("--reference") else f"--reference {args.reference}: {text}") from None


def _set_option(p) -> None:
    """``--set NAME=VALUE`` of the commands that run (or write) the loop."""
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="an FMU parameter or unconnected input, set on top of the scenario's and the "
                        "controller's values, e.g. ctrl.k=0.01 or plant.K[1]=300; an array's bare name sets "
                        "every joint (ctrl.Kv=35: Kv[1], Kv[2], ...) (repeatable; a later one wins)")


def _closed_loop_options(p) -> None:
    """What ``ssp`` and ``container`` write: one scenario x controller of an arm, from an FMU folder."""
    from ..experiments.arms import ROBOT_CONTROLLERS, ROBOT_SCENARIOS
    from ..experiments.scenarios import CONTROLLERS, SCENARIOS

    p.add_argument("--controller", default="composite", choices=sorted(set(CONTROLLERS) | set(ROBOT_CONTROLLERS)),
                   metavar="CONTROLLER", help=f"the controller: {_names(CONTROLLERS, ROBOT_CONTROLLERS)}")
    p.add_argument("--scenario", default="nominal", choices=sorted(set(SCENARIOS) | set(ROBOT_SCENARIOS)),
                   metavar="SCENARIO", help=f"the scenario: {_names(SCENARIOS, ROBOT_SCENARIOS)}")
    _fmu_dir_option(p)
    _build_option(p)
    _robot_option(p)


def _loop_options(p, scenario=True):
    """Options shared by `run` (one scenario) and `report` (all, or repeated --scenario/--controller)."""
    from ..experiments.scenarios import CONTROLLERS, SCENARIOS, STEP, STOP_TIME

    from ..experiments.arms import ROBOT_CONTROLLERS, ROBOT_SCENARIOS

    # the paper's arm and robots have different sets; _resolve_robot checks the pair
    scenarios = sorted(set(SCENARIOS) | set(ROBOT_SCENARIOS))
    controllers = sorted(set(CONTROLLERS) | set(ROBOT_CONTROLLERS))
    if scenario:
        p.add_argument("scenario", choices=scenarios, metavar="SCENARIO",
                       help=f"the scenario: {_names(SCENARIOS, ROBOT_SCENARIOS)}")
        p.add_argument("--controller", default="composite", choices=controllers, metavar="CONTROLLER",
                       help=f"the controller: {_names(CONTROLLERS, ROBOT_CONTROLLERS)}")
    else:
        p.add_argument("--controller", action="append", choices=controllers, metavar="CONTROLLER",
                       help=f"only these controllers (repeatable; default: every one of the arm: "
                            f"{_names(CONTROLLERS, ROBOT_CONTROLLERS)})")
    p.add_argument("--stop-time", type=float, default=STOP_TIME, help="horizon [s]")
    p.add_argument("--step", type=float, default=STEP, help="communication step [s]")
    _master_option(p)
    _fmu_dir_option(p)
    _build_option(p)
    _robot_option(p)
    _set_option(p)


def _master_option(p) -> None:
    p.add_argument("--master", default="gauss-seidel", choices=["gauss-seidel", "jacobi"],
                   help="co-simulation algorithm: gauss-seidel (the FMUs stepped in turn, each taking the "
                        "outputs just computed) or jacobi (every FMU takes those of the last communication point)")


def _fmu_dir_option(p, robot: bool = True) -> None:
    where = f"{DEFAULT_FMU_DIR}, for a robot {DEFAULT_FMU_DIR}/ROBOT" if robot else f"{DEFAULT_FMU_DIR}"
    p.add_argument("--fmu-dir", default=None,
                   help=f"where the built FMUs are (default: {where}, built there when one is missing)")


def _parser() -> Parser:
    # the docstring's first line without its reStructuredText markup
    parser = Parser(prog="flexcosim", description=__doc__.splitlines()[0].replace("``", "").strip(),
                    epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"flexcosim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build every FMU of the project (of one arm)")
    p.add_argument("--out", default=None,
                   help=f"output folder (default: {DEFAULT_FMU_DIR}, for a robot {DEFAULT_FMU_DIR}/ROBOT)")
    p.add_argument("--fmi", default="2", metavar="VERSIONS",
                   help="FMI versions: 2 (default), 3, or 2,3; FMI 3.0 FMUs go into the subfolder fmi3 of --out")
    _robot_option(p)
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("demo", help="build the FMUs and co-simulate the nominal scenario")
    p.add_argument("--out", default=None,
                   help="output folder (default: results/demo, for a robot results/demo-ROBOT)")
    p.add_argument("--fmu-dir", default=None,
                   help=f"where the FMUs are built (default: {DEFAULT_FMU_DIR}, for a robot {DEFAULT_FMU_DIR}/ROBOT)")
    _robot_option(p)
    from ..experiments.scenarios import STOP_TIME

    p.add_argument("--stop-time", type=float, default=None, help=f"horizon [s] (default: {STOP_TIME:g})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("run", help="co-simulate one scenario with one controller")
    _loop_options(p)
    p.add_argument("--fmi", type=int, default=2, choices=(2, 3),
                   help="FMI version of the FMUs: 2 (default) or 3 (then the default --fmu-dir is "
                        "the subfolder fmi3 of the usual one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (there is none unless "
                                                               "stderr is a terminal)")
    p.add_argument("--out", default=None, help="output folder (default: results/SCENARIO-CONTROLLER)")
    _reference_option(p)
    p.set_defaults(func=_cmd_run)

    from ..experiments.scenarios import CONTROLLERS, SCENARIOS

    from ..experiments.arms import ROBOT_CONTROLLERS, ROBOT_SCENARIOS

    p = sub.add_parser("report", help="every scenario x controller: Markdown table and figures")
    _loop_options(p, scenario=False)
    p.add_argument("--scenario", action="append", choices=sorted(set(SCENARIOS) | set(ROBOT_SCENARIOS)),
                   metavar="SCENARIO", help="only these scenarios (repeatable; default: every one of the arm: "
                                            f"{_names(SCENARIOS, ROBOT_SCENARIOS)})")
    p.add_argument("--out", default=None,
                   help="output folder (default: results/report, for a robot results/report-ROBOT)")
    p.add_argument("--readme", default=None,
                   help="also write the table between the report markers of this Markdown file (docs/results.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (there is none unless "
                                                            "stderr is a terminal)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("ssp", help="write the closed loop of a scenario as an SSP 1.0 archive")
    _closed_loop_options(p)
    p.add_argument("--out", required=True, help="the .ssp file to write (its folder is created)")
    _set_option(p)
    p.set_defaults(func=_cmd_ssp)

    from ..experiments.scenarios import STEP as loop_step, STOP_TIME as loop_stop

    p = sub.add_parser("container", help="write the closed loop of a scenario as one FMI 2.0 Co-Simulation FMU "
                                          "(needs the [container] extra)")
    _closed_loop_options(p)
    p.add_argument("--out", required=True, help="the container FMU to write, <identifier>.fmu (its folder is "
                                                "created)")
    p.add_argument("--step", type=float, default=loop_step,
                   help=f"the container's communication step [s] (default: {loop_step:g})")
    p.add_argument("--stop-time", type=float, default=loop_stop,
                   help=f"its default experiment's stop time [s] (default: {loop_stop:g})")
    p.add_argument("--scheduling", default="parallel", choices=("parallel", "sequential"),
                   help="parallel: every FMU steps on the previous point's values, our --master jacobi exactly; "
                        "sequential: plant, then controller, neither of our masters (default: parallel)")
    _set_option(p)
    p.set_defaults(func=_cmd_container)

    p = sub.add_parser("simulate", help="co-simulate any SSP 1.0 file with our master")
    p.add_argument("file", metavar="FILE", help="the .ssp archive")
    p.add_argument("--stop-time", type=float, default=None, help="horizon [s] (default: the SSP's default "
                                                                   "experiment)")
    p.add_argument("--step", type=float, default=None, help="communication step [s] (default: the SSP's "
                                                              "default experiment)")
    _master_option(p)
    p.add_argument("--loop-tolerance", type=float, default=1e-10,
                   help="algebraic loops: largest change of a torn variable in a pass, relative to "
                        "max(1, |value|), accepted as converged (default: %(default)g)")
    p.add_argument("--loop-iterations", type=int, default=100,
                   help="algebraic loops: passes allowed per communication point (default: %(default)s)")
    p.add_argument("--loop-method", default="auto", choices=["auto", "fixed-point", "newton", "none"],
                   help="algebraic loops: fixed-point iteration with Newton when it stalls (auto), one "
                        "of the two only, or refuse a system with a loop (none) (default: %(default)s)")
    p.add_argument("--out", default="results/simulate", help="output folder (default: %(default)s)")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("bench", help="time a macro step: FMI floor, in-process loop, our master, Ecos")
    p.add_argument("--fmu-dir", default=None,
                   help="time the FMUs in this folder (default: build them afresh from this code, into a "
                        "temporary folder)")
    _build_option(p)
    p.add_argument("--stop-time", type=float, default=2.0, help="simulated seconds per repeat (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported (default: %(default)s)")
    p.add_argument("--memory-steps", type=int, default=10 ** 6,
                   help="steps of the memory-flatness check, 0 to skip (default: %(default)s)")
    p.add_argument("--accuracy-stop-time", type=float, default=40.0,
                   help="horizon of the nominal tracking check [s] (default: %(default)s)")
    p.add_argument("--no-ecos", action="store_true",
                   help="skip the Ecos measurements (skipped anyway, with a note, when ecospy is not installed)")
    p.add_argument("--no-peers", action="store_true",
                   help="skip the whole-process runs of every host on one SSP and the FMU instantiation times")
    p.add_argument("--peer-stop-time", type=float, default=20.0,
                   help="horizon of each whole-process run [s] (default: %(default)s)")
    p.add_argument("--no-robots", action="store_true",
                   help="skip the UR5 and Panda loops (skipped anyway, with a note, without Pinocchio)")
    p.add_argument("--robot", dest="robots", action="append", default=None, metavar="ROBOT",
                   help="instead: time the loop of this robot (ur5, panda, a URDF file) against the two-link "
                        "loop in one run, with each loop's peak RSS (repeatable)")
    p.add_argument("--json", default=None, help="write every figure to this JSON file")
    p.add_argument("--markdown", default=None, help="write the Markdown table to this file")
    p.add_argument("--readme", default=None,
                   help="also write the table between the bench markers of this Markdown file (docs/studies/speed.md)")
    p.set_defaults(func=_cmd_bench)

    from ..experiments.gains import DEFAULT_PERIODS as STUDY_PERIODS
    from ..experiments.gains import DEFAULT_PLANTS as STUDY_PLANTS
    from ..experiments.gains import DEFAULT_SELECT as STUDY_SELECT
    from ..experiments.gains import SETTINGS
    from ..experiments.learning import DEFAULT_CONTROLLERS as DEFAULT_LEARNERS
    from ..experiments.learning import DEFAULT_PERIODS
    from ..experiments.scenarios import STEP, STOP_TIME
    from ..experiments.sweep import KINDS

    p = sub.add_parser("learn", help="learning curves: per-period error of scenarios x controllers")
    p.add_argument("scenario", nargs="+", choices=sorted(SCENARIOS) + ["all"],
                   help="scenarios to run, or all")
    p.add_argument("--controller", action="append", choices=sorted(CONTROLLERS),
                   help=f"controllers (repeatable; default: {', '.join(DEFAULT_LEARNERS)})")
    p.add_argument("--periods", type=int, default=DEFAULT_PERIODS,
                   help="periods of the reference (20 s each, or --reference's period) per run "
                        "(default: %(default)s; 50 is the long-run check, 1000 s)")
    p.add_argument("--step", type=float, default=STEP, help="communication step [s] (default: %(default)s)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="worker processes of a local cluster (default: one per CPU; 0: serial)")
    where.add_argument("--scheduler", default=None, help="address of an existing dask scheduler")
    _fmu_dir_option(p, robot=False)
    _build_option(p)
    p.add_argument("--readme", default=None,
                   help="also write the first-against-last-period table between the learning markers of this "
                        "Markdown file (docs/studies/learning.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", default=None, help="output folder (default: results/learn-SCENARIO)")
    _set_option(p)
    _reference_option(p)
    p.set_defaults(func=_cmd_learn)

    p = sub.add_parser("sweep", help="parameter sweep (Monte Carlo, stiffness map, gains study, or a robot's "
                                     "payload x stiffness) on dask.distributed")
    p.add_argument("kind", choices=list(KINDS))
    p.add_argument("--samples", type=int, default=None,
                   help="Monte Carlo draws (default 20), K values from 10 to 1000 N.m/rad (default 13) or "
                        "random configurations of the gains study (default 100)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="worker processes of a local cluster (default: one per CPU; 0: serial)")
    where.add_argument("--scheduler", default=None, help="address of an existing dask scheduler")
    p.add_argument("--controller", action="append", choices=sorted(CONTROLLERS),
                   help="controllers to sweep (repeatable; default: composite, and pd for stiffness and payload)")
    p.add_argument("--inertia", action="append", type=float,
                   help="motor inertia J [kg.m^2] crossed with K (repeatable; stiffness only)")
    p.add_argument("--k-range", type=float, nargs=2, default=[10.0, 1000.0], metavar=("KMIN", "KMAX"),
                   help="ends of the log-spaced K grid [N.m/rad] (default: 10 1000)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the Monte Carlo draws or random configurations (default: %(default)s)")
    p.add_argument("--stop-time", type=float, default=None,
                   help=f"horizon [s] (default: {STOP_TIME:g}; the gains study runs --periods instead)")
    p.add_argument("--step", type=float, default=STEP, help="communication step [s] (default: %(default)s)")
    _fmu_dir_option(p)
    _build_option(p)
    _robot_option(p)
    robot = p.add_argument_group("payload sweep (a robot's)")
    robot.add_argument("--payload", type=float, nargs="+", default=None, metavar="KG",
                       help="payload masses at the tool [kg] (default: 0 1 3 5)")
    robot.add_argument("--k-scale", type=float, nargs="+", default=None, metavar="FACTOR",
                       help="factors on every joint's stiffness (default: 0.333 1 3)")
    study = p.add_argument_group("gains study")
    study.add_argument("--base", default="composite", choices=sorted(CONTROLLERS),
                       help="preset whose settings are varied (default: %(default)s)")
    study.add_argument("--grid", action="append", metavar="NAME=V1,V2,...",
                       help="a grid over this setting instead of random draws (repeatable: crossed); "
                            f"settings: {', '.join(SETTINGS)}")
    study.add_argument("--plant", action="append",
                       help="plants to run: a scenario name or NAME=VALUE[,...] such as K=50 (repeatable; "
                            f"default: {', '.join(STUDY_PLANTS)})")
    study.add_argument("--select", action="append",
                       help="plants the configurations are ranked on; the others are held out (repeatable; "
                            f"default: {', '.join(STUDY_SELECT)})")
    study.add_argument("--periods", type=int, default=None,
                       help=f"periods of the reference per run (default: {STUDY_PERIODS})")
    p.add_argument("--speedup", action="store_true",
                   help="run the sweep on 1 worker first and report the speed-up of --workers")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows an interrupted run of this sweep left in --out and run only the rest")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", default=None, help="output folder (default: results/sweep-KIND)")
    _set_option(p)
    _reference_option(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("longrun", help="the long-run adaptation study: robust laws ranked on 1000 s runs over "
                                       "references and plants with measurement noise, held out on others")
    p.add_argument("--horizon", type=float, default=1000.0, help="simulated seconds per run (default: %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="dask worker processes (0: serially here; "
                                                          "default: %(default)s)")
    p.add_argument("--finalists", type=int, default=2, help="configurations run on the held-out family "
                                                            "(default: %(default)s)")
    p.add_argument("--out", default="results/longrun",
                   help="output folder; a study found there is resumed (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_longrun)

    p = sub.add_parser("check", help="FMI compliance checks of FMUs (ours or any); exit status 1 if it "
                                     "found problems")
    p.add_argument("fmu", nargs="*", metavar="FMU",
                   help="FMU files, or folders whose *.fmu are checked (default: every FMU of the project "
                        "in --fmu-dir)")
    _build_option(p)
    _fmu_dir_option(p)
    _robot_option(p)
    p.add_argument("--no-c-host", action="store_true",
                   help="run the FMUs in fmpy only: skip the runs in Ecos, OSP libcosim and our C host")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds per FMU run (default: %(default)s)")
    p.set_defaults(func=_cmd_check)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``flexcosim``; the exit status: 0, 1 (a failure while running), 2 (bad input) or 130 (Ctrl-C).

    ``check`` returns 1 when it found problems (it prints how many).
    """
    args = _parser().parse_args(argv)
    try:
        check_numbers(args)
        _resolve_robot(args)
        return args.func(args)
    except UsageError as exc:
        print(f"flexcosim {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, KeyError, RuntimeError, OSError, MemoryError, zipfile.BadZipFile) as exc:
        print(f"flexcosim {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
