"""Tests of the adaptive integral manifold (AIM) baseline: the law and its FMU.

FMU-loading bodies run in a fresh interpreter (``in_child``), for the reason
given in ``test_controller_fmu.py``: one process can load the project's FMUs
only twice.
"""
from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest

try:
    from childproc import run_body
    from fmihelpers import (assert_fmi_error, rows_after_restore, check_nan_input_is_rejected_and_harmless,
                            check_serialized_state_moves_between_instances, slaves)
except ImportError:  # collected as a package
    from tests.childproc import run_body
    from tests.fmihelpers import (assert_fmi_error, rows_after_restore, check_nan_input_is_rejected_and_harmless,
                                  check_serialized_state_moves_between_instances, slaves)

from controller_fmu import aim
from controller_fmu.aim import (NOMINAL_THETA, AdaptiveManifoldController, AdaptiveManifoldParams,
                                arm_theta, filtered_difference, project, regressor, times,
                                transpose_times)
from controller_fmu.params import ControllerUsageError, ParameterError, StateError
from controller_fmu.reference import SineReference
from cosim.engine.loop import run_inprocess
from plant_fmu.dynamics import ArmParameters, coriolis, gravity, inertia_constants, mass_matrix
from plant_fmu.model import FlexibleJointArm

H = 1e-3
JOINTS = (1, 2)
MEASURED = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in JOINTS]
REFERENCE = [f"{v}[{i}]" for v in ("qd", "dqd", "ddqd") for i in JOINTS]
INPUTS = dict(q=(0.3, -0.7), dq=(0.4, -0.2), qf=(0.31, -0.68), dqf=(0.5, -0.1))


def random_arm(rng):
    return ArmParameters(l=(rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5)),
                         m=(rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0)), g0=rng.uniform(0.0, 10.0),
                         J=(rng.uniform(0.001, 0.1), rng.uniform(0.001, 0.1)),
                         B=(rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)))


def rigid_model(p, fc, fv, q, dq, v, a):
    """(M + J) a + (Vm + B) v + G + fc sgn(q') + fv q' from the plant's own M, Vm, G."""
    M, V, G = mass_matrix(p, q), coriolis(p, q, dq), gravity(p, q)
    out = []
    for i in range(2):
        s = (M[i][0] * a[0] + M[i][1] * a[1] + p.J[i] * a[i] + V[i][0] * v[0] + V[i][1] * v[1]
             + p.B[i] * v[i] + G[i] + fc[i] * aim.sgn(dq[i]) + fv[i] * dq[i])
        out.append(s)
    return out


# ------------------------------------------------------------------------ regressor
def test_regressor_identity_against_the_plant_model():
    rng = random.Random(5)
    worst = 0.0
    for _ in range(2000):
        p = random_arm(rng)
        fc = (rng.uniform(0, 50), rng.uniform(0, 50))
        fv = (rng.uniform(0, 5), rng.uniform(0, 5))
        q, dq, v, a = ([rng.uniform(-4, 4), rng.uniform(-4, 4)] for _ in range(4))
        if rng.random() < 0.1:
            dq[rng.randrange(2)] = 0.0  # sgn(0) = 0 on both sides
        theta = arm_theta(p.l, p.m, p.g0, p.J, p.B, fc, fv)
        got = times(regressor(q, dq, v, a), theta)
        want = rigid_model(p, fc, fv, q, dq, v, a)
        for g, w in zip(got, want):
            worst = max(worst, abs(g - w) / max(1.0, abs(w)))
    assert worst <= 1e-12, worst


def test_arm_theta_uses_the_plants_lumped_constants():
    p = ArmParameters()
    a, b, c, d, e = inertia_constants(p)
    theta = arm_theta(p.l, p.m, p.g0, p.J, p.B)
    assert theta[:8] == pytest.approx((a + p.J[0], b, c, d, e, p.J[1], p.B[0], p.B[1]), rel=1e-15)
    # docs/model.md, section 4.1: "theta = [a + J1, b, c, d, e, J2, B1, B2, fc1, fc2, fv1, fv2]"
    assert len(theta) == 12 == len(aim.PARAMETER_NAMES) == len(aim.PARAMETER_UNITS)


