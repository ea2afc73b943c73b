"""Long runs of the shipped presets: the weights stay within the bound their law guarantees.

The default run simulates every NN preset for 200 s (ten periods of the nominal reference) in
the in-process loop, which our master reproduces exactly (tests/test_closed_loop.py), and checks
the guaranteed bound on |W0| and |W1| at every step:

* e-modification alone, each held step is a convex combination of W and ``sigma v^T / (k |xi|)``
  (docs/model.md, section 3.6). With ``|sigma| <= sqrt(s)`` (sigmoids in (0, 1)), ``|r| <= |xi|``
  and ``|phi + r| <= sqrt(2) |xi|``, that gives ``|W0| <= sqrt(s0) / k`` and
  ``|W1| <= sqrt(2 s1) / k`` for every input, from W = 0;
* the projection: ``|W0| <= M0``, ``|W1| <= M1`` (section 3.7); the bound is the smaller of the two.

The previous ``composite-tuned`` (e-modification with k = 1.08e-4, no projection) had
|W0| = 106 at 400 s and diverged at 489.5 s; its bound sqrt(80) / 1.08e-4 = 8e4 said nothing.

The 1000 s check of the acceptance criteria (``flexcosim learn --periods 50`` through the FMUs)
is marked ``slow``: ``.ci/run`` runs it after the default suite; ``pytest -m slow`` runs it alone.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller_fmu.composite import CompositeNNController, CompositeParams
from cosim.engine.loop import run_inprocess
from plant_fmu.model import FlexibleJointArm

H = 1e-3
PERIOD = 20.0


def guaranteed_bounds(p: CompositeParams):
    """(bound on |W0|, bound on |W1|) of the law ``p`` (module docstring)."""
    emod = (math.sqrt(p.hidden0) / p.k, math.sqrt(2 * p.hidden1) / p.k) if p.k > 0 else (math.inf, math.inf)
    proj = (p.M0 or math.inf, p.M1 or math.inf)
    return min(emod[0], proj[0]), min(emod[1], proj[1])


def period_rms(record, periods):
    t = record["time"]
    qd = np.outer(np.sin(0.1 * math.pi * t), (2.0, 3.0))
    out = []
    for k in range(periods):
        sel = (t >= k * PERIOD - 1e-9) & (t < (k + 1) * PERIOD - 1e-9)
        e = qd[sel] - np.stack([record["plant.q[1]"][sel], record["plant.q[2]"][sel]], axis=1)
        out.append(np.sqrt(np.mean(e * e, axis=0)))
    return np.array(out)


@pytest.fixture(scope="module")
def long_runs():
    runs = {}
    for name in ("pd", "composite", "rigid", "composite-tuned", "rigid-tuned"):
        params = CompositeParams.preset(name)
        rec = run_inprocess(FlexibleJointArm(), CompositeNNController(params), 10 * PERIOD, H,
                            record=["plant.q[1]", "plant.q[2]", "ctrl.W0_norm", "ctrl.W1_norm", "ctrl.tau[1]",
                                    "ctrl.tau[2]"])
        runs[name] = (params, rec)
    return runs


@pytest.mark.parametrize("name", ["composite", "rigid", "composite-tuned", "rigid-tuned"])
def test_presets_keep_their_weights_within_the_guaranteed_bound_for_200_s(long_runs, name):
    params, rec = long_runs[name]
    assert rec.divergence is None, rec.divergence
    b0, b1 = guaranteed_bounds(params)
    assert math.isfinite(b0), f"{name}: no bound on W0 is guaranteed"
    assert rec["ctrl.W0_norm"].max() <= b0 * (1 + 1e-12)
    if params.gamma != 0.0:
        assert rec["ctrl.W1_norm"].max() <= b1 * (1 + 1e-12)
    else:
        assert rec["ctrl.W1_norm"].max() == 0.0   # W1 is not adapted at gamma = 0


@pytest.mark.parametrize("name", ["composite-tuned", "rigid-tuned"])
def test_tuned_presets_learn_and_beat_pd_over_ten_periods(long_runs, name):
    _, rec = long_runs[name]
    _, pd = long_runs["pd"]
    ours, base = period_rms(rec, 10), period_rms(pd, 10)
    # learning: the last period is below the first by a fifth or more, and at most half of PD's
    assert np.all(ours[-1] < 0.8 * ours[0]), ours
    assert np.all(ours[-1] < 0.5 * base[-1]), (ours[-1], base[-1])
    # every period within 1 % of the one before, or lower (the learning curve falls)
    assert np.all(ours[1:] <= ours[:-1] * 1.01), ours


def test_the_paper_presets_bound_is_what_its_law_guarantees():
    p = CompositeParams.preset("composite")
    b0, b1 = guaranteed_bounds(p)
    assert b0 == pytest.approx(math.sqrt(10) / 0.1) and b1 == pytest.approx(math.sqrt(20) / 0.1)
    tuned = CompositeParams.preset("composite-tuned")
    assert guaranteed_bounds(tuned) == (tuned.M0, tuned.M1)        # the projection binds


# ------------------------------------------------------------------------ the 1000 s check
@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_tuned_presets_over_1000_s_meet_the_long_run_criteria(fmu_dir, tmp_path):
    """Nominal, 50 periods, through our master and the FMUs: bounded; periods 46-50 at most 0.5x
    PD's error; |W0|, |W1| grow less than 2 % over periods 40-50; effort at most 1.1x PD's."""
    from cosim.experiments.learning import learning_curves

    done = learning_curves(tmp_path / "learn", fmu_dir, ["nominal"], ["pd", "composite-tuned", "rigid-tuned"],
                           periods=50, workers=2, progress=False)
    rows = {r["controller"]: r for r in done["rows"]}
    pd = rows["pd"]["period_rows"]
    for name in ("composite-tuned", "rigid-tuned"):
        row = rows[name]
        assert row["status"] == "ok" and row["periods"] == 50, (name, row["status"], row.get("diverged_at"))
        periods = row["period_rows"]
        for p in range(45, 50):
            for i in (1, 2):
                assert periods[p][f"rms_e_{i}"] <= 0.5 * pd[p][f"rms_e_{i}"], (name, p + 1, i)
                assert periods[p][f"rms_tau_{i}"] <= 1.1 * pd[p][f"rms_tau_{i}"], (name, p + 1, i)
        for norm in ("W0_norm", "W1_norm"):
            start, end = periods[39][norm], periods[49][norm]
            if start > 0.0:
                assert end / start - 1.0 < 0.02, (name, norm, start, end)
    table = (tmp_path / "learn" / "ablation.md").read_text()
    assert "composite-tuned" in table and "norm growth" in table
    assert json.loads((tmp_path / "learn" / "learning.json").read_text())["periods"] == 50
