"""The study simulator (cosim.experiments.studysim) against the in-process loop and the FMU loop.

Every law it runs (the composite law and its special cases rigid and PD, AIM), with and without
the long-run study's measurement noise, on plants whose friction sticks and slips: the true link
angles must agree to 1e-9 rad (they agree to the bit where the order of operations is the same),
and a run must stop where the in-process loop stops.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("numba")

from cosim.experiments import longrun, studysim  # noqa: E402
from cosim.experiments.references import parse_reference  # noqa: E402
from plant_fmu.dynamics import ArmParameters  # noqa: E402

H = 1e-3
BOUND = 1e-9
SINE = "sine:A=2,3;omega=0.3141592653589793"
#: A reference of 5 s periods, for the studies that run whole periods.
FAST = "sine:A=1,1.5;omega=1.2566370614359172"


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    if not studysim.available():
        pytest.skip("the study simulator's kernels do not compile here (FLEXCOSIM_NUMBA=0?)")


def composite(base, plant, seed, reference=SINE, **settings):
    """A long-run study's loop: preset ``base`` with changes, external reference, plant of longrun.PLANTS."""
    return studysim.Loop(ArmParameters().replace(**longrun.PLANTS[plant]), longrun.controller_params(base, settings),
                         parse_reference(reference), noise_seed=seed)


def aim(preset, plant, seed, reference=None):
    from controller_fmu.aim import AdaptiveManifoldParams

    params = AdaptiveManifoldParams.preset(preset, reference="internal" if reference is None else "external")
    return studysim.Loop(ArmParameters().replace(**longrun.PLANTS[plant]), params,
                         None if reference is None else parse_reference(reference), noise_seed=seed)


def agreement(loops, stop_time, pieces=1):
    """Max |q difference| [rad] per loop between the batch (run in ``pieces`` calls) and the in-process loop."""
    batch = studysim.Batch(loops, H)
    steps = int(round(stop_time / H))
    cuts = np.linspace(0, steps, pieces + 1).round().astype(int)
    parts = [batch.run(int(b - a))[:, (1 if i else 0):] for i, (a, b) in enumerate(zip(cuts, cuts[1:]))]
    got = np.concatenate(parts, axis=1)
    out = []
    for c, loop in enumerate(loops):
        q, rec = studysim.inprocess(loop, stop_time, H)
        n = len(q)
        # a loop that leaves its bound stops at the same row on both
        assert (rec.divergence is None) == (n == steps + 1)
        assert np.isnan(got[c, n:]).all() and not np.isnan(got[c, :n]).any()
        # the loop really moved, and the torques are the same signals
        assert np.max(np.abs(rec["ctrl.tau[1]"])) > 1.0
        np.testing.assert_allclose(got[c, :n, 2], rec["ctrl.tau[1]"], rtol=0, atol=1e-6)
        out.append(float(np.max(np.abs(got[c, :n, :2] - q))))
    return out


def test_composite_rigid_and_pd_agree_with_the_in_process_loop():
    loops = [composite("composite-tuned", "nominal", 0), composite("rigid-tuned", "stiff", 3),
             composite("pd", "K50", -1), composite("composite", "soft", 5, "random:0"),
             # the composite adaptation, the lag normalisation, a larger network and a reference that
             # rests (friction sticks)
             composite("composite-tuned", "K50", 2, "p2p:A=1,1.5;move=4;dwell=6", k_pred=0.003, hidden0=200,
                       tau_lag=50.0)]
    # in two calls: the noise and the state carry over from one to the next
    diffs = agreement(loops, 12.0, pieces=2)
    assert max(diffs) <= BOUND, diffs


def test_aim_agrees_with_the_in_process_loop():
    diffs = agreement([aim("aim", "nominal", -1), aim("aim-true", "heavy", 2, SINE), aim("aim-rigid", "soft", 1)],
                      12.0)
    assert max(diffs) <= BOUND, diffs


def test_a_run_stops_where_the_in_process_loop_stops():
    # a tight bound on |q| stops both loops at the same read-out
    loops = [composite("pd", "nominal", 4), aim("aim", "nominal", -1)]
    batch = studysim.Batch(loops, H, q_bound=0.05)
    rec = batch.run(3000)
    for c, loop in enumerate(loops):
        q, ref = studysim.inprocess(loop, 3.0, H, q_bound=0.05)
        assert ref.divergence is not None
        assert batch.stopped[c] == ref.divergence.index == len(q) - 1
        np.testing.assert_array_equal(rec[c, :len(q), :2], q)
        assert np.isnan(rec[c, len(q):]).all()


def test_the_long_run_study_gives_the_same_rows_on_either_engine():
    cases = [longrun.Case("pd", "pd", {}, SINE, "nominal", 0, 20.0),
             longrun.Case("proj28", "composite", {**longrun.DEFAULT_PLAN.gains, "M0": 28.0, "M1": 14.0}, "random:0",
                          "stiff", 1, 20.0)]
    compiled = studysim.run_cases(cases, window=10.0)
    assert studysim.longrun_runner(cases[:0], 1, None) == []
    for case, row in zip(cases, compiled):
        ref = longrun.run_case(case, window=10.0)
        assert row["key"] == ref["key"] and row["status"] == ref["status"] == "ok"
        assert len(row["windows"]) == len(ref["windows"]) == 2
        for a, b in zip(row["windows"], ref["windows"]):
            assert a.keys() == b.keys()
            for key in a:
                assert math.isclose(a[key], b[key], rel_tol=1e-9, abs_tol=1e-12), (key, a[key], b[key])


