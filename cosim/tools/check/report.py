""":func:`check_fmus`: several FMUs checked, and what ``flexcosim check`` prints of them."""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Sequence, TextIO

from ...engine.fmufile import fmi_version
from ..hosts import find_hosts, format_hosts
from .front import check_fmu
from .outcome import CHECKS, FAILED, NOT_RUN, SKIPPED, UNUSABLE, Outcome, Problem
from .portable import numpy_path_for, portability


@dataclass
class Summary:
    """What :func:`check_report` found.

    Attributes
    ----------
    problems : list of Problem
    not_checked : int
        Checks that could not run (``NOT_RUN``: a timeout, a crash of the
        run they compare with) on the FMUs that could be opened; not a pass,
        so ``flexcosim check`` exits 1 when there are any.
    """

    problems: List[Problem] = field(default_factory=list)
    not_checked: int = 0


def format_table(columns: Sequence[str], outcomes: Sequence[Dict[str, Outcome]]) -> str:
    """The check x FMU table, one row per check, one column per FMU."""
    def cell(o: Outcome) -> str:
        return f"FAIL ({len(o.problems)})" if o.status == FAILED else o.status

    first = max(len("check"), *(len(c) for c in CHECKS))
    widths = [max(len(c), 9) for c in columns]
    lines = ["  ".join([f"{'check':<{first}}"] + [f"{c:<{w}}" for c, w in zip(columns, widths)]).rstrip()]
    lines.append("  ".join(["-" * first] + ["-" * w for w in widths]))
    for name in CHECKS:
        lines.append("  ".join([f"{name:<{first}}"] + [f"{cell(o[name]):<{w}}" for o, w in
                                                       zip(outcomes, widths)]).rstrip())
    return "\n".join(lines)


def _usable(outcomes: Dict[str, Outcome]) -> bool:
    return not any(o.note == UNUSABLE for o in outcomes.values())


def _columns(paths: Sequence[Path]) -> List[str]:
    """The column names: the FMUs' stems, with their FMI version when FMI 2.0 and 3.0 FMUs are mixed
    (the project's FMUs have the same names in both)."""
    versions = [fmi_version(p).split(".")[0] for p in paths]
    if len(set(versions)) < 2:
        return [p.stem for p in paths]
    return [f"{p.stem} (FMI {v}.0)" if v else p.stem for p, v in zip(paths, versions)]


def _notes(name: str, outcomes: Dict[str, Outcome]) -> List[str]:
    """One note per reason a check of ``name`` was skipped or not run, naming the checks it covers."""
    by_reason: Dict[tuple, List[str]] = {}
    for check in CHECKS:
        o = outcomes[check]
        if o.status in (SKIPPED, NOT_RUN) and o.note:
            by_reason.setdefault((o.status, o.note), []).append(check)
    return [f"note: {name}: {', '.join(checks)} {status}: {note}" for (status, note), checks in by_reason.items()]


def _portability(path: Path, run: bool, timeout: float, out: TextIO) -> List[Problem]:
    """Print whether the FMU at ``path`` is portable (and how its run with every Python hidden went)."""
    version = fmi_version(path).split(".")[0]
    if version not in ("2", "3"):
        return []
    lines, problems = portability(path, int(version), timeout=timeout, run=run)
    for line in lines:
        print(line, file=out)
    return [Problem(path.name, "", message) for message in problems]


def check_report(paths: Iterable, *, out: TextIO = None, c_host: bool = True,
                 timeout: float = 600.0) -> Summary:
    """Check several FMUs; print the table, one line per problem and per reason checks were skipped.

    An FMU that cannot be opened or run here (not an FMU, no binary for this
    platform, its Python code missing) gets one problem line and no column.
    The last line counts the problems and, when there are any, the checks
    that could not run: ``0 problems, 8 not checked in 1 FMU``.

    Parameters
    ----------
    paths : iterable of path-like
    out : text stream, optional
        Where to print (default: standard output).
    c_host, timeout
        As for :func:`~cosim.tools.check.front.check_fmu`.
    """
    out = sys.stdout if out is None else out
    paths = [Path(p) for p in paths]
    all_outcomes, summary = [], Summary()
    for path in paths:
        outcomes: Dict[str, Outcome] = {}
        with numpy_path_for(path):  # a portable FMU computes without numba where it runs alone
            summary.problems += check_fmu(path, c_host=c_host, timeout=timeout, outcomes=outcomes)
        all_outcomes.append(outcomes)
    shown = [(path, o) for path, o in zip(paths, all_outcomes) if _usable(o)]
    names = _columns([path for path, _ in shown])
    if shown:
        print(format_table(names, [o for _, o in shown]), file=out)
        if c_host:
            print(format_hosts(find_hosts()), file=out)
    for name, (_, outcomes) in zip(names, shown):
        for line in _notes(name, outcomes):
            print(line, file=out)
        summary.not_checked += sum(o.status == NOT_RUN for o in outcomes.values())
    for path in paths:
        summary.problems += _portability(path, c_host, timeout, out)
    for problem in summary.problems:
        print(f"problem: {problem}", file=out)
    counts = f"{len(summary.problems)} problem{'s' if len(summary.problems) != 1 else ''}"
    if summary.not_checked:
        counts += f", {summary.not_checked} not checked"
    print(f"{counts} in {len(paths)} FMU{'s' if len(paths) != 1 else ''}", file=out)
    return summary


def check_fmus(paths: Iterable, *, out: TextIO = None, c_host: bool = True,
               timeout: float = 600.0) -> List[Problem]:
    """:func:`check_report`'s problems (the checks that could not run are in its summary line).

    Returns
    -------
    list of Problem
    """
    return check_report(paths, out=out, c_host=c_host, timeout=timeout).problems