def test_regressor_rows_are_the_ones_printed_in_the_reference_model():
    q, dq, v, a = (0.4, -1.1), (0.7, 0.2), (-0.3, 0.9), (1.3, -0.6)
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    row1 = [a[0], c2 * (a[0] + a[1] / 2) - 0.5 * s2 * (dq[1] * v[0] + (dq[0] + dq[1]) * v[1]), a[1],
            math.cos(q[0]), math.cos(q[0] + q[1]), 0.0, v[0], 0.0]
    row2 = [0.0, 0.5 * c2 * a[0] + 0.5 * s2 * dq[0] * v[0], a[0] + a[1], 0.0, math.cos(q[0] + q[1]),
            a[1], 0.0, v[1]]
    Y = regressor(q, dq, v, a)
    assert list(Y[0][:8]) == pytest.approx(row1, abs=1e-15)
    assert list(Y[1][:8]) == pytest.approx(row2, abs=1e-15)
    assert Y[0][8:] == (1.0, 0.0, dq[0], 0.0) and Y[1][8:] == (0.0, 1.0, 0.0, dq[1])
    r = (0.25, -0.5)
    assert transpose_times(Y, r) == pytest.approx([y1 * r[0] + y2 * r[1] for y1, y2 in zip(*Y)])


def test_true_estimates_are_the_nominal_plants_and_match_the_scenario_table():
    from controller_fmu.presets import CONTROLLERS

    p = ArmParameters()
    fc = tuple(a0 + a2 for a0, a2 in zip(p.alpha0, p.alpha2))
    assert NOMINAL_THETA == pytest.approx(arm_theta(p.l, p.m, p.g0, p.J, p.B, fc), rel=1e-15)
    model, params = CONTROLLERS["aim-true"].model, CONTROLLERS["aim-true"].parameters
    assert model == "AdaptiveManifoldController"
    assert [params[f"theta0[{k}]"] for k in range(1, 13)] == pytest.approx(NOMINAL_THETA, rel=1e-12)
    assert (CONTROLLERS["aim"].model, CONTROLLERS["aim"].parameters) == ("AdaptiveManifoldController", {})
    assert AdaptiveManifoldParams.preset("aim-true").theta0 == NOMINAL_THETA


# ----------------------------------------------------------------------- parameters
def test_default_parameters():
    p = AdaptiveManifoldParams()
    assert p.theta0 == (0.0,) * 12
    assert (p.Lambda, p.Kv, p.Kf, p.K_nom, p.gamma) == ((20.0, 20.0), (50.0, 50.0), (3.0, 3.0),
                                                        (100.0, 100.0), 0.1)
    assert p.theta_bound > math.sqrt(sum(t * t for t in NOMINAL_THETA))
    assert p.validate() is p


@pytest.mark.parametrize("change,needle", [
    ({"Lambda": (0.0, 1.0)}, "Lambda[1]"), ({"Kv": (1.0, -1.0)}, "Kv[2]"),
    ({"K_nom": (0.0, 1.0)}, "K_nom[1]"), ({"Gamma_theta": -1.0}, "Gamma_theta"),
    ({"theta_bound": 0.0}, "theta_bound"), ({"h0_filter": float("nan")}, "h0_filter"),
    ({"theta0": (1.0,) * 11}, "theta0"), ({"theta0": (200.0,) + (0.0,) * 11}, "theta_bound"),
    ({"gamma": float("inf")}, "gamma"), ({"reference": "x"}, "reference"),
])
def test_validate_names_the_offending_value(change, needle):
    with pytest.raises(ParameterError, match=re_escape(needle)):
        AdaptiveManifoldParams().replace(**change).validate()
    with pytest.raises(ValueError):
        AdaptiveManifoldController(AdaptiveManifoldParams().replace(**change))


def re_escape(text):
    import re

    return re.escape(text)


def test_params_dict_round_trip_and_unknown_fields():
    p = AdaptiveManifoldParams.preset("aim-true", Gamma_theta=0.0)
    assert AdaptiveManifoldParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    with pytest.raises(ParameterError):
        AdaptiveManifoldParams().replace(nope=1)
    with pytest.raises(ParameterError):
        AdaptiveManifoldParams.preset("nope")


