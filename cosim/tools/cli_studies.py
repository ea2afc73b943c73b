"""The ``flexcosim`` studies: learn (learning curves), sweep (a sweep kind on dask), longrun."""
from __future__ import annotations

import math
from pathlib import Path

from .arguments import UsageError, check_horizon, check_output, one_line, unique
from .cli_inputs import (check_readme, ensure_fmus, loop_fmus, overrides_of, progress, recording_of, reference_of,
                         tagged_folder)
from .cli_options import (build_option, dask_options, fmu_dir_option, output_options, reference_option, robot_option,
                          set_option)
from .cli_signals import command_line, mark
from .readme import replace_between_markers

_LEARNING_MARKERS = ("<!-- learning:begin (written by flexcosim learn --readme) -->", "<!-- learning:end -->")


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


def _refuse_varied_sets(texts, study) -> None:
    """A ``--set`` of what the sweep ``study`` varies is a usage error, before anything runs.

    The variables are compared as written (a bare array name stands for its
    elements); a malformed ``--set`` is left to :func:`overrides_of`, which says why.
    """
    from ..experiments.overrides import OverrideError, parse_assignment
    from ..experiments.sweepkind import refused_set

    given = []
    for text in texts or ():
        try:
            given.append((parse_assignment(text)[0], text))
        except OverrideError:
            continue
    clash = refused_set(study, given)
    if clash:
        raise UsageError(clash)


def _check_task_timeout(args) -> None:
    """``--task-timeout``: a positive number of seconds, and workers to stop."""
    if args.task_timeout is not None and not args.task_timeout > 0:
        raise UsageError(f"--task-timeout {args.task_timeout:g}: must be > 0 seconds")
    if args.task_timeout is not None and args.workers == 0:
        raise UsageError("--task-timeout needs workers: a run that hangs cannot be stopped in this process")


def _task_timeout_option(p) -> None:
    p.add_argument("--task-timeout", type=float, default=None, metavar="SECONDS",
                   help="stop a run still going after SECONDS on a worker: its row says 'timed out' and the "
                        "worker is restarted (default: no limit; needs workers)")


def _cmd_sweep(args) -> int:
    from ..experiments import gains as gs
    from ..experiments.learning import horizon
    from ..experiments.scenarios import STOP_TIME
    from ..experiments.sweep import DEFAULT_CONTROLLERS, format_summary, sweep, sweep_kind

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
    _check_task_timeout(args)
    grid = _sweep_grid_and_plants(args, gs)
    if args.kind == "gains":
        periods = gs.DEFAULT_PERIODS if args.periods is None else args.periods
        check_horizon(horizon(periods), args.step, f"--periods {periods} ({horizon(periods):g} s)")
        controllers = [args.base, gs.BASELINE]
    elif args.kind == "payload" and args.kind not in args.arm.SWEEPS:
        raise UsageError("sweep payload is for a robot: give --robot (ur5, panda or a URDF file)")
    else:
        check_horizon(STOP_TIME if args.stop_time is None else args.stop_time, args.step)
        controllers = args.controller or list(DEFAULT_CONTROLLERS[args.kind])
    if args.kind not in args.arm.SWEEPS:
        raise UsageError(f"sweep {args.kind} varies the paper's arm; on --robot {args.robot}, sweep payload")
    if args.kind != "payload" and (args.payload or args.k_scale):
        raise UsageError("--payload and --k-scale belong to sweep payload")
    reference = reference_of(args, args.arm.n)
    options = dict(samples=args.samples, seed=args.seed, controllers=args.controller, inertias=args.inertia,
                   k_range=tuple(args.k_range), plants=args.plant, select=args.select, grid=grid,
                   base=args.base, periods=args.periods, arm=args.arm, payloads=args.payload,
                   k_scales=args.k_scale)
    _refuse_varied_sets(args.set, sweep_kind(args.kind, **options))
    out = Path(args.out or tagged_folder(f"results/sweep-{args.kind}", args.arm))
    check_output(out, "--out")
    ensure_fmus(args, loop_fmus(args, controllers))
    # the gains study's PD baseline takes the plant's values only (gains.baseline_overrides)
    overrides = overrides_of(args, [args.base] if args.kind == "gains" else controllers)
    try:
        info = sweep(args.kind, out, Path(args.fmu_dir), stop_time=args.stop_time, step=args.step,
                     workers=args.workers, scheduler=args.scheduler, speedup=args.speedup, progress=progress(args),
                     overrides=overrides, resume=args.resume,
                     reference=None if reference is None else args.reference,
                     task_timeout=args.task_timeout, runner=_runner(args, "sweep"), **options)
    except KeyboardInterrupt as exc:
        # the journal in --out keeps every finished row: --resume runs only the rest
        raise mark(exc, out, command_line(args.argv, ["--resume"]))
    print(format_summary(info))
    print(f"table, figures and summary in {out}/")
    return 0


