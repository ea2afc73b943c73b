"""Accuracy beside the speed: the plant against a tight reference, and the nominal tracking with its digest.

The plant is checked against ``solve_ivp`` (DOP853 at rtol 1e-10, friction
off, inputs held per step as in the FMU); the nominal run through our master
gives the tracking metrics and a digest of its result, so that "bit-identical"
can be checked from one bench to the next.
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Dict

from .timing import H


def plant_reference_error(stop_time: float = 2.0) -> Dict[str, float]:
    """Largest error of the plant model against ``solve_ivp`` with friction off.

    The torque is a smooth signal sampled and held per 1 ms step, as a master
    delivers it; the reference integrates each step with the same held torque.
    Its right-hand side is written from :mod:`plant_fmu.dynamics` (M, Vm, G, K z),
    independently of the model's own.
    """
    import numpy as np
    from scipy.integrate import solve_ivp

    from plant_fmu import dynamics as dyn
    from plant_fmu.model import FlexibleJointArm

    p = dyn.ArmParameters().replace(alpha0=(0.0, 0.0), alpha1=(0.0, 0.0), alpha2=(0.0, 0.0))
    arm = FlexibleJointArm(p)

    def torque(t):
        return (45.0 + 25.0 * math.sin(2.0 * t), 20.0 * math.sin(3.0 * t))

    def rhs(_t, x, tau):
        q, dq, qf, dqf = x[0:2], x[2:4], x[4:6], x[6:8]
        M = np.array(dyn.mass_matrix(p, q))
        Vm = np.array(dyn.coriolis(p, q, dq))
        kz = np.array(dyn.spring_torque(p, q, qf))
        ddq = np.linalg.solve(M, kz - Vm @ dq - np.array(dyn.gravity(p, q)))
        ddqf = (np.asarray(tau) - np.asarray(p.B) * dqf - kz) / np.asarray(p.J)
        return np.concatenate([dq, ddq, dqf, ddqf])

    n = int(round(stop_time / H))
    x = np.array(arm.x, dtype=float)
    worst = {"q": 0.0, "dq": 0.0, "qf": 0.0, "dqf": 0.0}
    for k in range(n):
        t = k * H
        tau = torque(t)
        arm.step(t, H, tau)
        x = solve_ivp(rhs, (t, t + H), x, method="DOP853", rtol=1e-10, atol=1e-12, args=(tau,)).y[:, -1]
        got = arm.x
        for j, key in enumerate(("q", "dq", "qf", "dqf")):
            err = max(abs(got[2 * j] - x[2 * j]), abs(got[2 * j + 1] - x[2 * j + 1]))
            worst[key] = max(worst[key], err)
    return {f"max_err_{key}": float(v) for key, v in worst.items()} | {"horizon_s": stop_time}


def tracking_check(fmu_dir: Path, stop_time: float) -> Dict[str, object]:
    """Nominal composite run through our master: metrics and a digest of the result."""
    from ...experiments.runs import run_scenario

    run = run_scenario("nominal", "composite", Path(fmu_dir), stop_time=stop_time, progress=False)
    m = run.metrics
    digest = hashlib.sha256(run.result.tobytes()).hexdigest()[:16]
    out = {"stop_time": stop_time, "status": m["status"], "result_sha256": digest}
    for i in (1, 2):
        j = m[f"joint{i}"]
        for key in ("rms_e", "max_e", "rms_e_settled", "max_e_settled", "peak_tau"):
            out[f"{key}{i}"] = j[key]
    return out