# ------------------------------------------------------------------------- the law
def test_output_matches_hand_computation():
    theta0 = tuple(0.5 * k - 2.0 for k in range(12))
    p = AdaptiveManifoldParams(theta0=theta0, Kv=(40.0, 60.0), Kf=(2.0, 4.0), Lambda=(10.0, 5.0))
    ctrl = AdaptiveManifoldController(p)
    t = 1.7
    qd, dqd, ddqd = ctrl._reference.evaluate(t)
    q, dq, dqf = INPUTS["q"], INPUTS["dq"], INPUTS["dqf"]
    e = [qd[i] - q[i] for i in range(2)]
    de = [dqd[i] - dq[i] for i in range(2)]
    r = [de[i] + p.Lambda[i] * e[i] for i in range(2)]
    v = [dqd[i] + p.Lambda[i] * e[i] for i in range(2)]
    a = [ddqd[i] + p.Lambda[i] * de[i] for i in range(2)]
    Y = regressor(q, dq, v, a)
    tau0 = [sum(y * th for y, th in zip(Y[i], theta0)) + p.Kv[i] * r[i] for i in range(2)]
    tauf = [-p.Kf[i] * (dqf[i] - dq[i]) for i in range(2)]
    tau = ctrl.output(t, **INPUTS)
    d = ctrl.diagnostics
    assert d["e"] == pytest.approx(e, abs=1e-15) and d["r"] == pytest.approx(r, abs=1e-14)
    assert d["tau0"] == pytest.approx(tau0, rel=1e-13)
    assert d["tauf"] == pytest.approx(tauf, rel=1e-15)
    # the first sample has no predecessor: h0' = 0, no correction yet
    assert d["tau1"] == (0.0, 0.0)
    assert tau == pytest.approx([tau0[i] + tauf[i] for i in range(2)], rel=1e-13)
    assert d["theta"] == theta0 and d["theta_norm"] == pytest.approx(math.sqrt(sum(x * x for x in theta0)))
    # the motor angle itself is not used (only its rate)
    other = AdaptiveManifoldController(p)
    assert other.output(t, INPUTS["q"], INPUTS["dq"], (9.0, -9.0), INPUTS["dqf"]) == tau


def test_manifold_correction_is_Kf_over_K_nom_times_filtered_h0_rate():
    theta0 = NOMINAL_THETA
    p = AdaptiveManifoldParams(theta0=theta0, Gamma_theta=0.0, h0_filter=0.02, K_nom=(100.0, 50.0))
    ctrl = AdaptiveManifoldController(p)
    h0s, samples = [], []
    for k in range(4):
        t = k * H
        ctrl.output(t, (0.01 * k, -0.02 * k), (0.3, 0.1 * k), (0.0, 0.0), (0.2, 0.0))
        samples.append(ctrl.diagnostics)
        h0s.append(ctrl._sample["h0"])
        ctrl.advance(H)
    T = p.h0_filter
    dh0 = [0.0, 0.0]
    for k in range(1, 4):
        dh0 = [(T * dh0[i] + h0s[k][i] - h0s[k - 1][i]) / (T + H) for i in range(2)]
        correction = [p.Kf[i] / p.K_nom[i] * dh0[i] for i in range(2)]
        assert [p.gamma * x for x in samples[k]["tau1"]] == pytest.approx(correction, rel=1e-12)
    assert max(abs(x) for x in samples[-1]["tau1"]) > 1.0  # the ramped inputs moved h0


def test_h0_uses_the_estimated_motor_terms():
    theta0 = list(NOMINAL_THETA)
    theta0[5], theta0[6], theta0[7] = 0.2, 0.3, 0.4
    ctrl = AdaptiveManifoldController(AdaptiveManifoldParams(theta0=tuple(theta0)))
    t = 2.0
    ctrl.output(t, **INPUTS)
    s = ctrl._sample
    qd, dqd, ddqd = ctrl._reference.evaluate(t)
    a = [ddqd[i] + 20.0 * (dqd[i] - INPUTS["dq"][i]) for i in range(2)]
    want = [s["tau0"][i] - 0.2 * a[i] - (0.3, 0.4)[i] * INPUTS["dq"][i] for i in range(2)]
    assert s["h0"] == pytest.approx(want, rel=1e-14)