def _cmd_learn(args) -> int:
    from ..experiments.learning import DEFAULT_CONTROLLERS, PERIOD, horizon, learning_curves
    from ..experiments.runs import RunSpecError
    from ..experiments.scenarios import SCENARIOS

    check_readme(args.readme, *_LEARNING_MARKERS)
    reference = reference_of(args)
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
    _check_task_timeout(args)
    ensure_fmus(args, loop_fmus(args, controllers))
    overrides = overrides_of(args, controllers)
    recording = recording_of(args, args.step, optional=True)
    try:
        done = learning_curves(out, Path(args.fmu_dir), scenarios, controllers,
                               args.periods, args.step, workers=args.workers, scheduler=args.scheduler,
                               progress=progress(args), overrides=overrides, reference=args.reference,
                               task_timeout=args.task_timeout, runner=_runner(args, "sweep"), **recording)
    except RunSpecError as exc:
        raise UsageError(one_line(exc)) from None
    except KeyboardInterrupt as exc:
        raise mark(exc, out)
    table = (out / "ablation.md").read_text()
    print(table)
    if args.readme:
        replace_between_markers(Path(args.readme), table, *_LEARNING_MARKERS)
        print(f"updated the learning section of {args.readme}")
    n = len(done['rows'])
    print(f"{n} run{'s' if n != 1 else ''} in {done['wall_time_s']:.1f} s; tables and figures in {out}/")
    return 0


def _cmd_longrun(args) -> int:
    import dataclasses

    from ..experiments.frontier import PLANS, write_frontier
    from ..experiments.longrun import DEFAULT_PLAN, study

    if not (math.isfinite(args.horizon) and args.horizon > 0.0):
        raise UsageError(f"--horizon {args.horizon!r}: must be a finite number of seconds > 0")
    if args.workers < 0:
        raise UsageError(f"--workers {args.workers}: must be >= 0")
    _check_task_timeout(args)
    frontier = args.plan in PLANS
    base = PLANS[args.plan] if frontier else DEFAULT_PLAN
    plan = dataclasses.replace(base, horizon=args.horizon,
                               finalists=base.finalists if args.finalists is None else args.finalists)
    out = Path(args.out or f"results/{args.plan}")
    check_output(out, "--out")
    try:
        info = study(out, plan, workers=args.workers, progress=progress(args), runner=_runner(args, "longrun"),
                     report=write_frontier if frontier else None, task_timeout=args.task_timeout)
    except KeyboardInterrupt as exc:
        # the study's journal in --out keeps every finished run: the same command resumes it
        raise mark(exc, out, command_line(args.argv))
    print((out / "frontier.md" if frontier else out / "ranking.md").read_text())
    print((out / "heldout.md").read_text().split("\n\n")[2])
    print(f"{info['runs']} runs, {info['task_seconds']:.0f} s of task time "
          f"({info['task_seconds_per_simulated_second'] * 1e3:.0f} ms per simulated second); "
          f"finalists {', '.join(info['finalists'])}; tables and figures in {out}/")
    return 0


def _outputs(p, out: str) -> None:
    """The options a study ends with: --no-progress, --out (``out`` its help), --set, --reference."""
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--out", default=None, help=out)
    set_option(p)
    reference_option(p)


def _runner(args, kind: str):
    """The study simulator's runner of a ``longrun`` or a ``sweep`` (and learn) at ``--engine compiled``, else None."""
    if args.engine != "compiled":
        return None
    from ..experiments import studysim

    return studysim.longrun_runner if kind == "longrun" else studysim.sweep_outcome


def _engine_option(p, which: str) -> None:
    """``--engine``: the study simulator or the FMUs for ``which``."""
    p.add_argument("--engine", choices=("compiled", "fmu"), default="compiled",
                   help=f"compiled: {which} run on the study simulator where it covers them (the two-link arm; "
                        "needs numba), the rest through the FMUs; fmu: every run through the FMUs "
                        "(default: %(default)s)")


