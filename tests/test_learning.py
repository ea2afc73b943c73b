"""Learning curves and the gains study: per-period metrics, ranking, the commands end to end."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from controller_fmu import presets
from cosim.experiments import gains as gs
from cosim.experiments import lookup
from cosim.experiments import periods as pm
from cosim.experiments import scenarios as sc
from cosim.experiments import sweep as sw
from cosim.experiments.metrics import sine
from cosim.experiments.runs import run_scenario
from cosim.tools.cli import main




def _record(t, e1, e2, tau=1.0, w0=None):
    """A result whose tracking errors are ``e1(t)``, ``e2(t)`` exactly."""
    fields = ["time", "plant.q[1]", "plant.q[2]", "ctrl.tau[1]", "ctrl.tau[2]"]
    if w0 is not None:
        fields.append("ctrl.W0_norm")
    out = np.zeros(len(t), dtype=[(f, float) for f in fields])
    qd = sine(t)
    out["time"] = t
    out["plant.q[1]"] = qd[:, 0] - e1
    out["plant.q[2]"] = qd[:, 1] - e2
    out["ctrl.tau[1]"] = tau
    out["ctrl.tau[2]"] = -2.0 * tau
    if w0 is not None:
        out["ctrl.W0_norm"] = w0
    return out


# --------------------------------------------------------------- per period
def test_period_metrics_cut_the_run_into_reference_periods():
    assert pm.PERIOD == pytest.approx(20.0)
    t = np.linspace(0.0, 60.0, 60001)
    # a constant error per period: 0.3 rad, then 0.2, then 0.1
    level = np.where(t < 20.0, 0.3, np.where(t < 40.0, 0.2, 0.1))
    rows = pm.period_metrics(_record(t, level, -0.5 * level, tau=3.0, w0=t))
    assert [r["period"] for r in rows] == [1, 2, 3]
    for r, expected in zip(rows, (0.3, 0.2, 0.1)):
        assert r["rms_e_1"] == pytest.approx(expected, abs=1e-12)
        assert r["max_e_2"] == pytest.approx(0.5 * expected, abs=1e-12)
        assert r["rms_tau_1"] == pytest.approx(3.0) and r["rms_tau_2"] == pytest.approx(6.0)
        assert r["W0_norm"] == pytest.approx(r["t_end"])  # the norm at the period's end
    summary = pm.learning_summary(rows)
    assert summary["periods"] == 3
    assert summary["learning_1"] == pytest.approx(1.0 / 3.0)
    assert summary["monotone_1"] and summary["monotone_2"]
    assert summary["W_max"] == pytest.approx(60.0)


def test_a_rise_beyond_one_percent_is_not_monotone_and_a_diverged_period_is_dropped():
    t = np.linspace(0.0, 60.0, 6001)
    level = np.where(t < 20.0, 0.1, np.where(t < 40.0, 0.1 * 1.009, 0.1 * 1.009 * 1.02))
    rows = pm.period_metrics(_record(t, level, level))
    assert pm.is_monotone(rows[:2], 1) and not pm.is_monotone(rows, 1)
    # leaving |q| <= 100 rad at t = 45 s: the third period is incomplete
    result = _record(t, level, level)
    result["plant.q[2]"][t >= 45.0] = 1e3
    rows = pm.period_metrics(result)
    assert [r["period"] for r in rows] == [1, 2]
    assert pm.learning_summary([])["monotone_1"] is False


def test_horizon_rejects_a_non_integer_number_of_periods():
    assert pm.horizon(10) == pytest.approx(200.0)
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="periods"):
            pm.horizon(bad)


# -------------------------------------------------------------- the study
def test_random_configurations_are_seeded_and_inside_the_space():
    a, b, c = gs.configurations(40, seed=3), gs.configurations(40, seed=3), gs.configurations(40, seed=4)
    assert a == b and a != c
    for config in a:
        for s in gs.SPACE:
            v = config[s.name]
            assert v in s.choices if s.choices else s.low <= v <= s.high
    # a grid is the cross product, in the order given
    grid = gs.configurations(grid={"k": [0.1, 0.01], "hidden0": [10, 20, 40]})
    assert len(grid) == 6 and grid[0] == {"k": 0.1, "hidden0": 10} and grid[-1] == {"k": 0.01, "hidden0": 40}


def test_settings_plants_and_grids_are_parsed_with_errors_naming_the_value():
    assert gs.fmu_parameters({"Kf": 4, "k": 0.01, "hidden0": 20.0}) == {
        "Kf[1]": 4.0, "Kf[2]": 4.0, "k": 0.01, "hidden0": 20}
    assert gs.plant_parameters("stiff") == sc.scenario("stiff").plant
    assert gs.plant_parameters("K=50,m[2]=3") == {"K[1]": 50.0, "K[2]": 50.0, "m[2]": 3.0}
    assert gs.parse_grid(["seed=2,3", "Gamma0=1,10"]) == {"seed": [2, 3], "Gamma0": [1.0, 10.0]}
    with pytest.raises(ValueError, match="'kv'"):
        gs.fmu_parameters({"kv": 1.0})
    with pytest.raises(ValueError, match="'x'"):
        gs.plant_parameters("K=x")
    with pytest.raises(ValueError, match="integers"):
        gs.parse_grid(["hidden0=10.5"])
    with pytest.raises(ValueError, match="not one"):
        gs.gains_samples([{}], ["nominal"], base="aim")


def _row(config, plant, e, tau=40.0, status="ok", monotone=True, **settings):
    return {"config": config, "plant": plant, "status": status, **settings,
            "rms_e_last_1": e, "rms_e_last_2": e / 2, "rms_tau_last_1": tau, "rms_tau_last_2": tau,
            "rms_e_first_1": 2 * e, "rms_e_first_2": e, "learning_1": 0.5, "learning_2": 0.5,
            "monotone_1": monotone, "monotone_2": True}


def test_rank_scores_against_pd_on_the_selection_plants_and_reports_the_others():
    rows = [_row("pd", p, 0.04) for p in ("nominal", "stiff", "K=50")]
    rows += [_row("g0", "nominal", 0.02, k=0.1), _row("g0", "stiff", 0.03, k=0.1), _row("g0", "K=50", 0.08, k=0.1),
             # better, but too much effort on a selection plant
             _row("g1", "nominal", 0.01, tau=50.0, k=0.2), _row("g1", "stiff", 0.01, k=0.2),
             _row("g1", "K=50", 0.01, k=0.2),
             # best and within effort, but its error rose in a period
             _row("g2", "nominal", 0.005, monotone=False, k=0.3), _row("g2", "stiff", 0.005, k=0.3),
             _row("g2", "K=50", 0.005, k=0.3),
             _row("g3", "nominal", 0.01, k=0.4), _row("g3", "stiff", 0.01, k=0.4),
             _row("g3", "K=50", math.nan, status="diverged", k=0.4)]
    gs.add_ratios(rows)
    ranked = gs.rank(rows, select=("nominal", "stiff"))
    assert [c["config"] for c in ranked] == ["g0", "g2", "g1", "g3"]
    best = ranked[0]
    assert best["admissible"] and best["k"] == 0.1
    assert best["score"] == pytest.approx(0.75)  # worst of 0.5 (nominal) and 0.75 (stiff)
    assert best["held_out"] == pytest.approx(2.0)  # K=50 was not used to choose
    assert not any(c["admissible"] for c in ranked[1:])
    assert "| 1 | g0 | 0.1 | 0.75 | 2 |" in gs.best_table(ranked)


# ----------------------------------------------------- the commands, end to end
def test_learn_command_writes_curves_tables_and_the_readme_section(fmu_dir, tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("x\n<!-- learning:begin (written by flexcosim learn --readme) -->\nold\n"
                      "<!-- learning:end -->\ny\n")
    out = tmp_path / "learn"
    assert main(["learn", "nominal", "--controller", "pd", "--controller", "composite", "--periods", "1",
                 "--workers", "0", "--fmu-dir", str(fmu_dir), "--out", str(out), "--no-progress",
                 "--readme", str(readme)]) == 0
    with open(out / "learning.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["controller"], r["period"]) for r in rows] == [("pd", "1"), ("composite", "1")]
    pd_e, nn_e = (float(r["rms_e_1"]) for r in rows)
    assert 0.03 < pd_e < 0.06 and nn_e < pd_e  # the NN already helps in the first period
    assert float(rows[0]["W0_norm"]) == 0.0 and float(rows[1]["W0_norm"]) > 1.0
    assert (out / "learning_nominal.png").stat().st_size > 10_000
    text = readme.read_text()
    assert "old" not in text and "| nominal | composite |" in text and text.endswith("y\n")
    json.loads((out / "learning.json").read_text())  # strict JSON


def test_gains_study_on_a_tiny_grid_and_its_sample_equals_flexcosim_run(fmu_dir, tmp_path):
    out = tmp_path / "study"
    assert main(["sweep", "gains", "--grid", "k=0.001,0.01", "--grid", "hidden0=20", "--plant", "nominal",
                 "--select", "nominal", "--periods", "1", "--workers", "0", "--fmu-dir", str(fmu_dir),
                 "--out", str(out), "--no-progress"]) == 0
    with open(out / "sweep.csv") as f:
        rows = {r["config"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"pd", "composite", "g000", "g001"}
    assert float(rows["pd"]["error_ratio"]) == 1.0
    assert all(rows[c]["status"] == "ok" for c in rows)
    assert "g000" in (out / "best.md").read_text()
    for name in ("gains_settings.png", "gains_effort.png", "best.json", "summary.json"):
        assert (out / name).exists(), name
    info = json.loads((out / "summary.json").read_text())
    assert info["best"][0]["config"] in ("g000", "g001", "composite")

    # the study's sample is the same co-simulation as `flexcosim run` with those settings
    run = run_scenario("nominal", "composite", fmu_dir, stop_time=pm.PERIOD, progress=False,
                       overrides={"ctrl.k": 0.001, "ctrl.hidden0": 20})
    g0 = rows["g000"]
    for i in (1, 2):
        assert float(g0[f"rms_e_{i}"]) == run.metrics[f"joint{i}"]["rms_e"]
        assert float(g0[f"peak_tau_{i}"]) == run.metrics[f"joint{i}"]["peak_tau"]
        assert float(g0[f"rms_e_last_{i}"]) == pm.period_metrics(run.result)[0][f"rms_e_{i}"]


def test_gains_options_are_refused_by_the_other_sweeps(fmu_dir, tmp_path):
    with pytest.raises(ValueError, match="gains study"):
        sw.sweep("stiffness", tmp_path, fmu_dir, samples=1, periods=2, workers=0, progress=False)
    with pytest.raises(ValueError, match="--periods"):
        sw.sweep("gains", tmp_path, fmu_dir, stop_time=4.0, workers=0, progress=False)
    with pytest.raises(ValueError, match="selection plants"):
        sw.sweep("gains", tmp_path, fmu_dir, plants=["nominal"], select=["stiff"], workers=0, progress=False)


# ------------------------------------------------------------------ presets
def test_tuned_presets_change_only_the_open_settings():
    from controller_fmu.composite import TUNED, CompositeParams

    model, tuned = lookup.controller("composite-tuned")
    assert model == "CompositeNNController"
    # the studies' values (docs/studies/gains.md, docs/studies/longrun.md), documented in docs/model.md
    assert tuned == presets.composite_parameters(TUNED)
    doc = (Path(__file__).resolve().parents[1] / "docs" / "model.md").read_text()
    for name, value in TUNED.items():
        shown = f"{value[0]:g}" if isinstance(value, tuple) else f"{value:g}"
        assert f"{name} = {shown}" in doc, (name, shown)
    # claim 5: no high-gain feedback, so the feedback gains stay the paper's
    assert not any(name.startswith(("Kv[", "Lambda[")) for name in tuned)
    rigid = lookup.controller("rigid-tuned")[1]
    assert rigid == {**tuned, "gamma": 0.0}
    params = CompositeParams.preset("composite-tuned")
    assert params.gamma == CompositeParams().gamma and params.Kv == CompositeParams().Kv
    assert not params.problems()
    assert presets.composite_parameters({"Kf": (2.0, 3.0), "seed": 4.0}) == {"Kf[1]": 2.0, "Kf[2]": 3.0, "seed": 4}