def test_filtered_difference():
    # T = 0: the raw backward difference; a ramp's slope is found exactly
    assert filtered_difference((3.0, 1.0), (1.0, 2.0), (9.0, 9.0), 0.5, 0.0) == (4.0, -2.0)
    # a ramp of slope s through the filter converges to s
    T, dt, s, d, x0 = 0.01, 1e-3, 7.0, (0.0,), (0.0,)
    for k in range(1, 200):
        x = (s * k * dt,)
        d = filtered_difference(x, x0, d, dt, T)
        x0 = x
    assert d[0] == pytest.approx(s, rel=1e-8)
    # a zero step carries no slope information
    assert filtered_difference((5.0,), (1.0,), (2.5,), 0.0, 0.0) == (2.5,)


def test_gamma_zero_drops_the_correction():
    runs = {}
    for gamma in (0.0, 0.1, 0.5):
        ctrl = AdaptiveManifoldController(AdaptiveManifoldParams(theta0=NOMINAL_THETA, gamma=gamma))
        rows = []
        for k in range(5):
            rows.append((ctrl.output(k * H, (0.01 * k, 0.0), (0.2 * k, 0.1), (0.0, 0.0), (0.0, 0.0)),
                         ctrl.diagnostics["tau1"], ctrl.diagnostics["tau0"]))
            ctrl.advance(H)
        runs[gamma] = rows
    for tau, tau1, tau0 in runs[0.0]:
        assert tau1 == (0.0, 0.0)
    # the applied correction gamma tau1 does not depend on gamma > 0
    for (t_a, c_a, _), (t_b, c_b, _) in zip(runs[0.1], runs[0.5]):
        assert t_a == pytest.approx(t_b, rel=1e-12, abs=1e-12)
        assert [0.1 * x for x in c_a] == pytest.approx([0.5 * x for x in c_b], rel=1e-12, abs=1e-12)
    assert any(abs(x) > 1.0 for _, c, _ in runs[0.1] for x in c)


def test_update_direction_is_Y_transpose_r_built_here():
    """grad = Y(q, q', v, a)^T r with e, r, v, a computed here from the reference and the inputs,
    and Y^T r as the derivative of r . (Y theta) in every direction of theta (the law is linear)."""
    t = 0.3
    ctrl = AdaptiveManifoldController(AdaptiveManifoldParams())
    ctrl.output(t, **INPUTS)
    qd, dqd, ddqd = SineReference().evaluate(t)
    lam = ctrl.params.Lambda
    q, dq = INPUTS["q"], INPUTS["dq"]
    e = [qd[i] - q[i] for i in range(2)]
    de = [dqd[i] - dq[i] for i in range(2)]
    r = [de[i] + lam[i] * e[i] for i in range(2)]
    v = [dqd[i] + lam[i] * e[i] for i in range(2)]
    a = [ddqd[i] + lam[i] * de[i] for i in range(2)]
    Y = regressor(q, dq, v, a)
    expected = [sum(Y[i][k] * r[i] for i in range(2)) for k in range(12)]
    assert ctrl._sample["grad"] == pytest.approx(expected, rel=1e-14, abs=1e-14)
    theta = [0.3 * k - 1.0 for k in range(12)]
    base = sum(ri * y for ri, y in zip(r, times(Y, theta)))
    for k in range(12):
        bumped = list(theta)
        bumped[k] += 1.0
        slope = sum(ri * y for ri, y in zip(r, times(Y, bumped))) - base
        assert slope == pytest.approx(expected[k], rel=1e-12, abs=1e-12)


def test_one_update_step_and_projection():
    p = AdaptiveManifoldParams(Gamma_theta=2.0)
    ctrl = AdaptiveManifoldController(p)
    ctrl.output(0.3, **INPUTS)
    grad = ctrl._sample["grad"]
    ctrl.advance(H)
    assert ctrl.theta == pytest.approx([2.0 * H * g for g in grad], rel=1e-15)
    # projection: radial onto the ball, identity inside it
    assert project((3.0, 4.0), 10.0) == (3.0, 4.0)
    assert project((3.0, 4.0), 1.0) == pytest.approx((0.6, 0.8), rel=1e-15)


