"""The closed loop with cosim's master, from Python.

What it shows
    The loop of examples/plain_fmpy_loop.py (plant FMU + composite NN
    controller FMU) as a :class:`cosim.engine.System` run by
    :func:`cosim.engine.simulate`: the master wires the ports, orders the
    exchange by the dependencies the FMUs declare (Gauss-Seidel), records
    every output and returns a numpy structured array with ``time`` first.
    The tracking metrics come from :func:`cosim.experiments.metrics.tracking_metrics`,
    the ones ``flexcosim run`` prints. With the same parameters and step, the
    numbers equal the plain fmpy loop's.

How to run it
    ::

        python examples/master_loop.py --stop-time 10
        python examples/master_loop.py --fmu-dir build/fmus --stop-time 40 --out results/master

    The FMUs are taken from ``--fmu-dir`` (built there if missing); without
    it from build/fmus if ``flexcosim build`` made them, else they are built
    into a temporary folder that is removed at the end. ``--out DIR`` also
    writes ``DIR/results.csv``; without it nothing is written. A 10 s run
    takes a few seconds (plus about ten for a build).
"""
from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from pathlib import Path

from cosim.engine import System, simulate, write_csv
from cosim.experiments.metrics import SETTLED_FROM, tracking_metrics
from cosim.experiments.runs import loop_connections
from cosim.fmi.export import build_all

PLANT, CONTROLLER = "FlexibleJointRobot.fmu", "CompositeNNController.fmu"
#: The documented defaults, written out to show how parameters are set (as in plain_fmpy_loop.py).
PARAMETERS = {"plant.K[1]": 100.0, "plant.K[2]": 100.0, "plant.internal_step": 1e-3,
              "ctrl.K_nom[1]": 100.0, "ctrl.K_nom[2]": 100.0}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


@contextlib.contextmanager
def fmu_folder(fmu_dir):
    """The folder of the FMUs: ``fmu_dir`` (built there if missing), build/fmus, or a temporary one."""
    if fmu_dir is None and all((Path("build/fmus") / name).is_file() for name in (PLANT, CONTROLLER)):
        fmu_dir = "build/fmus"
    with contextlib.ExitStack() as stack:
        if fmu_dir is None:
            fmu_dir = stack.enter_context(tempfile.TemporaryDirectory(prefix="fmus-"))
        folder = Path(fmu_dir)
        if not all((folder / name).is_file() for name in (PLANT, CONTROLLER)):
            print(f"building the FMUs into {folder} ...", flush=True)
            build_all(folder)
        yield folder


def closed_loop(fmu_dir: Path) -> System:
    """Plant and composite controller, wired as docs/model.md, section 5, says."""
    return System(components={"plant": fmu_dir / PLANT, "ctrl": fmu_dir / CONTROLLER},
                  connections=loop_connections(2), parameters=dict(PARAMETERS))


def main(argv=None) -> int:
    parser = _Parser(description="The plant + composite NN controller loop with cosim's master.")
    parser.add_argument("--fmu-dir", default=None, help="folder of the FMUs (built there if missing)")
    parser.add_argument("--stop-time", type=float, default=10.0, help="horizon [s] (default: %(default)s)")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step [s] (default: %(default)s)")
    parser.add_argument("--out", default=None, help="also write OUT/results.csv")
    args = parser.parse_args(argv)
    if not args.stop_time > SETTLED_FROM:
        parser.error(f"--stop-time {args.stop_time!r} must be > {SETTLED_FROM:g} "
                     f"(the error is measured from t = {SETTLED_FROM:g} s)")

    with fmu_folder(args.fmu_dir) as fmu_dir:
        try:
            result = simulate(closed_loop(fmu_dir), stop_time=args.stop_time, step_size=args.step,
                              algorithm="gauss-seidel")
        except ValueError as exc:  # a step or horizon the master refuses, named in the message
            parser.error(str(exc))
    metrics = tracking_metrics(result, "plant", "ctrl")

    print(f"cosim master: {len(result)} rows of {len(result.dtype.names)} columns, "
          f"t = 0 .. {result['time'][-1]:g} s, step {args.step:g} s, status {metrics['status']}")
    for i in (1, 2):
        joint = metrics[f"joint{i}"]
        print(f"joint {i}: RMS |e| (t >= {SETTLED_FROM:g} s) = {joint['rms_e_settled']:.12g} rad, "
              f"peak |tau| = {joint['peak_tau']:.6g} N.m")
    print(f"final q = [{result['plant.q[1]'][-1]:.12g}, {result['plant.q[2]'][-1]:.12g}] rad")
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(result, out / "results.csv")
        print(f"results in {out / 'results.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
