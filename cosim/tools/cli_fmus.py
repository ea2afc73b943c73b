"""The ``flexcosim`` commands about the FMUs themselves: ``bench`` (speed) and ``check`` (compliance)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Sequence

from .arguments import UsageError, check_output, unique
from .cli_inputs import arm_of, check_readme, ensure_fmus
from .cli_options import build_option, fmu_dir_option, robot_option


def _cmd_bench(args) -> int:
    from .bench import BEGIN, CTRL_ID, END, H, PLANT_ID
    from .bench import main as bench_main

    if args.robots and args.readme:
        raise UsageError("--readme writes the two-link speed table; with --robot use --markdown")
    if args.build and args.fmu_dir is None:
        raise UsageError("--build builds the FMUs into --fmu-dir: give the folder too")
    for robot in args.robots or ():
        args.robot = robot
        arm_of(args)  # a robot that cannot be used fails before anything is built
    for dest in ("stop_time", "accuracy_stop_time"):
        value, steps = getattr(args, dest), round(getattr(args, dest) / H)
        if steps < 1 or abs(value / H - steps) > 1e-9 * steps:
            raise UsageError(f"--{dest.replace('_', '-')} {value!r} must be a whole number of the bench's "
                             f"{H * 1e3:g} ms steps")
    check_output(args.json, "--json", "file")
    check_output(args.markdown, "--markdown", "file")
    check_readme(args.readme, BEGIN, END)
    if args.fmu_dir is not None and not args.robots:
        ensure_fmus(args, {PLANT_ID: "plant", CTRL_ID: "ctrl, controller composite"})
    return bench_main(args)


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
    from .check import check_report
    from ..fmi.specs import FMUS

    if args.fmu:
        if args.build or args.fmu_dir_given:
            raise UsageError("--fmu-dir and --build are for the project's FMUs: give either FMU files or --fmu-dir")
        paths = _check_paths(args.fmu)
    else:
        models = [spec.model_identifier for spec in FMUS]
        ensure_fmus(args, models, read=False)  # a corrupt one is a problem check reports
        paths = [Path(args.fmu_dir) / f"{m}.fmu" for m in models]
    summary = check_report(paths, c_host=not args.no_c_host, timeout=args.timeout)
    # 1, not the count (which check_report prints): 2 is bad input in every command; a check that
    # could not run is not a pass
    return 1 if summary.problems or summary.not_checked else 0


def make_built_portable(paths: Sequence[Path]) -> None:
    """``build --portable``: make the FMUs just built portable, per FMI version; say what stayed ordinary."""
    from ..engine.fmufile import fmi_version
    from ..fmi.portable import make_portable

    for version in (2, 3):
        mine = [Path(p) for p in paths if fmi_version(p).split(".")[0] == str(version)]
        if not mine:
            continue
        manifest, left = make_portable(mine, version)
        for fmu, packages in left.items():
            print(f"{fmu.name}: left ordinary: it imports {', '.join(packages)}, which a portable FMU does not "
                  f"carry (its binary libraries would have to be bundled too; see docs/guide/portable.md)")
        if manifest is not None:
            sizes = ", ".join(f"{p.name} {p.stat().st_size / 1e6:.1f} MB" for p in mine if p not in left)
            print(f"FMI {version}.0, portable: Python {manifest['python']}, numpy {manifest['numpy']['numpy']}, "
                  f"needs Linux x86_64 with glibc >= {manifest['glibc']}; {sizes}")


def add_bench_command(sub) -> None:
    """The parser of ``bench``."""
    p = sub.add_parser("bench", help="time a macro step: FMI floor, in-process loop, our master, Ecos")
    p.add_argument("--fmu-dir", default=None,
                   help="time the FMUs in this folder (default: build them afresh from this code, into a "
                        "temporary folder)")
    build_option(p)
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


def add_check_command(sub) -> None:
    """The parser of ``check``."""
    p = sub.add_parser("check", help="FMI compliance checks of FMUs (ours or any); exit status 1 if it "
                                     "found problems or a check could not run")
    p.add_argument("fmu", nargs="*", metavar="FMU",
                   help="FMU files, or folders whose *.fmu are checked (default: every FMU of the project "
                        "in --fmu-dir)")
    build_option(p)
    fmu_dir_option(p)
    robot_option(p)
    p.add_argument("--no-c-host", action="store_true",
                   help="run the FMUs in fmpy only: skip the runs in Ecos, OSP libcosim and our C host")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds per FMU run (default: %(default)s)")
    p.set_defaults(func=_cmd_check)
