"""The frontier study's parts: the composite adaptation (k_pred), the point-to-point reference,
the screen and the frontier's table."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.composite import CompositeNNController, CompositeParams, composite_signal
from cosim.experiments import frontier, longrun
from cosim.experiments.references import PointToPoint, ReferenceError, parse_reference


# ------------------------------------------------------------------ the composite adaptation
def _sampled(k_pred: float, seed: int = 3) -> CompositeNNController:
    """A controller with random weights, sampled once at a state with a deflection (no leaks, no bounds)."""
    ctrl = CompositeNNController(CompositeParams(k=0.0, k_pred=k_pred, hidden0=7, hidden1=5))
    rng = np.random.default_rng(seed)
    state = ctrl.get_state()
    state["W0"] = rng.normal(0.0, 2.0, (7, 2)).tolist()
    state["W1"] = rng.normal(0.0, 1.0, (5, 2)).tolist()
    ctrl.set_state(state)
    ctrl.output(0.7, (0.3, -0.2), (0.1, 0.4), (0.35, -0.1), (0.0, 0.5))
    return ctrl


def test_the_prediction_error_is_the_networks_output_less_the_spring_torque():
    ctrl = _sampled(0.0)
    s = ctrl._sample
    F0 = np.array(s["tau0"]) - np.array(ctrl.params.Kv) * np.array(s["r"])
    spring = np.array(ctrl.params.K_nom) * (np.array((0.35, -0.1)) - np.array((0.3, -0.2)))
    eps = np.array(s["r"]) - np.array(composite_signal(s["r"], s["phi_rate"], ctrl.params.Kv, 1.0))
    np.testing.assert_allclose(eps, F0 - spring, rtol=1e-12, atol=1e-9)
    assert np.all(np.abs(eps) > 1.0)         # a real error to learn from
    assert composite_signal(s["r"], s["phi_rate"], ctrl.params.Kv, 0.0) == tuple(s["r"])


@pytest.mark.parametrize("k_pred", [1e-3, 0.03])
def test_w0_moves_along_the_gradient_of_the_squared_prediction_error(k_pred):
    """Without leaks, W0(t + h) - W0 = h Gamma0 sigma (r - k_pred eps)^T: the added step is
    -k_pred h Gamma0 sigma eps^T, the gradient step of k_pred Gamma0 |eps|^2 / 2."""
    h = 1e-3
    paper, composite = _sampled(0.0), _sampled(k_pred)
    before = paper.W0
    sigma = paper._layer0.sigma.copy()
    s = paper._sample
    eps = np.array(s["phi_rate"]) - np.array(paper.params.Kv) * np.array(s["r"])
    paper.advance(h)
    composite.advance(h)
    gamma0 = paper.params.Gamma0
    np.testing.assert_allclose(paper.W0 - before, h * gamma0 * np.outer(sigma, s["r"]), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(composite.W0 - paper.W0, -k_pred * h * gamma0 * np.outer(sigma, eps),
                               rtol=1e-9, atol=1e-15)
    # W1's law is the paper's either way
    np.testing.assert_array_equal(composite.W1, paper.W1)


def test_the_prediction_error_alone_fits_the_spring_torque():
    """On the reference (e = r = 0) only the prediction error drives W0: gradient descent on
    |eps|^2 with sigma held, so eps shrinks by ``1 - k_pred Gamma0 h |sigma|^2`` a step."""
    k_pred, h = 0.2, 1e-3
    ctrl = CompositeNNController(CompositeParams(k=0.0, k_pred=k_pred, hidden0=7, hidden1=5, reference="external"))
    q, dq, qf, dqf = (0.3, -0.2), (0.1, 0.4), (0.35, -0.1), (0.1, 0.4)
    errors = []
    for step in range(2000):
        ctrl.output(step * h, q, dq, qf, dqf, q, dq, (0.0, 0.0))
        s = ctrl._sample
        assert s["r"] == (0.0, 0.0)
        errors.append(np.array(s["phi_rate"]))        # eps = phi' - Kv r = phi'
        ctrl.advance(h)
    sigma2 = float(np.dot(ctrl._layer0.sigma, ctrl._layer0.sigma))
    shrink = 1.0 - k_pred * ctrl.params.Gamma0 * h * sigma2
    np.testing.assert_allclose(errors[1], shrink * errors[0], rtol=1e-9)
    assert np.abs(errors[-1]).max() < 0.01 * np.abs(errors[0]).max()
    assert np.abs(errors[0]).max() > 1.0


def test_k_pred_is_an_fmu_parameter_with_its_unit():
    from controller_fmu.fmu import VARIABLES

    v = {x.name: x for x in VARIABLES}["k_pred"]
    assert v.causality == "parameter" and v.start == 0.0 and v.unit == "rad/(N.m.s)"
    with pytest.raises(ValueError, match="k_pred"):
        CompositeParams(k_pred=-1.0).validate()


# ------------------------------------------------------------------ the point-to-point reference
def test_a_point_to_point_move_rests_and_its_derivatives_are_consistent():
    ref = parse_reference("p2p:A=1,1.5;move=4;dwell=6")
    assert isinstance(ref, PointToPoint) and ref.period == 20.0
    t = np.arange(0.0, 40.0, 1e-3)
    q, dq, ddq = ref.sample(t)
    np.testing.assert_allclose(q[0], (-1.0, -1.5))
    np.testing.assert_allclose(ref.sample(np.array([4.0, 14.0]))[0], [(1.0, 1.5), (-1.0, -1.5)], atol=1e-12)
    # at rest during the dwells, and the peak rate of the quintic
    rest = (t % 10.0 > 4.0 + 1e-9)
    assert np.all(dq[rest] == 0.0) and np.all(ddq[rest] == 0.0)
    np.testing.assert_allclose(np.abs(dq).max(0), 1.875 * 2 * np.array([1.0, 1.5]) / 4.0, rtol=1e-6)
    # q_d' and q_d'' are the derivatives of q_d (central differences), and periodic
    np.testing.assert_allclose(np.gradient(q[:, 1], t)[1:-1], dq[1:-1, 1], atol=1e-5)
    np.testing.assert_allclose(np.gradient(dq[:, 1], t)[1:-1], ddq[1:-1, 1], atol=2e-3)
    np.testing.assert_allclose(ref.sample(t + 20.0), ref.sample(t), atol=1e-9)
    assert np.abs(np.diff(q[:, 0])).max() < 1e-3 and np.abs(np.diff(dq[:, 0])).max() < 1e-3


def test_a_point_to_point_move_has_centres():
    ref = parse_reference("p2p:A=1.5,1;move=3;dwell=2;offset=0.3,-0.2")
    lo, hi = ref.sample(np.array([0.0, 3.0]))[0]
    np.testing.assert_allclose(lo, (0.3 - 1.5, -0.2 - 1.0))
    np.testing.assert_allclose(hi, (0.3 + 1.5, -0.2 + 1.0))
    assert ref.period == 10.0 and "rests of 2 s" in ref.describe()


@pytest.mark.parametrize("text, words", [
    ("p2p:move=0", "move = 0.0"), ("p2p:dwell=-1", "dwell = -1.0"), ("p2p:A=1", "needs 2 values"),
    ("p2p:speed=2", "'speed=2' is not one of"), ("p2p:A=1,1.5;offset=0", "offset = [0.0]")])
def test_a_bad_point_to_point_text_names_the_value(text, words):
    with pytest.raises(ReferenceError, match=words.replace("[", r"\[").replace("]", r"\]")):
        parse_reference(text)


# ------------------------------------------------------------------ the screen and the frontier
def _row(config, member, e, tau=40.0, status="ok", peaks=(0.2, 0.05, 0.04), growth=0.0):
    ref, plant, seed = member
    windows = [{"max_e_1": p, "max_e_2": p / 2, "W0_norm": 1.0, "W1_norm": 1.0} for p in peaks]
    return {"config": config, "reference": ref, "plant": plant, "noise_seed": seed, "status": status,
            "tail_e_1": e, "tail_e_2": e, "tail_tau_1": tau, "tail_tau_2": tau, "growth": growth,
            "windows": windows, "diverged_at": None if status == "ok" else 50.0, "key": f"{config}|{member}"}


def test_the_screen_keeps_the_best_within_the_effort_bound_and_the_kept():
    plan = longrun.StudyPlan(configs={n: {} for n in "abcde"}, references=["r"], plants=["p"],
                             heldout_references=[], heldout_plants=[], screen=2, keep=("e",))
    m = ("r", "p", 0)
    rows = [_row("pd", m, 0.04), _row("a", m, 0.01, tau=50.0),   # best error, too much effort
            _row("b", m, 0.02), _row("c", m, 0.03), _row("d", m, 0.015, status="diverged"), _row("e", m, 0.039)]
    assert plan.screened(rows) == ["b", "c", "e"]


def test_a_screened_out_configuration_is_never_admissible_and_the_frontier_says_so():
    m1, m2 = ("r", "p", 0), ("r", "q", 0)
    rows = [_row("pd", m1, 0.04), _row("pd", m2, 0.04), _row("full", m1, 0.02), _row("full", m2, 0.03),
            _row("cut", m1, 0.001)]
    ranked = {r["config"]: r for r in longrun.rank(rows)}
    assert ranked["full"]["admissible"] and not ranked["cut"]["admissible"]
    assert ranked["cut"]["diverged"] == ["screened out after 1 of 2 members"]
    table = frontier.frontier(rows)
    assert [r["config"] for r in table] == ["full", "cut"]
    full = table[0]
    assert full["worst_error_ratio"] == pytest.approx(0.75) and full["median_error_ratio"] == pytest.approx(0.625)
    # bursts skip the first window (the transient from zero weights)
    assert full["burst"] == pytest.approx(0.05) and full["margin"] == pytest.approx(10.0)
    text = frontier.frontier_table(table, {"full": {"Kf": (3.0, 3.0), "k_pred": 0.003}})
    assert "| full | Kf = 3, k_pred = 0.003 | yes | 0.750 |" in text and "| cut | - | screened out |" in text


def test_the_frontier_plan_has_the_family_the_issue_names():
    plan = frontier.FRONTIER_PLAN
    assert len(plan.members()) >= 24 and len(plan.heldout_references) * len(plan.heldout_plants) * len(
        plan.heldout_noise_seeds) >= 12
    kinds = {r.split(":")[0] for r in plan.references}
    assert kinds == {"sine", "random", "p2p"}
    assert max(c.get("hidden0", plan.gains["hidden0"]) for c in plan.configs.values()) >= 200
    assert any(c.get("k_pred", 0) > 0 for c in plan.configs.values())
    assert not set(plan.references) & set(plan.heldout_references)
    assert not set(plan.plants) & set(plan.heldout_plants) and not set(plan.noise_seeds) & set(plan.heldout_noise_seeds)
    assert math.isclose(plan.horizon, 1000.0)


def test_a_screened_study_writes_the_frontier_and_runs_the_screened_only(tmp_path):
    """A plan of 2 s periods: three configurations on the first member, the best one after it."""
    from cosim.experiments.studysim import available, longrun_runner

    if not available():
        pytest.skip("the study simulator's kernels do not compile here")
    fast = "sine:A=0.1,0.1;omega=3.141592653589793"
    plan = longrun.StudyPlan(
        configs={"proj": {"M0": 5.0, "M1": 3.0}, "pred": {"M0": 5.0, "M1": 3.0, "k_pred": 0.003},
                 "wild": {"Gamma0": 400.0, "k": 0.0}},
        references=[fast], plants=["nominal", "K50"], heldout_references=["p2p:A=0.05,0.05;move=1;dwell=1"],
        heldout_plants=["heavy"], horizon=4.0, finalists=1, claim_plants=(), screen=1, effort_bound=1.3,
        heldout_also=("proj", "pred"))
    info = longrun.study(tmp_path, plan, workers=1, progress=False, runner=longrun_runner,
                         report=frontier.write_frontier)
    rows = [r for r in longrun.Journal(tmp_path / "rows.jsonl", longrun.case_key).rows(plan.ranking_cases()).values()]
    on_second = {r["config"] for r in rows if r["plant"] == "K50"}
    assert len(on_second - {"pd"}) == 1                       # the screen let one configuration through
    ranked = {r["config"]: r for r in info["ranking"]}
    assert sum(r["admissible"] for r in ranked.values()) <= 1
    assert any("screened out after 1 of 2 members" in d for r in ranked.values() for d in r["diverged"])
    text = (tmp_path / "frontier.md").read_text()
    assert "screened out" in text and (tmp_path / "frontier.png").stat().st_size > 1000
    assert "frontier.md" in info["files"] and "frontier.png" in info["files"]
    # the configurations named to be held out are, whatever the screen and the ranking made of them
    held = {r["config"] for r in longrun.Journal(tmp_path / "rows.jsonl", longrun.case_key).rows(
        plan.heldout_cases(["proj", "pred"])).values()}
    assert {"proj", "pred", "pd"} <= held
    assert "| proj |" in (tmp_path / "heldout.md").read_text() and "| pred |" in (tmp_path / "heldout.md").read_text()


def test_the_second_round_is_the_first_rounds_family_with_the_lag_normalisation():
    first, second = frontier.FRONTIER_PLAN, frontier.LAG_PLAN
    assert second.members() == first.members() and second.heldout_references == first.heldout_references
    assert second.gains == first.gains and frontier.PLANS["lag"] is second and frontier.PLANS["frontier"] is first
    assert second.configs["h80-Kf2.2"] == first.configs["h80-Kf2.2"] and "h80-Kf2.2" in second.keep
    assert sum(c.get("tau_lag", 0) > 0 for c in second.configs.values()) >= 8
    assert set(second.heldout_also) <= set(second.configs)


def test_the_third_round_is_the_rigid_law_on_the_same_family():
    first, third = frontier.FRONTIER_PLAN, frontier.RIGID_PLAN
    assert frontier.PLANS["rigid"] is third
    assert third.members() == first.members() and third.heldout_references == first.heldout_references
    assert third.heldout_plants == first.heldout_plants and third.heldout_noise_seeds == first.heldout_noise_seeds
    assert third.configs["h80-Kf2.2"] == first.configs["h80-Kf2.2"]
    # rigid-tuned is the first round's winner at gamma = 0; the others add only the normalisation
    assert third.configs["rigid"] == {**first.configs["h80-Kf2.2"], "gamma": 0.0}
    for name, settings in third.configs.items():
        if name.startswith("rigid-lag"):
            assert settings == {**third.configs["rigid"], "tau_lag": float(name[len("rigid-lag"):])}
    assert set(third.heldout_also) <= set(third.configs)


def test_a_held_out_rigid_twin_only_for_a_law_with_the_corrective_torque():
    plan = frontier.RIGID_PLAN
    assert plan.rigid_of(["rigid-lag50", "h80-Kf2.2"]) == {}
    assert plan.rigid_of(["h80-Kf2.2"]) == {"h80-Kf2.2-rigid": plan.configs["rigid"]}
    names = {c.config for c in plan.heldout_cases(["rigid-lag50", "h80-Kf2.2"])}
    assert names == {"pd", "rigid-lag50", "h80-Kf2.2"}


def test_the_command_line_offers_every_plan():
    import argparse

    from cosim.tools.cli import _parser

    commands = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    plan = next(a for a in commands["longrun"]._actions if a.dest == "plan")
    assert plan.choices == ("longrun", *frontier.PLANS)
    assert all(f"{name}:" in plan.help for name in plan.choices)


def test_a_member_where_pd_diverged_counts_for_boundedness_only():
    """The soft arm first: PD diverges there, so the configuration has no ratio on it; its worst
    ratios are those of the other members, in whatever order the members come."""
    soft, nominal = ("r", "soft", 0), ("r", "nominal", 0)
    rows = [_row("pd", soft, 0.0, status="diverged"), _row("a", soft, 0.05), _row("pd", nominal, 0.04),
            _row("a", nominal, 0.02, tau=44.0)]
    (ranked,) = longrun.rank(rows, effort_bound=1.3)
    assert ranked["admissible"] and ranked["worst_error_ratio"] == pytest.approx(0.5)
    assert ranked["worst_effort_ratio"] == pytest.approx(1.1)
    (row,) = frontier.frontier(rows)
    assert row["bounded"] and row["worst_error_ratio"] == pytest.approx(0.5)
