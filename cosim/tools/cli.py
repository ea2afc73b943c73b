"""The ``flexcosim`` command line.

Each sub-command is a thin wrapper over a library function, so everything it
does is also available from Python. What the command line accepts and its
exit statuses (2: bad input, found before anything runs; 1: a failure while
running, or problems found by ``check`` or checks it could not run) are in :mod:`cosim.tools.arguments`.

The parsers and bodies of the commands are grouped by what they do:
:mod:`~cosim.tools.cli_loop` (build, demo, run, report, ssp, container,
simulate), :mod:`~cosim.tools.cli_studies` (learn, sweep, longrun),
:mod:`~cosim.tools.cli_fmus` (bench, check); the options they share are in
:mod:`~cosim.tools.cli_options`, and what those options name is resolved
and checked in :mod:`~cosim.tools.cli_inputs`.

FMUs: a command run without ``--fmu-dir`` builds the FMUs it needs into the
default folder (``build/fmus``, for a robot ``build/fmus/ROBOT``) when one is
missing, and says so on stderr; a folder given with ``--fmu-dir`` is only
read, unless ``--build`` asks for the missing FMUs to be built into it.
Every FMU is opened before the command runs: a missing, corrupt or non-FMU
file is reported with the component it is for (exit status 2).
"""
from __future__ import annotations

import sys
import zipfile
from typing import List, Optional

from .. import __version__
from .arguments import Parser, UsageError, check_numbers, one_line
from .cli_fmus import add_bench_command, add_check_command
from .cli_inputs import resolve_robot
from .cli_loop import add_loop_commands
from .cli_signals import interrupt_status, interrupted_line
from .cli_studies import add_study_commands

EPILOG = """\
exit status: 0 done; 1 a failure while running, or problems found by `check`
or checks it could not run (it prints how many); 2 bad input, found before
anything runs: a bad option value, an output that cannot be written, a
missing or corrupt FMU or one that cannot run here (no binary for this
platform, no Python code), an SSP connection to a variable its FMU lacks;
130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM: what ran so far is kept,
and one line on stderr says where (and how to continue, where a command can).
Every error is one line on stderr.

FMUs: without --fmu-dir, a command builds the FMUs it needs into build/fmus
(build/fmus/ROBOT for a robot) when one is missing; a folder given with
--fmu-dir is only read, unless --build is given too.
"""


def _parser() -> Parser:
    # the docstring's first line without its reStructuredText markup
    parser = Parser(prog="flexcosim", description=__doc__.splitlines()[0].replace("``", "").strip(),
                    epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"flexcosim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    add_loop_commands(sub)
    add_bench_command(sub)
    add_study_commands(sub)
    add_check_command(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``flexcosim``; the exit status: 0, 1 (a failure while running), 2 (bad input), 130/143 (SIGINT/SIGTERM).

    ``check`` returns 1 when it found problems or could not run a check (it
    prints how many). Bad input is 2 whichever layer finds it: a
    :class:`~cosim.tools.arguments.UsageError` of the command line, or the
    engine's errors for an unusable FMU, an unknown variable, a malformed
    connection or a refused algebraic loop, all raised before the first step.

    While it runs, SIGINT and SIGTERM raise :class:`~cosim.engine.interrupt.Interrupted`
    (:func:`cosim.engine.interrupt.raising`; a co-simulation only notes them and stops between two
    communication points); the command keeps what ran so far and the status is 130 or 143, with
    one line on stderr (:func:`~cosim.tools.cli_signals.interrupted_line`).
    """
    from ..engine.interrupt import raising

    # SIGTERM unwinds the command as Ctrl-C does (temporary folders removed, what ran kept)
    with raising():
        try:
            return _main(argv)
        except KeyboardInterrupt as exc:
            # an interrupt while parsing, or let through by a command's own handling
            print(interrupted_line("flexcosim", exc), file=sys.stderr)
            return interrupt_status(exc)


def _main(argv: Optional[List[str]]) -> int:
    from ..engine.errors import (AlgebraicLoopError, ConnectionSpecError, UnknownVariableError,
                                 UnsupportedFMUError)

    args = _parser().parse_args(argv)
    # what a command that can go on prints to continue with
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        check_numbers(args)
        resolve_robot(args)
        return args.func(args)
    except (UsageError, UnsupportedFMUError, UnknownVariableError, ConnectionSpecError,
            AlgebraicLoopError) as exc:
        # bad input, whichever layer finds it: a bad option, an FMU that cannot run here (or
        # inside an SSP), a connection naming a variable its FMU lacks, an algebraic loop
        # refused by --loop-method none; all are found before the first step
        print(f"flexcosim {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(interrupted_line(f"flexcosim {args.command}", exc), file=sys.stderr)
        return interrupt_status(exc)
    except (ValueError, KeyError, RuntimeError, OSError, MemoryError, zipfile.BadZipFile) as exc:
        print(f"flexcosim {args.command}: error: {_running_error(exc)}", file=sys.stderr)
        return 1


def _running_error(exc: BaseException) -> str:
    """One line for a failure while running; a file the system refused is named first, with its reason
    (``"results/x/results.csv: No space left on device"``, not ``"[Errno 28] ..."``)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return one_line(exc)


if __name__ == "__main__":
    sys.exit(main())
