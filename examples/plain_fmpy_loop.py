"""The closed loop with plain fmpy: plant FMU + composite NN controller FMU, no ``cosim``.

What it shows
    How any FMI 2.0 host drives the project's FMUs: read both model
    descriptions, instantiate two ``fmpy.fmi2.FMU2Slave``, set parameters by
    name, wire the ports by name (``plant.q[i] -> ctrl.q[i]``, the same for
    ``dq``, ``qf``, ``dqf``, and ``ctrl.tau[i] -> plant.tau[i]``;
    docs/model.md, section 5) and step both with a fixed communication step.
    The results are a numpy structured array with ``time`` first, as
    ``fmpy.simulate_fmu`` returns them, and the script prints the RMS of the
    tracking error ``e = q_d - q`` over t >= 5 s per joint.

    The exchange at each communication point is the one cosim's master
    makes with ``algorithm="gauss-seidel"`` (examples/master_loop.py): plant
    outputs -> controller inputs, controller outputs -> plant inputs, record
    the row, then step the plant and the controller. The two scripts print
    the same numbers.

How to run it
    Build the FMUs once (``flexcosim build`` writes them to build/fmus), then::

        python examples/plain_fmpy_loop.py --stop-time 10
        python examples/plain_fmpy_loop.py --fmu-dir build/fmus --stop-time 40 --out results/plain

    ``--out DIR`` also writes ``DIR/results.csv`` (fmpy's CSV format); without
    it nothing is written. A 10 s run takes a few seconds.
"""
from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.util import write_csv

JOINTS = (1, 2)
#: Errors are measured once the arm has caught up with the reference (docs/model.md, section 6).
SETTLED_FROM = 5.0
#: Set by name before initialization; these are the documented defaults, written out to show how.
PARAMETERS = {
    "plant": {"K[1]": 100.0, "K[2]": 100.0, "internal_step": 1e-3},
    "ctrl": {"K_nom[1]": 100.0, "K_nom[2]": 100.0},
}
#: The ports wired by name: (source, destination) -> [(output, input)], in dependency order:
#: the plant has no direct feedthrough, the controller's torque depends on what it just read.
WIRES = {
    ("plant", "ctrl"): [(f"{v}[{i}]", f"{v}[{i}]") for v in ("q", "dq", "qf", "dqf") for i in JOINTS],
    ("ctrl", "plant"): [(f"tau[{i}]", f"tau[{i}]") for i in JOINTS],
}
#: The recorded columns after ``time``: every wired output, named as cosim's master names them.
COLUMNS = [f"{src}.{out}" for (src, _), pairs in WIRES.items() for out, _ in pairs]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


