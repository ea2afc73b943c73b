""":func:`check_fmus`: several FMUs checked, and what ``flexcosim check`` prints of them."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Dict, Iterable, List, Sequence, TextIO

from ..hosts import find_hosts, format_hosts
from .front import check_fmu
from .outcome import CHECKS, FAILED, NOT_RUN, SKIPPED, Outcome, Problem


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


def check_fmus(paths: Iterable, *, out: TextIO = None, c_host: bool = True,
               timeout: float = 600.0) -> List[Problem]:
    """Check several FMUs; print the table, one line per problem and per skipped check.

    Parameters
    ----------
    paths : iterable of path-like
    out : text stream, optional
        Where to print (default: standard output).
    c_host, timeout
        As for :func:`~cosim.tools.check.front.check_fmu`.

    Returns
    -------
    list of Problem
    """
    out = sys.stdout if out is None else out
    paths = [Path(p) for p in paths]
    all_outcomes, problems = [], []
    for path in paths:
        outcomes: Dict[str, Outcome] = {}
        problems += check_fmu(path, c_host=c_host, timeout=timeout, outcomes=outcomes)
        all_outcomes.append(outcomes)
    names = [p.stem for p in paths]
    print(format_table(names, all_outcomes), file=out)
    if c_host:
        print(format_hosts(find_hosts()), file=out)
    for name, outcomes in zip(names, all_outcomes):
        for check in CHECKS:
            o = outcomes[check]
            if o.status in (SKIPPED, NOT_RUN) and o.note:
                print(f"note: {name}: {check} {o.status}: {o.note}", file=out)
    for problem in problems:
        print(f"problem: {problem}", file=out)
    print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''} in {len(paths)} FMU"
          f"{'s' if len(paths) != 1 else ''}", file=out)
    return problems
