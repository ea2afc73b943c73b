"""What the ``flexcosim`` command line accepts, and how it says no.

Exit statuses
-------------
==== ==================================================================
0    done (``check``: every FMU passed)
1    a failure while running, or ``check`` found problems or could not run
     a check (it prints how many)
2    bad input, found before anything runs: argparse's own errors
     (:class:`Parser`) and :class:`UsageError`, raised by the checks here and
     by the sub-commands (a bad value names its option; a missing or corrupt
     FMU, or one without a binary for this platform or its Python code,
     names the file and the component it is for), and the engine's errors
     for an unusable FMU or an unknown variable inside an SSP
130  interrupted (Ctrl-C)
143  stopped by SIGTERM
==== ==================================================================

On either signal the command keeps what ran so far and says where in one
line (:mod:`cosim.tools.cli_signals`).

Every error is one line on stderr. ``check`` used to exit with its number
of problems, which made two problems look like a usage error; a count is
printed instead, and 2 means bad input in every command.

Outputs
-------
``--out``, ``--json``, ``--markdown`` and ``--readme`` are checked before a
command runs (:func:`check_output`): a folder output that is an existing
file, a file output that is a folder, or a place that cannot be written
fails at once with status 2, not after the whole simulation.

Negative numbers
----------------
argparse takes an argument that starts with ``-`` for an option unless it
matches its "negative number" pattern, which (before Python 3.13) knows
neither exponents nor ``inf``: ``--step -1e-3`` failed with "expected one
argument", so the value never reached the check that would name it.
:class:`Parser` widens that pattern to every number ``float()`` reads. It
is the attribute ``_negative_number_matcher`` that argparse itself consults
(Python 3.13 widened it the same way); the project defines no option that
looks like a number, the one case in which argparse ignores the pattern.
``--step=-1e-3`` works with any argparse.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Iterable, Optional

#: A negative number as ``float()`` reads it: ``-1``, ``-.5``, ``-1e-3``, ``-2.5E+4``, ``-inf``, ``-nan``.
NEGATIVE_NUMBER = re.compile(r"^-(?:(?:\d[\d_]*\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|inf|infinity|nan)$",
                             re.IGNORECASE)

#: Options (by ``dest``) whose values must be finite and > 0.
POSITIVE = ("stop_time", "step", "accuracy_stop_time", "timeout", "loop_tolerance")
#: Options (by ``dest``) that count something and must be >= 1.
AT_LEAST_ONE = ("samples", "periods", "repeats", "loop_iterations", "finalists")
#: Options (by ``dest``) that must be >= 0 (0 means "none" or "serial"; a seed is >= 0 for numpy).
NON_NEGATIVE = ("workers", "memory_steps", "seed")
#: Options (by ``dest``) taking several values, each finite and > 0.
POSITIVE_EACH = ("inertia", "k_range", "k_scale")
#: Options (by ``dest``) taking several values, each finite and >= 0.
NON_NEGATIVE_EACH = ("payload",)


class UsageError(ValueError):
    """Bad command-line input found after parsing; ``flexcosim`` exits with status 2."""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help that shows every option's default, as ``ArgumentDefaultsHelpFormatter`` does.

    Unlike that formatter it adds nothing where the help already says its
    default (several defaults depend on ``--robot`` and are spelt out), nor
    for flags and options whose default is "none"; descriptions and epilogs
    keep their line breaks.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or not action.option_strings:
            return text
        default = action.default
        if action.nargs == 0 or any(default is x for x in (None, False, True, argparse.SUPPRESS)) or default == []:
            return text
        shown = " ".join(map(str, action.default)) if isinstance(action.default, (list, tuple)) else "%(default)s"
        return f"{text} (default: {shown})"


class Parser(argparse.ArgumentParser):
    """argparse with negative numbers in scientific notation, defaults in the help and one-line errors.

    Sub-command parsers are of the same class (argparse makes them with
    ``type(parent)``), and so get the same help formatter.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str):
        # argparse prints the whole usage (a dozen lines for `sweep`) before the
        # message; one line and a pointer to -h say the same
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


def option(dest: str) -> str:
    """``"stop_time"`` -> ``"--stop-time"``."""
    return "--" + dest.replace("_", "-")


