"""The ``flexcosim`` command line.

Each sub-command is a thin wrapper over a library function, so everything it
does is also available from Python.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

DEFAULT_FMU_DIR = Path("build/fmus")


def _cmd_build(args) -> int:
    from .export import build_all

    for path in build_all(args.out):
        print(path)
    return 0


def _cmd_demo(args) -> int:
    from .demo import demo

    return demo(out=Path(args.out), stop_time=args.stop_time, fmu_dir=Path(args.fmu_dir))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flexcosim", description=__doc__.splitlines()[0].strip())
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build every FMU of the project")
    p.add_argument("--out", default=str(DEFAULT_FMU_DIR), help="output folder (default: %(default)s)")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("demo", help="build the FMUs and co-simulate the nominal scenario")
    p.add_argument("--out", default="results/demo", help="output folder (default: %(default)s)")
    p.add_argument("--fmu-dir", default=str(DEFAULT_FMU_DIR), help="where the FMUs are built")
    p.add_argument("--stop-time", type=float, default=None, help="horizon [s]")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, KeyError, RuntimeError, OSError) as exc:
        print(f"flexcosim {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
