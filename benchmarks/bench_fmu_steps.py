"""Cost of one 1 ms communication step of each FMU, in-process and through FMI.

Prints microseconds per step (median of repeats) for
  * the plant model (FlexibleJointArm.step) and the plant FMU's fmi2DoStep,
  * the controller object (output + advance) and the controller FMU
    (fmi2SetReal of its 8 inputs, fmi2GetReal of tau, fmi2DoStep).
A figure to read, not a test: run it on a quiet machine and compare ratios.

    python benchmarks/bench_fmu_steps.py [--steps N] [--repeats R]
"""
from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from controller_fmu.composite import CompositeNNController, CompositeParams
from cosim.fmi.export import build_all
from plant_fmu.dynamics import ArmParameters
from plant_fmu.model import FlexibleJointArm

H = 1e-3


def torque(k):
    t = k * H
    return (45.0 + 25.0 * math.sin(2.0 * t), 20.0 * math.sin(3.0 * t))


def bench_plant_inprocess(steps):
    arm = FlexibleJointArm(ArmParameters())
    start = time.perf_counter()
    for k in range(steps):
        arm.step(k * H, H, torque(k))
    return (time.perf_counter() - start) / steps * 1e6


def bench_controller_inprocess(steps):
    ctrl = CompositeNNController(CompositeParams())
    start = time.perf_counter()
    for k in range(steps):
        s = 1e-3 * math.sin(k * H)
        ctrl.output(k * H, (s, -s), (0.0, 0.0), (s, -s), (0.0, 0.0))
        ctrl.advance(H)
    return (time.perf_counter() - start) / steps * 1e6


def _slave(path, name):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=name,
                      instanceName=name.lower())
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, {v.name: v.valueReference for v in md.modelVariables}


def bench_plant_fmu(path, steps):
    slave, vr = _slave(path, "FlexibleJointRobot")
    tau = [vr["tau[1]"], vr["tau[2]"]]
    start = time.perf_counter()
    for k in range(steps):
        slave.setReal(tau, list(torque(k)))
        slave.doStep(k * H, H)
    elapsed = time.perf_counter() - start
    slave.terminate()
    slave.freeInstance()
    return elapsed / steps * 1e6


def bench_controller_fmu(path, steps):
    slave, vr = _slave(path, "CompositeNNController")
    ins = [vr[f"{n}[{i}]"] for n in ("q", "dq", "qf", "dqf") for i in (1, 2)]
    outs = [vr["tau[1]"], vr["tau[2]"]]
    start = time.perf_counter()
    for k in range(steps):
        s = 1e-3 * math.sin(k * H)
        slave.setReal(ins, [s, -s, 0.0, 0.0, s, -s, 0.0, 0.0])
        slave.getReal(outs)
        slave.doStep(k * H, H)
    elapsed = time.perf_counter() - start
    slave.terminate()
    slave.freeInstance()
    return elapsed / steps * 1e6


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        build_all(Path(tmp))
        cases = {
            "plant model step": lambda: bench_plant_inprocess(args.steps),
            "plant FMU doStep": lambda: bench_plant_fmu(Path(tmp) / "FlexibleJointRobot.fmu", args.steps),
            "controller output+advance": lambda: bench_controller_inprocess(args.steps),
            "controller FMU set+get+doStep": lambda: bench_controller_fmu(
                Path(tmp) / "CompositeNNController.fmu", args.steps),
        }
        for name, case in cases.items():
            figures = [case() for _ in range(args.repeats)]
            print(f"{name:32s} {statistics.median(figures):7.1f} us/step (min {min(figures):.1f})")


if __name__ == "__main__":
    main()