def test_projection_bounds_the_estimates_for_a_frozen_plant():
    # the arm never moves: r grows with the reference, and so would an unbounded estimate
    p = AdaptiveManifoldParams(Gamma_theta=1000.0, theta_bound=50.0)
    ctrl = AdaptiveManifoldController(p)
    norms = []
    for k in range(5000):
        ctrl.output(k * H, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
        norms.append(ctrl.diagnostics["theta_norm"])
        ctrl.advance(H)
    assert max(norms) <= 50.0 * (1 + 1e-15)
    assert max(norms) > 49.0  # the bound was reached, so it is what held them


def test_output_argument_rules_and_advance_semantics():
    ctrl = AdaptiveManifoldController()
    with pytest.raises(ControllerUsageError):
        ctrl.advance(H)
    with pytest.raises(TypeError):
        ctrl.output(0.0, **INPUTS, qd=(0.0, 0.0))
    ctrl.output(0.0, **INPUTS)
    with pytest.raises(ValueError):
        ctrl.advance(-1.0)
    ext = AdaptiveManifoldController(AdaptiveManifoldParams(reference="external"))
    with pytest.raises(ControllerUsageError):
        ext.output(0.0, **INPUTS)
    # an external reference equal to the internal one gives the same torque
    internal = AdaptiveManifoldController()
    t = 3.3
    ref = internal._reference.evaluate(t)
    assert ext.output(t, **INPUTS, qd=ref[0], dqd=ref[1], ddqd=ref[2]) == internal.output(t, **INPUTS)
    # two advances in a row recompute the sample from the held inputs
    a, b = AdaptiveManifoldController(), AdaptiveManifoldController()
    a.output(0.0, **INPUTS)
    a.advance(H)
    a.advance(H)
    b.output(0.0, **INPUTS)
    b.advance(H)
    b.output(H, **INPUTS)
    b.advance(H)
    assert a.theta == b.theta and a.time == b.time == 2 * H


def drive(ctrl, steps, t0=0.0, seed=0):
    rng = random.Random(seed)
    out = []
    for k in range(steps):
        q = (rng.uniform(-1, 1), rng.uniform(-1, 1))
        dq = (rng.uniform(-1, 1), rng.uniform(-1, 1))
        out.append(ctrl.output(t0 + k * H, q, dq, q, (rng.uniform(-1, 1), rng.uniform(-1, 1))))
        out.append(ctrl.diagnostics["tau1"])
        ctrl.advance(H)
    return out


def test_state_round_trip_is_bit_exact():
    ctrl = AdaptiveManifoldController(AdaptiveManifoldParams(Gamma_theta=5.0))
    drive(ctrl, 30)
    blob = ctrl.to_bytes()
    first = drive(ctrl, 30, 30 * H, seed=1)
    other = AdaptiveManifoldController().from_bytes(blob)
    assert drive(other, 30, 30 * H, seed=1) == first
    assert other.to_bytes() == ctrl.to_bytes()


def test_set_state_rejects_malformed_states():
    ctrl = AdaptiveManifoldController()
    drive(ctrl, 3)
    good = ctrl.get_state()
    for bad in ({**good, "format": "x"}, {**good, "theta": [0.0] * 11}, {**good, "dh0_last": [1.0]},
                {k: v for k, v in good.items() if k != "sample"}, {**good, "params": {"Kv": [-1, 1]}}):
        with pytest.raises(StateError):
            ctrl.set_state(bad)
    with pytest.raises(StateError):
        ctrl.from_bytes(b"\xff")
    assert ctrl.get_state() == good  # a rejected state leaves the controller as it was


# ------------------------------------------------------------------ closed loop
def test_true_parameters_no_adaptation_stiff_joints_track_the_rigid_part():
    """With the true parameters, Gamma_theta = 0 and K = 1e4 the plant is nearly the rigid
    model the law inverts: what is left is the Stribeck friction the regressor cannot
    represent, and the error is far below the PD's (about 0.04 rad RMS, test_composite)."""
    K = 1.0e4
    arm = FlexibleJointArm(ArmParameters(K=(K, K)), internal_step=5e-5)
    ctrl = AdaptiveManifoldController(AdaptiveManifoldParams(theta0=NOMINAL_THETA, Gamma_theta=0.0,
                                                             K_nom=(K, K)))
    rec = run_inprocess(arm, ctrl, 10.0, H)
    assert not rec.diverged, rec.divergence
    late = rec["time"] >= 2.0
    for j in JOINTS:
        e = rec[f"ctrl.e[{j}]"][late]
        assert math.sqrt(float(np.mean(e ** 2))) < 0.01
        assert float(np.max(np.abs(e))) < 0.05
    assert rec["ctrl.theta_norm"][-1] == pytest.approx(math.sqrt(sum(t * t for t in NOMINAL_THETA)))


def test_estimates_stay_bounded_over_40_s_on_the_nominal_loop():
    ctrl = AdaptiveManifoldController()
    rec = run_inprocess(FlexibleJointArm(ArmParameters()), ctrl, 40.0, H)
    assert not rec.diverged, rec.divergence
    assert len(rec) == 40001
    norms = rec["ctrl.theta_norm"]
    assert np.all(np.isfinite(norms)) and np.max(norms) <= ctrl.params.theta_bound
    # bounded by the loop itself, not only by the projection ball
    assert np.max(norms) < 0.5 * ctrl.params.theta_bound
    late = rec["time"] >= 5.0
    for j in JOINTS:
        assert np.max(np.abs(rec[f"ctrl.e[{j}]"][late])) < 0.2


# ------------------------------------------------------------------ the FMU
def in_child(body: str, *args, cwd=None, timeout=300):
    """Run ``body(*args)`` of this module in a new interpreter; its assertion errors fail the test."""
    return run_body(__file__, body, *args, cwd=cwd, timeout=timeout)


OUTPUTS = ["tau[1]", "tau[2]", "e[1]", "r[2]", "tau0[1]", "tau1[1]", "tau1[2]", "tauf[2]", "theta_norm",
           "theta[6]"]


def fmu_drive(slave, t):
    values = [0.3 * math.sin(2.0 * t + k) + 0.05 * k for k in range(len(MEASURED))]
    slave.setReal([slave.vr[n] for n in MEASURED], values)


def fmu_run(slave, t0, n):
    rows, t = [], t0
    for _ in range(n):
        fmu_drive(slave, t)
        rows.append(slave.getReal([slave.vr[o] for o in OUTPUTS]))
        slave.doStep(currentCommunicationPoint=t, communicationStepSize=H)
        t += H
    return rows, t


def _body_save_restore(fmu):
    with slaves(fmu, "ctrl", parameters={"Gamma_theta": 5.0}) as (slave,):
        first, second = rows_after_restore(slave, fmu_run, 50, 30)
    assert first == second
    assert all(row[OUTPUTS.index("theta_norm")] > 0 for row in first)
    assert any(row[OUTPUTS.index("tau1[1]")] != 0 for row in first)


def _body_serialize(fmu):
    check_serialized_state_moves_between_instances(fmu, fmu_run)


def _body_nan_input(fmu):
    check_nan_input_is_rejected_and_harmless(fmu, fmu_run, "dq[2]")


def _body_bad_parameter(fmu, name, value):
    with slaves(fmu, "ref") as (ref,):
        reference, _ = fmu_run(ref, 0.0, 10)
    with slaves(fmu, "bad", initialize=False) as (bad,):
        bad.setupExperiment(startTime=0.0)
        bad.enterInitializationMode()
        assert_fmi_error(lambda: bad.setReal([bad.vr[name]], [float(value)]))
        bad.exitInitializationMode()
        got, _ = fmu_run(bad, 0.0, 10)
    assert got == reference


def _body_estimate_outside_the_ball(fmu):
    # each value is in range alone; together they are not, which only build() can see
    with slaves(fmu, "bad", initialize=False) as (bad,):
        bad.setupExperiment(startTime=0.0)
        bad.enterInitializationMode()
        bad.setReal([bad.vr["theta_bound"]], [10.0])
        bad.setReal([bad.vr["theta0[4]"]], [30.0])
        assert_fmi_error(lambda: bad.exitInitializationMode())


def _body_matches_the_law(fmu):
    params = {"Gamma_theta": 3.0, "theta0[9]": 30.0}
    ctrl = AdaptiveManifoldController(AdaptiveManifoldParams(Gamma_theta=3.0,
                                                             theta0=(0.0,) * 8 + (30.0, 0, 0, 0)))
    with slaves(fmu, "ctrl", parameters=params) as (slave,):
        t = 0.0
        for _ in range(20):
            fmu_drive(slave, t)
            ins = slave.getReal([slave.vr[n] for n in MEASURED])
            got = slave.getReal([slave.vr["tau[1]"], slave.vr["tau[2]"]])
            want = ctrl.output(t, ins[0:2], ins[2:4], ins[4:6], ins[6:8])
            assert got == list(want)
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=H)
            ctrl.advance(H)
            t += H