def check_numbers(args: argparse.Namespace) -> None:
    """Check the numeric options ``args`` has (see :data:`POSITIVE` and the others).

    Raises
    ------
    UsageError
        Naming the option and its value, e.g. ``--step -0.001 must be > 0``.
    """
    def positive(dest, value):
        if not math.isfinite(value):
            raise UsageError(f"{option(dest)} {value!r} is not a finite number")
        if not value > 0:
            raise UsageError(f"{option(dest)} {value!r} must be > 0")

    for dest in POSITIVE:
        value = getattr(args, dest, None)
        if value is not None:
            positive(dest, value)
    for dest in POSITIVE_EACH:
        for value in getattr(args, dest, None) or ():
            positive(dest, value)
    for dest in NON_NEGATIVE_EACH:
        for value in getattr(args, dest, None) or ():
            if not math.isfinite(value):
                raise UsageError(f"{option(dest)} {value!r} is not a finite number")
            if value < 0:
                raise UsageError(f"{option(dest)} {value!r} must be >= 0")
    for dest, low in [(d, 1) for d in AT_LEAST_ONE] + [(d, 0) for d in NON_NEGATIVE]:
        value = getattr(args, dest, None)
        if value is not None and value < low:
            raise UsageError(f"{option(dest)} {value!r} must be >= {low}")


def check_horizon(stop_time: float, step: float, what: Optional[str] = None) -> None:
    """The horizon must be a whole number of steps (the master's rule, checked before anything starts).

    Parameters
    ----------
    stop_time, step : float
        Horizon and communication step [s], both already checked > 0.
    what : str, optional
        How the horizon was given (default ``--stop-time <value>``).
    """
    from ..engine.master import step_count

    what = what or f"--stop-time {stop_time!r}"
    try:
        step_count(0.0, stop_time, step)
    except ValueError as exc:
        if "whole number" in str(exc):
            raise UsageError(f"{what} is not a whole number of steps of --step {step!r}") from None
        raise UsageError(f"{what} and --step {step!r}: {exc}") from None


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line, without the quotes ``str(KeyError)`` adds."""
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        text = exc.args[0]
    else:
        text = str(exc) or type(exc).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


def unique(names: Iterable[str]) -> list:
    """``names`` without repeats, in order."""
    return list(dict.fromkeys(names))


def check_output(path, opt: str, kind: str = "folder") -> None:
    """Refuse, before anything runs, an output that the command could not write at its end.

    Parameters
    ----------
    path : path-like or None
        The value of the option (None: nothing to check).
    opt : str
        The option, named in the error (``"--out"``).
    kind : {"folder", "file"}
        A folder the command creates and fills, or a file it writes (and
        whose folder it creates).

    Raises
    ------
    UsageError
        ``--out results/x: is a file, not a folder``, ``... is a folder, not
        a file``, ``... is inside results/x, which is a file``, or ``cannot
        write into FOLDER`` (with the system's reason when making a folder there failed).
    """
    if path is None:
        return
    path = Path(path)
    shown = f"{opt} {path}"
    if path.exists():
        if kind == "folder" and not path.is_dir():
            raise UsageError(f"{shown}: is a file, not a folder")
        if kind == "file" and path.is_dir():
            raise UsageError(f"{shown}: is a folder, not a file")
    # the nearest folder that exists is where the command creates what is missing
    parent = path if kind == "folder" and path.is_dir() else path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise UsageError(f"{shown}: is inside {parent}, which is a file")
    target = path if kind == "file" and path.exists() else parent
    if not os.access(target, os.W_OK | (os.X_OK if target.is_dir() else 0)):
        raise UsageError(f"{shown}: cannot write {'into ' if target.is_dir() else ''}{target}")
    if target.is_dir():
        # permissions do not tell everything (a read-only file system, /proc, root's
        # unlimited access): make a folder there and remove it
        try:
            os.rmdir(tempfile.mkdtemp(prefix=".flexcosim-probe-", dir=target))
        except OSError as exc:
            raise UsageError(f"{shown}: cannot write into {target} ({exc.strerror or exc})") from None
