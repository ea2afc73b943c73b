"""The gains study's logic checked on real runs, and the metrics it rests on against analytic signals.

The study (``flexcosim sweep gains``) turns runs into ratios, an admissibility verdict and a
ranking; these tests recompute each of them here, from the raw time series of the same
co-simulations (``run_scenario``), with nothing but numpy, and compare.
"""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from cosim.experiments import gains as gs
from cosim.experiments import periods as pm
from cosim.experiments import sweep as sw
from cosim.experiments.metrics import sine
from cosim.experiments.runs import run_scenario
from cosim.experiments.sweepkind import refused_set
from cosim.tools.cli import main

PERIODS = 2
GRID = {"k": [0.001, 0.05], "hidden0": [20]}


def raw_period_rms(result, periods=PERIODS, T=pm.PERIOD):
    """Per period and joint: RMS |e| and RMS |tau|, from the time series alone."""
    t = result["time"]
    qd = sine(t)
    e_rms, tau_rms = np.zeros((periods, 2)), np.zeros((periods, 2))
    for p in range(periods):
        sel = (t >= p * T - 1e-9) & (t < (p + 1) * T - 1e-9)
        for i in (1, 2):
            e = qd[sel, i - 1] - result[f"plant.q[{i}]"][sel]
            e_rms[p, i - 1] = math.sqrt(np.mean(e * e))
            tau = result[f"ctrl.tau[{i}]"][sel]
            tau_rms[p, i - 1] = math.sqrt(np.mean(tau * tau))
    return e_rms, tau_rms


@pytest.fixture(scope="module")
def study(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    info = sw.sweep("gains", out, fmu_dir, grid=GRID, plants=["nominal"], select=["nominal"], periods=PERIODS,
                    workers=0, progress=False)
    with open(out / "sweep.csv") as f:
        rows = {r["config"]: r for r in csv.DictReader(f)}
    raw = {"pd": run_scenario("nominal", "pd", fmu_dir, stop_time=PERIODS * pm.PERIOD, progress=False)}
    for c, k in enumerate(GRID["k"]):
        raw[f"g00{c}"] = run_scenario("nominal", "composite", fmu_dir, stop_time=PERIODS * pm.PERIOD,
                                      progress=False, overrides={"ctrl.k": k, "ctrl.hidden0": 20})
    return info, rows, {name: raw_period_rms(run.result) for name, run in raw.items()}, out


def test_ratios_learning_and_monotone_equal_their_recomputation_from_the_raw_runs(study):
    _, rows, raw, _ = study
    pd_e, pd_tau = raw["pd"]
    for config in ("g000", "g001"):
        e, tau = raw[config]
        row = rows[config]
        assert float(row["error_ratio"]) == pytest.approx(max(e[-1] / pd_e[-1]), rel=1e-12)
        assert float(row["effort_ratio"]) == pytest.approx(max(tau[-1] / pd_tau[-1]), rel=1e-12)
        for i in (1, 2):
            assert float(row[f"learning_{i}"]) == pytest.approx(e[-1, i - 1] / e[0, i - 1], rel=1e-12)
            falls = bool(np.all(e[1:, i - 1] <= e[:-1, i - 1] * 1.01))
            assert (row[f"monotone_{i}"] == "True") == falls


def test_admissibility_and_ranking_follow_from_the_raw_runs(study):
    info, _, raw, out = study
    pd_e, pd_tau = raw["pd"]
    expected = {}
    for config in ("g000", "g001"):
        e, tau = raw[config]
        score = max(e[-1] / pd_e[-1])
        admissible = (max(tau[-1] / pd_tau[-1]) <= gs.EFFORT_LIMIT
                      and bool(np.all(e[1:] <= e[:-1] * 1.01)))
        expected[config] = (not admissible, score)
    best = json.loads((out / "best.json").read_text())
    ranked = [c for c in (r["config"] for r in best) if c in expected]
    assert ranked == sorted(expected, key=lambda c: expected[c])
    for r in best:
        if r["config"] in expected:
            assert r["admissible"] == (not expected[r["config"]][0])
            assert r["score"] == pytest.approx(expected[r["config"]][1], rel=1e-12)
    assert info["best"][0]["config"] in expected or info["best"][0]["config"] == "composite"


def test_a_set_value_that_the_grid_varies_is_refused_naming_both(fmu_dir, tmp_path, capsys):
    with pytest.raises(ValueError, match=r"--set ctrl.k=0.5: the gains study varies ctrl.k; give its values in "
                                         r"--grid k="):
        sw.sweep("gains", tmp_path, fmu_dir, grid={"k": [0.001]}, plants=["nominal"], select=["nominal"],
                 periods=1, workers=0, progress=False, overrides={"ctrl.k": 0.5})
    code = main(["sweep", "gains", "--grid", "k=0.001", "--plant", "nominal", "--select", "nominal",
                 "--periods", "1", "--workers", "0", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "cli"),
                 "--no-progress", "--set", "ctrl.k=0.5"])
    err = capsys.readouterr().err
    assert code == 2 and "--set ctrl.k=0.5" in err and "--grid k" in err and len(err.strip().splitlines()) == 1
    # random draws vary every setting of the space: the same refusal
    draws = sw.sweep_kind("gains", samples=2, plants=["nominal"], select=["nominal"])
    assert "the random draws set it" in refused_set(draws, [("ctrl.Gamma0", "ctrl.Gamma0=5")])


