"""``flexcosim demo``: the project's main job in one command."""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Optional

import numpy as np


def open_loop(plant_fmu: Path, stop_time: float = 10.0, step: float = 1e-3):
    """Simulate the plant FMU with fmpy under a sinusoidal motor torque.

    Returns the fmpy result (structured array, ``time`` first).
    """
    from fmpy import simulate_fmu

    t = np.arange(0.0, stop_time + step / 2, step)
    signals = np.zeros(len(t), dtype=[("time", "f8"), ("tau[1]", "f8"), ("tau[2]", "f8")])
    signals["time"] = t
    # Enough torque to lift joint 1 against gravity and friction, reversing so
    # that the joints stop and stick on the way.
    signals["tau[1]"] = 60.0 + 40.0 * np.sin(2 * math.pi * 0.2 * t)
    signals["tau[2]"] = 30.0 * np.sin(2 * math.pi * 0.3 * t)
    return simulate_fmu(str(plant_fmu), stop_time=stop_time, step_size=step, output_interval=step,
                        input=signals, output=["q[1]", "q[2]", "qf[1]", "qf[2]"])


def demo(out: Path, stop_time: Optional[float] = None, fmu_dir: Path = Path("build/fmus")) -> int:
    from .export import build_all

    started = time.perf_counter()
    paths = build_all(fmu_dir)
    print(f"built {len(paths)} FMU(s) into {fmu_dir} in {time.perf_counter() - started:.1f} s")
    plant = Path(fmu_dir) / "FlexibleJointRobot.fmu"
    horizon = 10.0 if stop_time is None else stop_time
    started = time.perf_counter()
    result = open_loop(plant, stop_time=horizon)
    elapsed = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    from fmpy.util import write_csv

    write_csv(str(out / "open_loop.csv"), result)
    print(f"open-loop plant under a sinusoidal torque, {horizon:g} s at 1 ms: {elapsed:.2f} s wall time")
    for name in ("q[1]", "q[2]"):
        col = result[name]
        print(f"  {name}: final {col[-1]:+.4f} rad, range [{col.min():+.4f}, {col.max():+.4f}] rad")
    print(f"results: {out / 'open_loop.csv'}")
    return 0
