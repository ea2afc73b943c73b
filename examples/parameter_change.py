"""A parameter change through the Python API, compared with the nominal loop.

What it shows
    One :class:`cosim.engine.Master` runs the closed loop several times, each
    run with its own parameter values on top of the system's
    (``master.run(..., parameters={"plant.K[1]": 300.0})``): the FMUs are
    extracted and instantiated once and reset between runs. The cases:

    * ``nominal``: the defaults (K = 100 N.m/rad);
    * ``stiff plant``: the plant's springs K = 300 N.m/rad, the controller
      unchanged (the paper's Fig. 5, ``flexcosim run stiff``);
    * ``stiff, controller told``: the same plant, and the controller's
      nominal stiffness ``K_nom`` and its gain ``gamma = 1/sqrt(K)``
      (docs/model.md, section 3.4) set for K = 300;
    * ``custom``: whatever ``--set NAME=VALUE`` options give, if any.

    It prints the RMS tracking error over t >= 5 s and the peak torque per
    joint for each case, and the change against nominal.

How to run it
    ::

        python examples/parameter_change.py --stop-time 10
        python examples/parameter_change.py --stop-time 20 --set 'plant.m[2]=3.0' --set 'ctrl.Kv[1]=80'

    FMUs as in examples/master_loop.py (``--fmu-dir``, else build/fmus, else
    built into a temporary folder). ``--out DIR`` writes one CSV per case
    into DIR; without it nothing is written.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import sys
import tempfile
from pathlib import Path

from cosim.engine import CosimulationError, Master, System, write_csv
from cosim.experiments.metrics import SETTLED_FROM, tracking_metrics
from cosim.experiments.runs import loop_connections
from cosim.fmi.export import build_all

PLANT, CONTROLLER = "FlexibleJointRobot.fmu", "CompositeNNController.fmu"
STIFF = 300.0
CASES = {
    "nominal": {},
    "stiff plant": {"plant.K[1]": STIFF, "plant.K[2]": STIFF},
    "stiff, controller told": {"plant.K[1]": STIFF, "plant.K[2]": STIFF,
                               "ctrl.K_nom[1]": STIFF, "ctrl.K_nom[2]": STIFF,
                               "ctrl.gamma": 1.0 / math.sqrt(STIFF)},
}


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


def assignment(text: str):
    """``"plant.K[1]=300"`` -> ``("plant.K[1]", "300")``; the master converts the value to the variable's type."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE (e.g. plant.K[1]=300)")
    return name.strip(), value.strip()


def main(argv=None) -> int:
    parser = _Parser(description="A parameter change compared with the nominal closed loop.")
    parser.add_argument("--fmu-dir", default=None, help="folder of the FMUs (built there if missing)")
    parser.add_argument("--stop-time", type=float, default=10.0, help="horizon [s] (default: %(default)s)")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step [s] (default: %(default)s)")
    parser.add_argument("--set", dest="changes", action="append", type=assignment, default=[],
                        metavar="NAME=VALUE", help="a parameter of the case 'custom', e.g. plant.K[1]=300 "
                                                   "(instances: plant, ctrl); repeatable")
    parser.add_argument("--out", default=None, help="write OUT/<case>.csv for each case")
    args = parser.parse_args(argv)
    if not args.stop_time > SETTLED_FROM:
        parser.error(f"--stop-time {args.stop_time!r} must be > {SETTLED_FROM:g} "
                     f"(the error is measured from t = {SETTLED_FROM:g} s)")
    cases = dict(CASES)
    if args.changes:
        cases["custom"] = dict(args.changes)

    rows = {}
    with fmu_folder(args.fmu_dir) as fmu_dir:
        system = System(components={"plant": fmu_dir / PLANT, "ctrl": fmu_dir / CONTROLLER},
                        connections=loop_connections(2))
        try:
            # close_on_error=False: a case that diverges frees its instances, the next re-instantiates
            with Master(system, close_on_error=False) as master:
                for name, parameters in cases.items():
                    try:
                        # |q| > 100 rad ends a run that diverges
                        result = master.run(args.stop_time, args.step, parameters=parameters,
                                            bounds={"plant.q[1]": 100.0, "plant.q[2]": 100.0})
                    except CosimulationError as exc:  # reported with its time, the rows up to it kept
                        result = exc.result
                    rows[name] = tracking_metrics(result, "plant", "ctrl")
                    if args.out is not None:
                        Path(args.out).mkdir(parents=True, exist_ok=True)
                        write_csv(result, Path(args.out) / f"{name.replace(' ', '_').replace(',', '')}.csv")
        except (ValueError, KeyError) as exc:  # a name, value, step or horizon the master refuses, named
            parser.error(str(exc.args[0]) if exc.args else repr(exc))

    print(f"{args.stop_time:g} s at a {args.step:g} s step; RMS |e| over t >= {SETTLED_FROM:g} s")
    print(f"{'case':<24} {'RMS e1 [rad]':>15} {'RMS e2 [rad]':>15} {'peak tau1':>10} {'peak tau2':>10}  "
          f"RMS e vs nominal")
    base = rows["nominal"]
    for name, m in rows.items():
        e = [m[f"joint{i}"]["rms_e_settled"] for i in (1, 2)]
        tau = [m[f"joint{i}"]["peak_tau"] for i in (1, 2)]
        ratio = " ".join(f"x{v / base[f'joint{i}']['rms_e_settled']:.3f}" for i, v in zip((1, 2), e))
        status = "" if m["diverged_at"] is None else f"  diverged at t = {m['diverged_at']:.3f} s"
        print(f"{name:<24} {e[0]:>15.12g} {e[1]:>15.12g} {tau[0]:>10.2f} {tau[1]:>10.2f}  {ratio}{status}")
    if "custom" in cases:
        print("custom: " + ", ".join(f"{k} = {v}" for k, v in cases["custom"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