def test_a_set_controller_value_never_reaches_the_pd_baseline(fmu_dir, tmp_path):
    sw.sweep("gains", tmp_path, fmu_dir, grid={"k": [0.001]}, plants=["nominal"], select=["nominal"],
             periods=1, workers=0, progress=False, overrides={"ctrl.Gamma0": 5.0, "plant.K[1]": 90.0})
    with open(tmp_path / "sweep.csv") as f:
        rows = {r["config"]: r for r in csv.DictReader(f)}
    assert float(rows["pd"]["W_max"]) == 0.0            # PD stayed Kv r - Kf z': no weights
    assert float(rows["g000"]["W_max"]) > 0.0
    # the plant's value reached every run, the baseline's too: compare with a PD run at K[1] = 90
    run = run_scenario("nominal", "pd", fmu_dir, stop_time=pm.PERIOD, progress=False,
                       overrides={"plant.K[1]": 90.0})
    assert float(rows["pd"]["rms_e_1"]) == run.metrics["joint1"]["rms_e"]


# --------------------------------------------------------------------------- the burst metric
def _torque_record(fs, seconds, signal):
    t = np.arange(round(seconds * fs) + 1) / fs
    rec = np.zeros(t.size, dtype=[(n, float) for n in ("time", "plant.q[1]", "plant.q[2]", "ctrl.tau[1]",
                                                       "ctrl.tau[2]")])
    rec["time"] = t
    qd = sine(t)
    rec["plant.q[1]"], rec["plant.q[2]"] = qd[:, 0], qd[:, 1]
    rec["ctrl.tau[1]"] = signal(t)
    rec["ctrl.tau[2]"] = 40.0 * np.sin(2 * math.pi * 0.05 * t)   # the reference's own band: no burst
    return rec


def test_burst_of_a_14_hz_sine_is_its_rms_and_the_reference_band_gives_none():
    a = 3.0
    rows = pm.period_metrics(_torque_record(1000.0, 40.0, lambda t: a * np.sin(2 * math.pi * 14.0 * t)))
    assert len(rows) == 2
    for row in rows:
        assert row["burst_1"] == pytest.approx(a / math.sqrt(2), rel=0.01)
        assert row["burst_2"] < 0.01 * a


def test_burst_is_the_loudest_one_second_window():
    a = 2.0
    # a 14 Hz burst between t = 10 and 11 s only
    burst = lambda t: np.where((t >= 10.0) & (t < 11.0), a * np.sin(2 * math.pi * 14.0 * t), 0.0)  # noqa: E731
    row = pm.period_metrics(_torque_record(1000.0, 20.0, burst))[0]
    assert row["burst_1"] == pytest.approx(a / math.sqrt(2), rel=0.05)


@pytest.mark.parametrize("fs", [50.0, 40.0])
def test_burst_is_undefined_when_sampled_at_50_hz_or_less(fs):
    row = pm.period_metrics(_torque_record(fs, 40.0, lambda t: np.sin(2 * math.pi * 14.0 * t)))[0]
    assert math.isnan(row["burst_1"]) and math.isnan(row["burst_2"])
