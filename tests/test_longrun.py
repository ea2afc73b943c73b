"""The long-run study's machinery on a plan small enough for the suite.

The real study runs 1000 s per run (docs/study/longrun/); here a reference of period 2 s and
8 s runs check the windows, the measurement noise, the ratios to PD, the ranking, the pruning of
a configuration that diverged, the held-out stage, resuming, and the files.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cosim.experiments import longrun as lr
from cosim.tools.cli import main

FAST_SINE = "sine:A=0.1,0.1;omega=3.141592653589793"      # period 2 s


def tiny_plan(**changes):
    plan = lr.StudyPlan(
        configs={"proj": {"M0": 5.0, "M1": 3.0}, "wild": {"Gamma0": 400.0, "k": 0.0}},
        references=[FAST_SINE], plants=["nominal", "K50"],
        heldout_references=["sine:A=0.05,0.05;omega=6.283185307179586"], heldout_plants=["heavy"],
        horizon=8.0, finalists=1)
    for key, value in changes.items():
        setattr(plan, key, value)
    return plan


def test_windows_tail_and_growth_of_one_case():
    row = lr.run_case(lr.Case("proj", "composite-tuned", {"M0": 5.0, "M1": 3.0}, FAST_SINE, "nominal", 0, 8.0))
    assert row["status"] == "ok" and row["window"] == pytest.approx(2.0)
    assert [w["window"] for w in row["windows"]] == [1, 2, 3, 4]
    assert max(w["W0_norm"] for w in row["windows"]) <= 5.0 * (1 + 1e-12)
    # the last tenth of 4 windows is the last window; growth against the one before
    last, before = row["windows"][-1], row["windows"][-2]
    assert row["tail_e_1"] == pytest.approx(last["rms_e_1"], rel=1e-12)
    assert row["growth"] == pytest.approx(max(last["W0_norm"] / before["W0_norm"],
                                              last["W1_norm"] / before["W1_norm"]) - 1.0, rel=1e-9)


def test_measurement_noise_has_its_sigma_and_leaves_the_plant_alone():
    from plant_fmu.model import FlexibleJointArm

    arm = FlexibleJointArm()
    noisy = lr.NoisyMeasurement(arm, seed=3)
    q = []
    for k in range(4000):
        q.append(noisy.q[0] - arm.q[0])
        noisy.step(k * 1e-3, 1e-3, (0.0, 0.0))
    assert np.std(q) == pytest.approx(lr.NOISE["q"], rel=0.05)
    assert abs(np.mean(q)) < 4 * lr.NOISE["q"] / math.sqrt(len(q))
    assert noisy.true_q[-1] == arm.q
    clean = lr.NoisyMeasurement(FlexibleJointArm(), seed=-1)
    assert clean.q == clean.plant.q


def test_study_ranks_prunes_holds_out_and_resumes(tmp_path):
    plan = tiny_plan()
    info = lr.study(tmp_path, plan, workers=0, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "rows.jsonl").read_text().splitlines()]
    by = {(r["config"], r["reference"], r["plant"]): r for r in rows}
    # the high-gain configuration diverges on the first member and is not run on the second
    wild = by[("wild", FAST_SINE, "nominal")]
    assert wild["status"] == "diverged" and ("wild", FAST_SINE, "K50") not in by
    # ratios recomputed from the rows
    for plant in ("nominal", "K50"):
        ours, pd = by[("proj", FAST_SINE, plant)], by[("pd", FAST_SINE, plant)]
        ratio = max(ours[f"tail_e_{i}"] / pd[f"tail_e_{i}"] for i in (1, 2))
        got = [r for r in lr.ratios(rows) if r["key"] == ours["key"]][0]["error_ratio"]
        assert got == pytest.approx(ratio, rel=1e-12)
    ranked = info["ranking"]
    assert [r["config"] for r in ranked] == ["proj", "wild"]
    assert ranked[0]["admissible"] and not ranked[1]["bounded"]
    assert info["finalists"] == ["proj"]
    assert ("proj", plan.heldout_references[0], "heavy") in by            # the held-out stage ran
    for name in ("ranking.md", "members.md", "heldout.md", "claims.md", "norms.png", "heldout_norms.png",
                 "summary.json"):
        assert (tmp_path / name).exists(), name
    assert info["task_seconds_per_simulated_second"] > 0
    # resumed: nothing is run again
    count = len(rows)
    lr.study(tmp_path, plan, workers=0, progress=False)
    assert len((tmp_path / "rows.jsonl").read_text().splitlines()) == count


def test_a_study_whose_every_configuration_diverges_writes_its_tables_and_figures(tmp_path):
    plan = tiny_plan(configs={"wild": {"Gamma0": 400.0, "k": 0.0}}, plants=["nominal"], claim_plants=())
    info = lr.study(tmp_path, plan, workers=0, progress=False)
    [wild] = info["ranking"]
    assert wild["config"] == "wild" and not wild["bounded"] and not wild["admissible"]
    assert len(wild["diverged"]) == 1 and " at " in wild["diverged"][0]
    # no admissible configuration: the best of the rest is held out, and is said to diverge there too
    assert info["finalists"] == ["wild"]
    assert "diverged at" in (tmp_path / "heldout.md").read_text()
    for name in info["files"] + ["summary.json"]:
        assert (tmp_path / name).stat().st_size > 0, name


def test_rank_puts_admissible_first_and_penalises_growth():
    def row(config, plant, e, tau=40.0, growth=0.0, status="ok"):
        return {"config": config, "reference": "r", "plant": plant, "noise_seed": 0, "status": status,
                "diverged_at": None if status == "ok" else 5.0, "key": f"{config}|{plant}",
                "tail_e_1": e, "tail_e_2": e, "tail_tau_1": tau, "tail_tau_2": tau, "growth": growth}

    rows = [row("pd", "a", 0.04), row("pd", "b", 0.04),
            row("lean", "a", 0.010), row("lean", "b", 0.012),
            row("drifting", "a", 0.008, growth=0.03), row("drifting", "b", 0.008, growth=0.03),
            row("costly", "a", 0.005, tau=50.0), row("costly", "b", 0.005, tau=50.0)]
    ranked = lr.rank(rows)
    names = [r["config"] for r in ranked]
    assert names == ["drifting", "lean", "costly"] or names == ["lean", "drifting", "costly"]
    scores = {r["config"]: r["score"] for r in ranked}
    assert scores["lean"] == pytest.approx(0.3)
    assert scores["drifting"] == pytest.approx(0.2 + lr.GROWTH_PENALTY * 0.03)
    assert names[0] == "lean"                                              # 0.3 < 0.35: drift costs it the lead
    assert not {r["config"]: r for r in ranked}["costly"]["admissible"]    # 1.25 x PD's effort


@pytest.mark.parametrize("args, fragment", [(["--horizon", "-1"], "--horizon -1.0"),
                                            (["--workers", "-2"], "--workers -2")])
def test_longrun_command_refuses_bad_numbers(args, fragment, tmp_path, capsys):
    assert main(["longrun", *args, "--out", str(tmp_path)]) == 2
    assert fragment in capsys.readouterr().err
