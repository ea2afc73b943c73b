"""What the options of a ``flexcosim`` command name, resolved and checked before it runs.

The arm of ``--robot`` and the scenarios and controllers it has; the FMUs a
command opens (built into the default folder when missing, read to catch a
corrupt one); the ``--set`` values, ``--reference`` and ``--readme``. Each
bad value is a :class:`~cosim.tools.arguments.UsageError` naming its option
(exit status 2), raised before anything runs.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional, Sequence

from .arguments import UsageError, check_output, one_line, unique

DEFAULT_FMU_DIR = Path("build/fmus")
#: How the robots' dependencies are installed, from the package index and from a clone.
ROBOTS_EXTRA = "pip install 'flexjoint-cosim[robots]' (from a clone: pip install -e '.[robots]')"


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def progress(args) -> bool:
    """Whether a command shows its progress bar: in a terminal, unless --no-progress.

    For `run` and `demo` that is the master's bar; `report`, `sweep` and
    `learn` show one bar over their runs.

    True rather than the master's None, which shows a bar only when the loop
    alone is expected to take more than 3 s: the loop of a 40 s nominal run
    takes about that, the whole command 4-6 s (extraction, CSV, figures), and
    the estimate left those seconds silent.
    """
    return not args.no_progress and _stderr_is_tty()


def arm_of(args):
    """The arm of ``--robot`` (the paper's without the option); a robot that cannot be used is a
    usage error naming it."""
    from ..experiments.arms import arm

    try:
        return arm(getattr(args, "robot", "paper"))
    except ValueError as exc:
        raise UsageError(f"--robot {args.robot}: {one_line(exc)}") from None


def resolve_robot(args) -> None:
    """Fill ``args.arm`` and the FMU folder a robot's commands default to (build/fmus/ROBOT).

    ``args.fmu_dir_given`` records whether ``--fmu-dir`` was given: a folder of
    the user's is never written into without ``--build``; ``args.out_given``
    whether ``--out`` was (`build --fmi 3` defaults to the subfolder fmi3).
    """
    args.fmu_dir_given = getattr(args, "fmu_dir", None) is not None
    if not hasattr(args, "robot"):
        if hasattr(args, "fmu_dir") and args.fmu_dir is None and args.command != "bench":
            args.fmu_dir = str(DEFAULT_FMU_DIR)
        return
    args.arm = arm_of(args)
    args.out_given = getattr(args, "out", None) is not None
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


def tagged_folder(folder: str, arm) -> str:
    """``folder``, or ``folder-ROBOT`` on a robot: the default output folder of a command."""
    return f"{folder}-{arm.tag}" if arm.tag else folder


def build_command(args) -> str:
    """The ``flexcosim build`` command that puts the FMUs of ``args`` into its ``--fmu-dir``."""
    robot = getattr(args, "robot", "paper")
    return f"flexcosim build{'' if robot == 'paper' else f' --robot {robot}'} --out {args.fmu_dir}"


def loop_fmus(args, controllers: Sequence[str]) -> dict:
    """``{model identifier: component}`` of the FMUs a run of ``controllers`` opens, plant first."""
    from ..experiments.arms import PLANT_MODEL

    arm = getattr(args, "arm", None) or arm_of(args)
    by_model: dict = {}
    for name in controllers:
        by_model.setdefault(arm.controller(name)[0], []).append(name)
    out = {PLANT_MODEL: "plant"}
    for model, names in by_model.items():
        out[model] = f"ctrl, controller{'s' if len(names) > 1 else ''} {', '.join(names)}"
    return out


def build_into(arm, fmu_dir: Path, fmi: int = 2, models: Optional[Sequence[str]] = None,
               scalar_ports: bool = False) -> List[Path]:
    """Build the FMI ``fmi`` (2 or 3) FMUs of ``arm`` (None: the paper's) into ``fmu_dir`` itself.

    ``models``: only these model identifiers (default: every FMU of the arm).
    ``scalar_ports``: FMI 3.0 FMUs without arrays (:func:`cosim.fmi.export.build_fmu`).
    FMI 2.0 FMUs get their cross-check files beside them
    (:func:`cosim.fmi.export.build_all`); the FMI 3.0 ones share one front
    binary, compiled once. Returns the paths of the FMUs, plant first.
    """
    import tempfile

    from ..experiments.arms import arm as paper_arm
    from ..fmi.export import build_all, build_fmu, compile_proxy

    specs = [s for s in (arm or paper_arm()).fmu_specs() if models is None or s.model_identifier in models]
    if fmi == 2:
        return build_all(fmu_dir, specs)
    with tempfile.TemporaryDirectory(prefix="flexcosim_proxy_") as tmp:
        proxy = compile_proxy(Path(tmp), fmi)
        return [build_fmu(spec, fmu_dir, proxy, fmi, scalar_ports=scalar_ports) for spec in specs]


def ensure_fmus(args, models, read: bool = True) -> Path:
    """Make sure the FMUs ``models`` are in ``args.fmu_dir`` and are FMUs; return the folder.

    ``models`` is a sequence of model identifiers or ``{model: component}``
    (the component is named in errors). With ``read``, each one's
    modelDescription is read and its binary for this platform and (a Python
    FMU) its Python code looked for: a file that is not an FMU, or one that
    cannot run here, is a usage error naming it and what is missing. Missing FMUs are built when
    ``--fmu-dir`` was not given (the default folder, said on stderr) or
    ``--build`` was; otherwise they are a usage error with the command that
    builds them.
    """
    from ..engine.errors import UnsupportedFMUError
    from ..engine.fmufile import check_fmu_file, read_description

    components = dict(models) if isinstance(models, dict) else {m: None for m in models}
    fmu_dir = Path(args.fmu_dir)
    missing = [m for m in components if not (fmu_dir / f"{m}.fmu").exists()]
    if missing:
        names = ", ".join(f"{m}.fmu" for m in missing)
        if getattr(args, "fmu_dir_given", False) and not getattr(args, "build", False):
            raise UsageError(f"{names} not found in {fmu_dir}: run `{build_command(args)}` first "
                             f"(or add --build to build {'them' if len(missing) > 1 else 'it'} there)")
        print(f"flexcosim {args.command}: {names} not in {fmu_dir}: building "
              f"{'them' if len(missing) > 1 else 'it'} there", file=sys.stderr, flush=True)
        build_into(getattr(args, "arm", None), fmu_dir, getattr(args, "fmi", 2), missing)
    for model, component in components.items() if read else ():
        try:
            read_description(fmu_dir / f"{model}.fmu", component)
            check_fmu_file(fmu_dir / f"{model}.fmu", component, runnable=True)
        except UnsupportedFMUError as exc:
            hint = "" if getattr(args, "fmu_dir_given", False) else f"; rebuild it with `{build_command(args)}`"
            raise UsageError(f"{exc}{hint}") from None
    return fmu_dir


def overrides_of(args, controllers: Sequence[str]) -> dict:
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


def check_readme(path: Optional[str], begin: str, end: str) -> None:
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


def reference_of(args, n: int = 2):
    """The parsed ``--reference`` of ``args`` (None if not given); a bad one is a usage error."""
    from ..experiments.references import ReferenceError, parse_reference

    if args.reference is None:
        return None
    try:
        return parse_reference(args.reference, n)
    except ReferenceError as exc:
        # the file is the option's value: named once, as the option
        text = exc.reason
        raise UsageError(text if text.startswith("--reference") else f"--reference {args.reference}: {text}") from None


def recording_of(args, step: float, optional: bool = False) -> dict:
    """The keywords of a run from ``--output``, ``--output-interval`` and ``--results``, checked.

    ``optional``: the command writes results files only when one of the three is given (report,
    learn); without any, ``results`` is None.

    Raises
    ------
    UsageError
        An interval that is no whole multiple of ``step``, a results name with a folder in it or of
        an unknown format.
    """
    from ..engine.master import interval_steps
    from ..engine.result import check_result_name

    results = args.results or "results.csv"
    if Path(results).name != results:
        raise UsageError(f"--results {results}: the name of a file in --out, without a folder")
    try:
        check_result_name(results)
    except ValueError as exc:
        raise UsageError(f"--results {one_line(exc)}") from None
    if args.output_interval is not None:
        try:
            interval_steps(args.output_interval, step)
        except ValueError as exc:
            raise UsageError(f"--output-interval: {one_line(exc)}") from None
    given = args.results or args.output or args.output_interval is not None
    return dict(output=unique(args.output) if args.output else None, output_interval=args.output_interval,
                results=results if given or not optional else None)
