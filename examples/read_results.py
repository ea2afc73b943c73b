"""Reading the results of a run: results.csv with fmpy's ``read_csv``, metrics, a figure.

What it shows
    ``flexcosim run`` writes ``results.csv`` (fmpy's CSV format: a header of
    quoted ``instance.variable`` names, ``time`` first, floats with 17
    significant digits) and ``metrics.json`` into its output folder. This
    script reads ``results.csv`` with ``fmpy.util.read_csv`` into a numpy
    structured array, computes the tracking error ``e = q_d - q`` against the
    reference of docs/model.md, section 2, prints per joint the RMS and max of
    |e| over t >= 5 s and the peak |tau|, checks them against the figures in
    ``metrics.json``, and with ``--plot`` draws e and tau over time.

    Without ``--results`` it first makes its own: a short nominal run with
    the composite controller through :func:`cosim.experiments.runs.run_scenario`
    (the function behind ``flexcosim run``), written into a temporary folder.

How to run it
    ::

        flexcosim run nominal --stop-time 10 --out results/nominal
        python examples/read_results.py --results results/nominal/results.csv --plot nominal.png

        python examples/read_results.py --stop-time 10      # self-contained: runs first

    FMUs for the self-contained run as in examples/master_loop.py
    (``--fmu-dir``, else build/fmus, else built into a temporary folder).
    Only ``--plot FILE`` writes anything outside a temporary folder.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from fmpy.util import read_csv

SETTLED_FROM = 5.0
AMPLITUDE, OMEGA = (2.0, 3.0), 0.1 * math.pi  # the controllers' reference (docs/model.md, section 2)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


@contextlib.contextmanager
def results_file(args, parser):
    """``--results``, or the results.csv of a fresh run in a temporary folder."""
    if args.results is not None:
        path = Path(args.results)
        if not path.is_file():
            parser.error(f"--results {path}: no such file")
        yield path
        return
    from cosim.experiments.runs import run_scenario
    from cosim.fmi.export import build_all

    if not args.stop_time > SETTLED_FROM:
        parser.error(f"--stop-time {args.stop_time!r} must be > {SETTLED_FROM:g} "
                     f"(the error is measured from t = {SETTLED_FROM:g} s)")
    needed = ("FlexibleJointRobot.fmu", "CompositeNNController.fmu")
    fmu_dir = args.fmu_dir
    if fmu_dir is None and all((Path("build/fmus") / name).is_file() for name in needed):
        fmu_dir = "build/fmus"
    with tempfile.TemporaryDirectory(prefix="read-results-") as tmp:
        fmu_dir = Path(fmu_dir if fmu_dir is not None else Path(tmp) / "fmus")
        if not all((fmu_dir / name).is_file() for name in needed):
            print(f"building the FMUs into {fmu_dir} ...", flush=True)
            build_all(fmu_dir)
        try:
            run_scenario("nominal", "composite", fmu_dir, stop_time=args.stop_time, step=args.step,
                         out=Path(tmp) / "run", progress=False)
        except ValueError as exc:  # a step or horizon the master refuses, named in the message
            parser.error(str(exc))
        yield Path(tmp) / "run" / "results.csv"


def joint_figures(result: np.ndarray):
    """Per joint ``(rms_e, max_e, peak_tau)``: |e| over t >= 5 s, |tau| over the run."""
    t = result["time"]
    late = t >= SETTLED_FROM
    out = []
    for i, a in enumerate(AMPLITUDE, start=1):
        e = a * np.sin(OMEGA * t) - result[f"plant.q[{i}]"]
        out.append((float(np.sqrt(np.mean(e[late] ** 2))), float(np.max(np.abs(e[late]))),
                    float(np.max(np.abs(result[f"ctrl.tau[{i}]"])))))
    return out


def plot(result: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")  # a file, no window
    import matplotlib.pyplot as plt

    t = result["time"]
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for i, a in enumerate(AMPLITUDE, start=1):
        top.plot(t, a * np.sin(OMEGA * t) - result[f"plant.q[{i}]"], lw=0.9, label=f"joint {i}")
        bottom.plot(t, result[f"ctrl.tau[{i}]"], lw=0.9, label=f"joint {i}")
    top.set_ylabel("e = q_d - q [rad]")
    bottom.set_ylabel("tau [N.m]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = _Parser(description="Read a run's results.csv with fmpy and print its tracking metrics.")
    parser.add_argument("--results", default=None, help="a results.csv of `flexcosim run` (default: run first)")
    parser.add_argument("--fmu-dir", default=None, help="folder of the FMUs for the run (built there if missing)")
    parser.add_argument("--stop-time", type=float, default=10.0, help="horizon of the run [s] (default: %(default)s)")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step [s] (default: %(default)s)")
    parser.add_argument("--plot", default=None, metavar="FILE", help="draw e and tau over time into FILE (.png)")
    args = parser.parse_args(argv)

    with results_file(args, parser) as path:
        result = read_csv(str(path))
        metrics_file = path.parent / "metrics.json"
        metrics = json.loads(metrics_file.read_text()) if metrics_file.is_file() else None

    print(f"{len(result)} rows, t = {result['time'][0]:g} .. {result['time'][-1]:g} s, "
          f"{len(result.dtype.names) - 1} variables: {', '.join(result.dtype.names[1:4])}, ...")
    if result["time"][-1] <= SETTLED_FROM:
        parser.error(f"the results end at t = {result['time'][-1]:g} s, before the error window "
                     f"(t >= {SETTLED_FROM:g} s)")
    for i, (rms, peak_e, peak_tau) in enumerate(joint_figures(result), start=1):
        line = (f"joint {i}: RMS |e| (t >= {SETTLED_FROM:g} s) = {rms:.12g} rad, max {peak_e:.6g} rad, "
                f"peak |tau| = {peak_tau:.6g} N.m")
        if metrics is not None:
            # the CSV holds every digit, so the figures recomputed from it are those of the run
            same = math.isclose(rms, metrics[f"joint{i}"]["rms_e_settled"], rel_tol=1e-12)
            line += "; metrics.json: " + ("the same" if same else f"{metrics[f'joint{i}']['rms_e_settled']!r}")
        print(line)
    if args.plot is not None:
        plot(result, Path(args.plot))
        print(f"figure in {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