class Component:
    """One FMU instance: its extracted folder, its slave and its value references by name."""

    def __init__(self, name: str, fmu: Path):
        self.name = name
        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.folder = extract(str(fmu))
        self.slave = None
        try:
            slave = FMU2Slave(guid=md.guid, unzipDirectory=self.folder,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            slave.instantiate()
            self.slave = slave
        except BaseException:
            shutil.rmtree(self.folder, ignore_errors=True)
            raise

    def get(self, names):
        return self.slave.getReal([self.vr[n] for n in names])

    def set(self, names, values):
        self.slave.setReal([self.vr[n] for n in names], list(values))

    def close(self):
        try:
            self.slave.terminate()
        except Exception:
            pass  # an instance that failed may refuse fmi2Terminate; freeing it is still allowed
        self.slave.freeInstance()
        shutil.rmtree(self.folder, ignore_errors=True)


def exchange(components) -> list:
    """Every wire once, one get and one set call per pair of instances; the values read."""
    values = []
    for (src, dst), pairs in WIRES.items():
        read = components[src].get([out for out, _ in pairs])
        components[dst].set([inp for _, inp in pairs], read)
        values += read
    return values


def simulate(fmu_dir: Path, stop_time: float, step: float) -> np.ndarray:
    """Co-simulate the loop from 0 to ``stop_time``; the structured result array."""
    n_steps = round(stop_time / step)
    components = {}
    try:
        components["plant"] = Component("plant", fmu_dir / "FlexibleJointRobot.fmu")
        components["ctrl"] = Component("ctrl", fmu_dir / "CompositeNNController.fmu")
        for name, c in components.items():
            c.slave.setupExperiment(startTime=0.0, stopTime=stop_time)
            c.set(list(PARAMETERS[name]), PARAMETERS[name].values())
        for c in components.values():
            c.slave.enterInitializationMode()
        exchange(components)  # the outputs the first step starts from
        for c in components.values():
            c.slave.exitInitializationMode()

        result = np.zeros(n_steps + 1, dtype=[("time", np.float64)] + [(c, np.float64) for c in COLUMNS])
        for n in range(n_steps + 1):
            values = exchange(components)
            result[n] = (n * step if n < n_steps else stop_time, *values)
            if n == n_steps:
                break
            for c in components.values():
                c.slave.doStep(currentCommunicationPoint=n * step, communicationStepSize=step)
        return result
    finally:
        for c in components.values():
            c.close()


def rms_settled(result: np.ndarray, amplitude, omega: float):
    """RMS of ``e_i = A_i sin(omega t) - q_i`` over t >= 5 s, per joint."""
    t = result["time"]
    late = t >= SETTLED_FROM
    return [math.sqrt(np.mean((a * np.sin(omega * t[late]) - result[f"plant.q[{i}]"][late]) ** 2))
            for i, a in zip(JOINTS, amplitude)]


def main(argv=None) -> int:
    parser = _Parser(description="The plant + composite NN controller loop with plain fmpy.")
    parser.add_argument("--fmu-dir", default="build/fmus", help="folder of the built FMUs (default: %(default)s)")
    parser.add_argument("--stop-time", type=float, default=10.0, help="horizon [s] (default: %(default)s)")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step [s] (default: %(default)s)")
    parser.add_argument("--out", default=None, help="also write OUT/results.csv")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.step) and args.step > 0):
        parser.error(f"--step {args.step!r} must be a finite number > 0")
    if not (math.isfinite(args.stop_time) and args.stop_time > SETTLED_FROM):
        parser.error(f"--stop-time {args.stop_time!r} must be a finite number > {SETTLED_FROM:g} "
                     f"(the error is measured from t = {SETTLED_FROM:g} s)")
    if abs(round(args.stop_time / args.step) * args.step - args.stop_time) > 1e-9 * args.stop_time:
        parser.error(f"--stop-time {args.stop_time!r} is not a whole number of steps of {args.step!r}")
    fmu_dir = Path(args.fmu_dir)
    for name in ("FlexibleJointRobot.fmu", "CompositeNNController.fmu"):
        if not (fmu_dir / name).is_file():
            parser.error(f"{fmu_dir / name} not found: run `flexcosim build --out {fmu_dir}` first")

    result = simulate(fmu_dir, args.stop_time, args.step)
    # the reference the controller runs is its own parameters' (docs/model.md, section 2)
    ctrl = read_model_description(str(fmu_dir / "CompositeNNController.fmu"))
    start = {v.name: float(v.start) for v in ctrl.modelVariables
             if v.causality == "parameter" and v.type == "Real"}
    amplitude = [start[f"A[{i}]"] for i in JOINTS]
    rms = rms_settled(result, amplitude, start["omega"])

    print(f"plain fmpy: {len(result)} rows of {len(result.dtype.names)} columns, "
          f"t = 0 .. {result['time'][-1]:g} s, step {args.step:g} s")
    for i, value in zip(JOINTS, rms):
        print(f"joint {i}: RMS |e| (t >= {SETTLED_FROM:g} s) = {value:.12g} rad")
    print(f"final q = [{result['plant.q[1]'][-1]:.12g}, {result['plant.q[2]'][-1]:.12g}] rad")
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_csv(str(out / "results.csv"), result)
        print(f"results in {out / 'results.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