def add_study_commands(sub) -> None:
    """The parsers of learn, sweep and longrun, in that order."""
    from controller_fmu.presets import SETTINGS

    from ..experiments.arms import PaperArm
    from ..experiments.gains import DEFAULT_PERIODS as STUDY_PERIODS
    from ..experiments.gains import DEFAULT_PLANTS as STUDY_PLANTS
    from ..experiments.gains import DEFAULT_SELECT as STUDY_SELECT
    from ..experiments.learning import DEFAULT_CONTROLLERS as DEFAULT_LEARNERS
    from ..experiments.learning import DEFAULT_PERIODS
    from ..experiments.scenarios import SCENARIOS, STEP, STOP_TIME
    from ..experiments.sweep import KINDS

    # the paper arm's names; on a robot, resolve_robot refuses those it does not have
    controllers = sorted(PaperArm.controllers())

    p = sub.add_parser("learn", help="learning curves: per-period error of scenarios x controllers")
    p.add_argument("scenario", nargs="+", choices=sorted(SCENARIOS) + ["all"],
                   help="scenarios to run, or all")
    p.add_argument("--controller", action="append", choices=controllers,
                   help=f"controllers (repeatable; default: {', '.join(DEFAULT_LEARNERS)})")
    p.add_argument("--periods", type=int, default=DEFAULT_PERIODS,
                   help="periods of the reference (20 s each, or --reference's period) per run "
                        "(default: %(default)s; 50 is the long-run check, 1000 s)")
    p.add_argument("--step", type=float, default=STEP, help="communication step [s] (default: %(default)s)")
    dask_options(p)
    _task_timeout_option(p)
    _engine_option(p, "the runs at --workers 0 that record no time series")
    fmu_dir_option(p, robot=False)
    build_option(p)
    p.add_argument("--readme", default=None,
                   help="also write the first-against-last-period table between the learning markers of this "
                        "Markdown file (docs/studies/learning.md)")
    _outputs(p, "output folder (default: results/learn-SCENARIO)")
    output_options(p, "also write each run's time series to a file of this name in --out/SCENARIO-CONTROLLER/ "
                      "(written when one of --output, --output-interval, --results is given); its suffix chooses "
                      "the format")
    p.set_defaults(func=_cmd_learn)

    p = sub.add_parser("sweep", help="parameter sweep (Monte Carlo, stiffness map, gains study, or a robot's "
                                     "payload x stiffness) on dask.distributed")
    p.add_argument("kind", choices=list(KINDS))
    p.add_argument("--samples", type=int, default=None,
                   help="Monte Carlo draws (default 20), K values from 10 to 1000 N.m/rad (default 13) or "
                        "random configurations of the gains study (default 100)")
    dask_options(p)
    p.add_argument("--controller", action="append", choices=controllers,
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
    fmu_dir_option(p)
    build_option(p)
    robot_option(p)
    robot = p.add_argument_group("payload sweep (a robot's)")
    robot.add_argument("--payload", type=float, nargs="+", default=None, metavar="KG",
                       help="payload masses at the tool [kg] (default: 0 1 3 5)")
    robot.add_argument("--k-scale", type=float, nargs="+", default=None, metavar="FACTOR",
                       help="factors on every joint's stiffness (default: 0.333 1 3)")
    study = p.add_argument_group("gains study")
    study.add_argument("--base", default="composite", choices=controllers,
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
    _engine_option(study, "the gains study's runs at --workers 0")
    p.add_argument("--speedup", action="store_true",
                   help="run the sweep on 1 worker first and report the speed-up of --workers")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows an interrupted run of this sweep left in --out and run only the rest")
    _task_timeout_option(p)
    _outputs(p, "output folder (default: results/sweep-KIND)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("longrun", help="the long-run adaptation study: robust laws ranked on 1000 s runs over "
                                       "references and plants with measurement noise, held out on others")
    p.add_argument("--horizon", type=float, default=1000.0, help="simulated seconds per run (default: %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="dask worker processes (0: serially here; "
                                                          "default: %(default)s)")
    p.add_argument("--engine", choices=("compiled", "inprocess"), default="compiled",
                   help="compiled: the study simulator, --workers threads here (needs numba, else inprocess); "
                        "inprocess: the model objects' loop, one dask task per run (default: %(default)s)")
    p.add_argument("--plan", choices=("longrun", "frontier", "lag", "rigid"), default="longrun",
                   help="longrun: the robust laws of the long-run study (2 references x 3 plants); frontier: "
                        "hidden sizes, rates, bounds, leaks and the composite adaptation on 24 members, held "
                        "out on 12; lag: the lag normalisation on the same members; rigid: the rigid network "
                        "alone with it (default: %(default)s)")
    _task_timeout_option(p)
    p.add_argument("--finalists", type=int, default=None, help="configurations run on the held-out family "
                                                               "(default: the plan's, 2 or 3)")
    p.add_argument("--out", default=None,
                   help="output folder; a study found there is resumed (default: results/PLAN)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_longrun)
