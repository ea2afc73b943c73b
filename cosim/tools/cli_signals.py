"""What ``flexcosim`` says and returns when SIGINT or SIGTERM stops a command.

A command's body marks the interrupt it lets through (an
:class:`~cosim.engine.interrupt.Interrupted`, or a plain ``KeyboardInterrupt``
from code that knows no better) with what it kept: ``where`` (the folder)
and, for a command that can go on from there, ``resume`` (the command line
that does); :func:`interrupted_line` makes the one line of stderr from them.
"""
from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import List, Optional, Sequence


def interrupt_status(exc: BaseException) -> int:
    """The exit status of a command stopped by ``exc``: 130 for SIGINT, 143 for SIGTERM."""
    from ..engine.interrupt import exit_code, signal_of

    return exit_code(signal_of(exc))


def interrupted_line(prefix: str, exc: BaseException) -> str:
    """``"flexcosim run: interrupted by SIGINT at t = 12.345 s; results so far in results/x/"``.

    The time is there when a co-simulation was stopped (``exc.time``), the folder when the command
    kept something (``exc.where``), then ``"; continue with: ..."`` when it can go on (``exc.resume``).
    """
    from ..engine.interrupt import signal_name, signal_of

    text = f"{prefix}: interrupted by {signal_name(signal_of(exc))}"
    at = getattr(exc, "time", None)
    if at is not None:
        text += f" at t = {at:.3f} s"
    where = getattr(exc, "where", None)
    if where is not None:
        text += f"; results so far in {Path(where)}/"
    resume = getattr(exc, "resume", None)
    if resume:
        text += f"; continue with: {resume}"
    return text


def command_line(argv: Optional[Sequence[str]], add: Sequence[str] = ()) -> str:
    """``flexcosim ARGS`` as a shell would take it, with the options ``add`` it lacks appended."""
    words: List[str] = list(sys.argv[1:] if argv is None else argv)
    words += [word for word in add if word not in words]
    return "flexcosim " + shlex.join(words)


def mark(exc: BaseException, where=None, resume: Optional[str] = None) -> BaseException:
    """Set ``where`` and ``resume`` on an interrupt that has none yet; return it (to raise again)."""
    if where is not None and getattr(exc, "where", None) is None:
        exc.where = Path(where)
    if resume is not None and getattr(exc, "resume", None) is None:
        exc.resume = resume
    return exc
