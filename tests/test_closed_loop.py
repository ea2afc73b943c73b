"""The closed loop of plant and controller FMUs against in-process references and Ecos.

Each FMU-loading body runs in a fresh interpreter (``in_child``): ecospy's
in-process engine crashes the interpreter at exit (SIGSEGV after ``terminate``
and ``with`` exit), so the bodies end with ``os._exit(0)`` once every assertion
has passed.

Ecos alignment (found empirically, ecospy 0.7.2, h = 1 ms)
---------------------------------------------------------
Ecos row k (after ``init()`` for k = 0, after the k-th ``step(1)`` else) and
our Jacobi row k (the values read at t_k before the exchange) coincide with no
shift: every plant output (q, dq, qf, dqf), every controller input (Ecos has
already copied plant outputs into them; ours equal the plant outputs of the
same row), the plant input ``plant::tau[i]`` (= our ``ctrl.tau[i]``: the
torque read before the exchange, computed from the inputs set at t_{k-1}), and
the controller outputs without feedthrough (``phi``, ``W0_norm``, ``W1_norm``).
Ecos's own ``ctrl::tau[i]`` is NOT comparable: reading it after the exchange
recomputes it from the inputs just set at t_k, a value our Jacobi rows never
show (it differs by tens of N.m during the transient).
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    from childproc import run_body
except ImportError:  # collected as a package
    from tests.childproc import run_body

H = 1e-3
SIGNALS = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in (1, 2)]


def in_child(body: str, *args, cwd=None, timeout=300):
    """Run ``body(*args)`` of this module in a new interpreter; return what it printed last (JSON)."""
    return json.loads(run_body(__file__, body, *args, cwd=cwd, timeout=timeout).strip().splitlines()[-1])


def _done(payload) -> None:
    print(json.dumps(payload), flush=True)
    sys.stderr.flush()
    os._exit(0)


def _max_abs(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


# ------------------------------------------------------- bodies run in a child
def _body_gs_vs_inprocess(fmu_dir, controller, stop_time):
    import dataclasses

    from controller_fmu.composite import CompositeNNController, CompositeParams
    from cosim.engine import simulate
    from cosim.engine.loop import run_inprocess
    from cosim.experiments.runs import CTRL, loop_parameters, loop_system
    from plant_fmu.dynamics import ArmParameters
    from plant_fmu.model import FlexibleJointArm

    params = loop_parameters("nominal", controller)
    assert not any(k.startswith("plant.") for k in params)  # nominal plant = ArmParameters()
    ctrl_fields = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith(f"{CTRL}.")}
    cosim = simulate(loop_system("nominal", controller, Path(fmu_dir)), stop_time, H, progress=False)
    ref = run_inprocess(FlexibleJointArm(ArmParameters()),
                        CompositeNNController(dataclasses.replace(CompositeParams(), **ctrl_fields)),
                        stop_time, H)
    assert ref.divergence is None
    assert len(cosim) == len(ref) == round(stop_time / H) + 1
    np.testing.assert_array_equal(cosim["time"], ref["time"])
    dq = max(_max_abs(cosim[f"plant.q[{i}]"], ref[f"plant.q[{i}]"]) for i in (1, 2))
    dtau = max(_max_abs(cosim[f"ctrl.tau[{i}]"], ref[f"ctrl.tau[{i}]"]) for i in (1, 2))
    assert dq <= 1e-12, dq
    assert dtau <= 1e-9, dtau
    # the loop really moved: a frozen controller would also "agree"
    assert np.max(np.abs(ref["ctrl.tau[1]"])) > 1.0 and np.max(np.abs(ref["plant.q[1]"])) > 1e-2
    _done({"dq": dq, "dtau": dtau})


def _jacobi_columns(fmu_dir, stop_time):
    """Our Jacobi run, keyed by the Ecos column each of its columns must equal (module docstring)."""
    from cosim.engine import simulate
    from cosim.experiments.runs import loop_system

    j = simulate(loop_system("nominal", "composite", Path(fmu_dir)), stop_time, H, algorithm="jacobi",
                 progress=False)
    cols = {"time": j["time"]}
    for s in SIGNALS:
        cols[f"plant::{s}"] = j[f"plant.{s}"]
        cols[f"ctrl::{s}"] = j[f"plant.{s}"]
    for i in (1, 2):
        cols[f"plant::tau[{i}]"] = j[f"ctrl.tau[{i}]"]
        cols[f"ctrl::phi[{i}]"] = j[f"ctrl.phi[{i}]"]
    cols["ctrl::W0_norm"] = j["ctrl.W0_norm"]
    cols["ctrl::W1_norm"] = j["ctrl.W1_norm"]
    return cols


def _body_jacobi_vs_ecospy(fmu_dir, ssp, stop_time):
    from ecospy import EcosSimulation

    ours = _jacobi_columns(fmu_dir, stop_time)
    names = [n for n in ours if n != "time"]
    n_steps = round(stop_time / H)
    rows = []
    with EcosSimulation(ssp_path=ssp, step_size=H) as sim:
        sim.init()
        rows.append([sim.get_real(n) for n in names])
        for _ in range(n_steps):
            sim.step(1)  # one step per call: step_until may stop a step short
            rows.append([sim.get_real(n) for n in names])
        sim.terminate()
    ecos = np.array(rows)
    assert ecos.shape == (n_steps + 1, len(names))
    diffs = {n: _max_abs(ecos[:, c], ours[n]) for c, n in enumerate(names)}
    worst = max(diffs, key=diffs.get)
    assert diffs[worst] <= 1e-9, (worst, diffs[worst])
    assert np.max(np.abs(ours["plant::tau[1]"])) > 1.0
    _done({"max": diffs[worst], "worst": worst})


def _body_jacobi_vs_ecos_cli(fmu_dir, ssp, stop_time, out_dir, share_python_path):
    from cosim.engine.ecos import read_ecos_csv, run_ecos_cli

    ours = _jacobi_columns(fmu_dir, stop_time)
    run = run_ecos_cli(ssp, H, stop_time, out_dir, share_python_path=share_python_path, timeout=120)
    assert run.returncode == 0, run.stderr
    assert len(run.csv_paths) == 1
    ecos = read_ecos_csv(run.csv_paths[0])
    assert len(ecos) == round(stop_time / H) + 1
    # six significant digits on time, six decimals on reals
    diffs = {n: _max_abs(ecos[n], ours[n]) for n in ours}
    worst = max(diffs, key=diffs.get)
    assert diffs[worst] <= 1e-6, (worst, diffs[worst])
    _done({"max": diffs[worst], "worst": worst})


def _body_soft(fmu_dir, stop_time):
    from cosim.experiments.runs import Run, run_scenario

    run = run_scenario("soft", "composite", Path(fmu_dir), stop_time=stop_time, progress=False)
    assert isinstance(run, Run) and isinstance(run.metrics, dict)
    # K = 30 is a third of K_nom: phi integrates the mismatch and the error grows to about
    # 0.2 rad in 10 s, but the loop stays bounded (the diverging case is the next test's)
    assert run.metrics["status"] == "ok", run.metrics
    assert run.result["time"][0] == 0.0
    assert run.error is None and run.metrics["diverged_at"] is None
    assert math.isclose(run.result["time"][-1], stop_time)
    m = run.metrics
    for i in (1, 2):
        assert 0.05 < m[f"joint{i}"]["max_e"] < 0.3, m[f"joint{i}"]
    _done({"status": m["status"], "diverged_at": m["diverged_at"], "cause": m.get("cause"),
           "max_e": [m["joint1"]["max_e"], m["joint2"]["max_e"]],
           "peak_tau": [m["joint1"]["peak_tau"], m["joint2"]["peak_tau"]]})


# ------------------------------------------------------------------- tests
@pytest.mark.parametrize("controller", ["composite", "pd", "rigid"])
def test_gauss_seidel_cosimulation_equals_inprocess_loop(fmu_dir, controller):
    got = in_child("_body_gs_vs_inprocess", str(fmu_dir), controller, 2.0)
    print(controller, got)


@pytest.fixture(scope="module")
def loop_ssp(fmu_dir, tmp_path_factory):
    from cosim.experiments.runs import write_loop_ssp

    path = tmp_path_factory.mktemp("ssp") / "loop.ssp"
    return write_loop_ssp(path, "nominal", "composite", fmu_dir, stop_time=1.0, step=H)


def test_jacobi_equals_ecos_in_process(fmu_dir, loop_ssp, tmp_path):
    got = in_child("_body_jacobi_vs_ecospy", str(fmu_dir), str(loop_ssp), 1.0, cwd=tmp_path)
    print(got)


def test_jacobi_equals_ecos_cli(fmu_dir, loop_ssp, tmp_path):
    got = in_child("_body_jacobi_vs_ecos_cli", str(fmu_dir), str(loop_ssp), 1.0, str(tmp_path / "ecos"),
                   True, cwd=tmp_path)
    print(got)


def test_jacobi_equals_ecos_cli_without_shared_python_path(fmu_dir, loop_ssp, tmp_path):
    """No PYTHONPATH from this process: the front binary names the building Python as the
    program, so the interpreter started inside ecos finds that environment's numpy."""
    in_child("_body_jacobi_vs_ecos_cli", str(fmu_dir), str(loop_ssp), 1.0, str(tmp_path / "ecos"),
             False, cwd=tmp_path)