def _body_ecos_cli(fmu_dir, out_dir):
    from cosim.engine.ecos import read_ecos_csv, run_ecos_cli
    from cosim.experiments.runs import write_loop_ssp

    ssp = write_loop_ssp(Path(out_dir) / "aim.ssp", "nominal", "aim", Path(fmu_dir), stop_time=0.2, step=H)
    run = run_ecos_cli(ssp, H, 0.2, Path(out_dir) / "ecos", timeout=120)
    assert run.returncode == 0, run.stderr
    rows = read_ecos_csv(run.csv_paths[0])
    assert len(rows) == 201
    assert np.all(np.isfinite(rows["plant::q[1]"])) and np.max(np.abs(rows["plant::tau[1]"])) > 1.0


@pytest.fixture(scope="module")
def aim_fmu(fmu_dir):
    return fmu_dir / "AdaptiveManifoldController.fmu"


def test_fmpy_validation_is_clean(aim_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(aim_fmu)) == []


def test_model_description_ports_units_and_dependencies(aim_fmu):
    from fmpy import read_model_description

    md = read_model_description(str(aim_fmu))
    names = {v.name: v for v in md.modelVariables}
    for n in MEASURED + REFERENCE:
        assert names[n].causality == "input"
    for key in ("tau", "e", "r", "tau0", "tau1", "tauf"):
        for i in JOINTS:
            assert names[f"{key}[{i}]"].causality == "output" and names[f"{key}[{i}]"].unit
    assert names["theta_norm"].causality == "output"
    for k in range(1, 13):
        assert names[f"theta0[{k}]"].causality == "parameter"
        assert names[f"theta0[{k}]"].unit == aim.PARAMETER_UNITS[k - 1]
    for n in ("Gamma_theta", "theta_bound", "h0_filter", "gamma", "omega", "external_reference"):
        assert names[n].causality == "parameter"
    assert names["h0_filter"].unit == "s"
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    links = {f"{v}[{i}]" for v in ("q", "dq") for i in JOINTS} | set(REFERENCE)
    for i in JOINTS:
        assert deps[f"tau[{i}]"] == links | {f"dqf[{i}]"}
        assert deps[f"tau0[{i}]"] == links == deps[f"tau1[{i}]"]
        assert deps[f"tauf[{i}]"] == {f"dq[{i}]", f"dqf[{i}]"}
        assert deps[f"e[{i}]"] == {f"q[{i}]", f"qd[{i}]"}
    assert deps["theta_norm"] == set() and all(deps[f"theta[{k}]"] == set() for k in range(1, 13))