def test_parameters_of_the_fmus_make_the_same_loop():
    from cosim.experiments.runs import loop_parameters

    loop = studysim.loop_from_parameters("CompositeNNController", loop_parameters("soft", "composite-tuned"))
    assert loop.arm.K == (30.0, 30.0) and loop.controller.hidden0 == 80 and loop.controller.M0 == 28.0
    loop = studysim.loop_from_parameters("AdaptiveManifoldController", loop_parameters("nominal", "aim-true"))
    assert loop.controller.theta0[0] == 5.41
    with pytest.raises(studysim.NotCovered, match="tau_load"):
        studysim.loop_from_parameters("CompositeNNController", {"plant.tau_load[1]": 1.0})


def _fmu_agreement(fmu_dir, controller, scenario, stop_time):
    from cosim.engine import simulate
    from cosim.experiments.runs import loop_parameters, loop_system
    from controller_fmu.presets import model

    fmu = simulate(loop_system(scenario, controller, Path(fmu_dir)), stop_time, H, progress=False)
    loop = studysim.loop_from_parameters(model(controller), loop_parameters(scenario, controller))
    got = studysim.Batch([loop], H, clock="fmu").run(int(round(stop_time / H)))[0]
    return max(float(np.max(np.abs(got[:, i] - fmu[f"plant.q[{i + 1}]"]))) for i in (0, 1))


@pytest.mark.parametrize("controller, scenario", [("composite-tuned", "nominal"), ("pd", "stiff"),
                                                  ("aim", "robustness")])
def test_the_fmu_loop_agrees(fmu_dir, controller, scenario):
    diff = _fmu_agreement(fmu_dir, controller, scenario, 10.0)
    assert diff <= BOUND, diff


@pytest.mark.slow
def test_100_seconds_agree_with_the_in_process_loop():
    loops = [composite("composite-tuned", "nominal", 0), composite("composite-tuned", "nominal", -1),
             composite("rigid-tuned", "stiff", 3), composite("pd", "K50", 0),
             composite("composite", "nominal", -1, "random:0"),
             aim("aim", "nominal", -1), aim("aim", "nominal", 6, SINE), aim("aim-true", "heavy", 2, SINE)]
    diffs = agreement(loops, 100.0, pieces=1)
    print("max |q difference| [rad] per loop over 100 s:", ", ".join(f"{d:.3g}" for d in diffs))
    assert max(diffs) <= BOUND, diffs


@pytest.mark.slow
@pytest.mark.parametrize("controller, scenario", [("composite-tuned", "nominal"), ("rigid-tuned", "stiff"),
                                                  ("aim", "nominal")])
def test_100_seconds_agree_with_the_fmu_loop(fmu_dir, controller, scenario):
    diff = _fmu_agreement(fmu_dir, controller, scenario, 100.0)
    print(f"{controller} on {scenario}: max |q difference| over 100 s = {diff:.3g} rad")
    assert diff <= BOUND, diff


def _same_rows(a, b):
    """Rows of two engines: the same keys and values, numbers to the agreement of the trajectories."""
    assert [r["sample"] for r in a] == [r["sample"] for r in b]
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for key, v in x.items():
            if isinstance(v, float) and isinstance(y[key], float):
                assert (math.isnan(v) and math.isnan(y[key])) or math.isclose(v, y[key], rel_tol=1e-7, abs_tol=1e-9), \
                    (x["sample"], key, v, y[key])
            elif key != "period_rows":
                assert v == y[key], (x["sample"], key, v, y[key])


RUNNERS = {"fmu": None, "compiled": studysim.sweep_outcome}


def test_the_gains_study_and_learn_give_the_fmu_rows_on_the_compiled_engine(fmu_dir, tmp_path):
    from cosim.experiments.learning import learning_curves
    from cosim.experiments.sweep import sweep

    rows = {}
    for engine in ("fmu", "compiled"):
        info = sweep("gains", tmp_path / f"gains-{engine}", fmu_dir, workers=0, samples=1, periods=1, seed=3,
                     plants=["stiff"], select=["stiff"], progress=False, runner=RUNNERS[engine], reference=FAST)
        rows[engine] = [json.loads(line) for line in (tmp_path / f"gains-{engine}" / "rows.jsonl").read_text()
                        .splitlines() if '"sample"' in line]
        assert info["samples"] == len(rows[engine]) >= 2  # the configurations and PD
    _same_rows(rows["fmu"], rows["compiled"])
    curves = {engine: learning_curves(tmp_path / f"learn-{engine}", fmu_dir, ["robustness"], ["aim-true"],
                                      periods=1, workers=0, progress=False, runner=RUNNERS[engine],
                                      reference=FAST)["rows"]
              for engine in ("fmu", "compiled")}
    _same_rows(curves["fmu"], curves["compiled"])


def test_the_bench_reports_the_cost_per_configuration_step():
    from cosim.tools.bench.studysim import LAWS, measure_studysim, studysim_lines, studysim_markdown

    res = {"studysim": measure_studysim(stop_time=0.05, repeats=1, configurations=2, log=lambda *a: None)}
    for law in LAWS:
        figures = res["studysim"]["laws"][law]
        assert all(math.isfinite(v) and v > 0.0 for v in figures.values()), figures
    lines = studysim_lines(res)
    assert len(lines) == 1 + len(LAWS) and all(law in text for law, text in zip(LAWS, lines[1:]))
    assert any(line.startswith("| composite-tuned |") for line in studysim_markdown(res))