def test_soft_scenario_returns_a_run_without_raising(fmu_dir):
    got = in_child("_body_soft", str(fmu_dir), 10.0)
    print(got)


def test_a_diverging_loop_diverges_when_the_converged_integration_says():
    # K = 30 with the rigid controller blows up; the instant the run leaves
    # |q| <= 100 must not be an artefact of the integrator: the default step
    # agrees with one ten times finer. (RK4 at 0.25 ms, used before, said
    # 4.94 s where the converged answer is 3.59 s: the Coriolis rate of the
    # fast links outran its fixed step.)
    import dataclasses

    from controller_fmu.composite import CompositeNNController, CompositeParams
    from cosim.engine.loop import run_inprocess
    from plant_fmu.dynamics import ArmParameters
    from plant_fmu.model import FlexibleJointArm

    plant = ArmParameters(K=(30.0, 30.0))
    times = []
    for internal_step in (1e-3, 1e-4):
        ctrl = CompositeNNController(dataclasses.replace(CompositeParams(), gamma=0.0))
        run = run_inprocess(FlexibleJointArm(plant, internal_step=internal_step), ctrl, 6.0, H)
        assert run.divergence is not None
        times.append(run.divergence.time)
    assert times[0] == pytest.approx(times[1], abs=2e-3)
    assert 3.0 < times[0] < 4.0