def test_state_save_step_restore_step_is_bit_identical(aim_fmu):
    in_child("_body_save_restore", str(aim_fmu))


def test_serialized_state_restores_into_a_second_instance(aim_fmu):
    in_child("_body_serialize", str(aim_fmu))


def test_nan_input_is_an_error_and_the_instance_keeps_working(aim_fmu):
    in_child("_body_nan_input", str(aim_fmu))


@pytest.mark.parametrize("name,value", [("Kv[1]", -1.0), ("K_nom[2]", 0.0), ("theta_bound", -5.0),
                                        ("theta0[3]", "inf")])  # a string: repr(inf) is no literal
def test_bad_parameter_is_an_error_and_the_instance_keeps_working(aim_fmu, name, value):
    in_child("_body_bad_parameter", str(aim_fmu), name, value)


def test_initial_estimate_outside_the_projection_ball_is_an_error(aim_fmu):
    in_child("_body_estimate_outside_the_ball", str(aim_fmu))


def test_fmu_equals_the_law(aim_fmu):
    in_child("_body_matches_the_law", str(aim_fmu))


def test_runs_in_the_ecos_c_host(fmu_dir, tmp_path):
    import importlib.util

    if importlib.util.find_spec("ecospy") is None:
        pytest.skip("ecospy is not installed")
    in_child("_body_ecos_cli", str(fmu_dir), str(tmp_path), cwd=tmp_path)
