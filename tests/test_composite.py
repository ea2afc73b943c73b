"""Tests of the composite NN controller (eqs. (11)-(59)) and the in-process loop."""
from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from controller_fmu.composite import (CompositeNNController, CompositeParams, fast_damping, nn_input_x,
                                      nn_input_y, phi_rate, tau0_law, tau1_law, total_torque,
                                      tracking_errors, xi_norm)
from controller_fmu.params import ControllerUsageError, ParameterError, StateError
from controller_fmu.nn import HiddenLayer, draw_first_layers, emod_gains, sigmoid
from controller_fmu.reference import SineReference
from cosim.engine.loop import run_inprocess

H = 1e-3


# ------------------------------------------------------------------ hand computations
def hand_sigma(V, x):
    """sigma(V^T x) with explicit loops and math.exp; V as nested lists (m, s)."""
    out = []
    for j in range(len(V[0])):
        a = 0.0
        for i in range(len(x)):
            a += V[i][j] * x[i]
        # the two algebraically equal forms, each used where exp cannot overflow
        out.append(1.0 / (1.0 + math.exp(-a)) if a >= 0.0 else math.exp(a) / (1.0 + math.exp(a)))
    return out


def hand_WT_sigma(W, sigma):
    """W^T sigma with loops; W nested (s, n)."""
    return [sum(W[j][i] * sigma[j] for j in range(len(sigma))) for i in range(len(W[0]))]


def frobenius(W):
    return math.sqrt(sum(v * v for row in W for v in row))


def set_weights(ctrl, W0, W1, phi):
    state = ctrl.get_state()
    state["W0"], state["W1"], state["phi"] = W0, W1, phi
    ctrl.set_state(state)


def random_weights(seed, s, n, scale):
    rng = random.Random(seed)
    return [[scale * (2 * rng.random() - 1) for _ in range(n)] for _ in range(s)]


INPUTS = dict(q=(0.3, -0.7), dq=(0.4, -0.2), qf=(0.31, -0.68), dqf=(0.5, -0.1))


# ------------------------------------------------------------------------- reference
def test_reference_values_and_derivatives():
    ref = SineReference()
    assert ref.A == (2.0, 3.0) and ref.omega == pytest.approx(0.1 * math.pi)
    t, w = 3.7, 0.1 * math.pi
    qd, dqd, ddqd = ref.evaluate(t)
    assert qd == pytest.approx((2 * math.sin(w * t), 3 * math.sin(w * t)), rel=1e-15)
    d = 1e-5
    for k in range(2):
        fd1 = (ref.evaluate(t + d)[0][k] - ref.evaluate(t - d)[0][k]) / (2 * d)
        fd2 = (ref.evaluate(t + d)[1][k] - ref.evaluate(t - d)[1][k]) / (2 * d)
        fd3 = (ref.evaluate(t + d)[2][k] - ref.evaluate(t - d)[2][k]) / (2 * d)
        assert dqd[k] == pytest.approx(fd1, rel=1e-8)
        assert ddqd[k] == pytest.approx(fd2, rel=1e-8)
        assert ref.jerk(t)[k] == pytest.approx(fd3, rel=1e-7)
    assert ref.evaluate(0.0)[0] == (0.0, 0.0)


# ------------------------------------------------------------------------- parameters
def test_default_gains_are_the_specification():
    p = CompositeParams()
    assert p.Lambda == (20.0, 20.0) and p.Kv == (50.0, 50.0) and p.Ku == (5.0, 5.0)
    assert p.Kf == (3.0, 3.0) and p.Gamma0 == 10.0 and p.Gamma1 == 20.0 and p.k == 0.1
    assert p.gamma == 0.1 and p.K_nom == (100.0, 100.0) and p.hidden0 == p.hidden1 == 10
    assert p.A == (2.0, 3.0) and p.omega == 0.1 * math.pi and p.reference == "internal"
    assert p.validate() is p


@pytest.mark.parametrize("change, needle", [
    ({"hidden0": 0}, "hidden0 = 0"),
    ({"hidden1": 2.5}, "hidden1 = 2.5"),
    ({"Kv": (50.0, -1.0)}, "Kv[2] = -1.0"),
    ({"gamma": float("nan")}, "gamma = nan"),
    ({"Gamma1": -20.0}, "Gamma1 = -20.0"),
    ({"k": float("inf")}, "k = inf"),
    ({"Lambda": (20.0, 0.0)}, "Lambda[2] = 0.0"),
    ({"K_nom": (100.0,)}, "K_nom = (100.0,)"),
    ({"seed": -3}, "seed = -3"),
    ({"v_scale": 0.0}, "v_scale = 0.0"),
    ({"reference": "outside"}, "reference = 'outside'"),
])
def test_validate_names_the_offending_value(change, needle):
    with pytest.raises(ParameterError) as info:
        CompositeNNController(CompositeParams().replace(**change))
    assert isinstance(info.value, ValueError)
    assert needle in str(info.value)


def test_presets():
    assert CompositeParams.preset("composite") == CompositeParams()
    assert CompositeParams.preset("rigid").gamma == 0.0
    pd = CompositeParams.preset("pd")
    assert (pd.gamma, pd.Gamma0, pd.Gamma1) == (0.0, 0.0, 20.0)
    assert CompositeParams.preset("lambda-literal").Lambda == (20.0, 1.0)
    assert CompositeParams.preset("rigid", seed=7).seed == 7
    with pytest.raises(ParameterError):
        CompositeParams.preset("stiff")
    with pytest.raises(ParameterError):
        CompositeParams().replace(no_such_gain=1.0)


# ------------------------------------------------------------------------- network
def test_first_layers_shapes_range_and_documented_draw():
    ctrl = CompositeNNController()
    assert ctrl.V0.shape == (11, 10)          # x of (33): 5n + 1
    assert ctrl.V1.shape == (27, 10)          # y of (47): 3n + s1 n + 1
    assert np.all(np.abs(ctrl.V0) <= 1.0) and np.all(np.abs(ctrl.V1) <= 1.0)
    rng = random.Random(0)
    expected = [2.0 * rng.random() - 1.0 for _ in range(11 * 10 + 27 * 10)]
    assert ctrl.V0.ravel().tolist() == expected[:110]
    assert ctrl.V1.ravel().tolist() == expected[110:]
    again = CompositeNNController()
    other = CompositeNNController(CompositeParams(seed=1))
    assert np.array_equal(ctrl.V0, again.V0) and np.array_equal(ctrl.V1, again.V1)
    assert not np.array_equal(ctrl.V0, other.V0) and not np.array_equal(ctrl.V1, other.V1)
    small = CompositeNNController(CompositeParams(hidden0=3, hidden1=4, v_scale=0.25))
    assert small.V0.shape == (11, 3) and small.V1.shape == (3 * 2 + 8 + 1, 4)
    assert np.all(np.abs(small.V1) <= 0.25)


def test_hidden_layer_is_the_logistic_sigmoid():
    V = draw_first_layers(5, [(4, 3)])[0]
    x = np.array([0.5, -2.0, 3.0, 1.0])
    layer = HiddenLayer(V)
    assert layer.activate(x).tolist() == pytest.approx(hand_sigma(V.tolist(), x.tolist()), abs=1e-15)
    assert sigmoid(0.0) == 0.5 and sigmoid(-800.0) == 0.0 and sigmoid(800.0) == 1.0
    assert sigmoid(1.3) == pytest.approx(1 / (1 + math.exp(-1.3)), rel=1e-15)


def test_errors_11_12_by_hand():
    e, r = tracking_errors((1.0, 2.0), (0.5, -0.5), (0.75, 2.5), (0.25, 0.0), (20.0, 3.0))
    assert e == (0.25, -0.5)
    assert r == (0.25 + 20.0 * 0.25, -0.5 + 3.0 * -0.5)


def test_network_inputs_33_47():
    x = nn_input_x((1.0, 2.0), (3.0, 4.0), (5.0, 0.0), (7.0, 8.0))
    assert x == (1.0, 2.0, 3.0, 4.0, 5.0, 0.0, 7.0, 8.0, 1.0, 0.0, 1.0)   # sgn(0) = 0
    assert nn_input_x((0, 0), (0, 0), (-2.0, 3.0), (0, 0))[8:10] == (-1.0, 1.0)
    W1 = np.arange(6.0).reshape(3, 2)        # (s1, n)
    y = nn_input_y((10.0, 11.0), (12.0, 13.0), (14.0, 15.0), W1)
    # vec stacks the columns of W1: [W1[:, 0]; W1[:, 1]]
    assert y == (10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 0.0, 2.0, 4.0, 1.0, 3.0, 5.0, 1.0)


def test_control_laws_35_48_50_55_by_hand():
    assert tau0_law((1.0, -2.0), (50.0, 40.0), (0.5, 0.25)) == (26.0, 8.0)
    assert tau1_law((1.0, -2.0), (5.0, 4.0), (2.0, 0.5)) == (11.0, 0.0)
    assert phi_rate((26.0, 8.0), (100.0, 100.0), (0.25, -0.5)) == (1.0, 58.0)
    assert fast_damping((3.0, 2.0), (0.5, -1.0)) == (-1.5, 2.0)
    assert total_torque((26.0, 8.0), (11.0, 0.0), 0.5, (-1.5, 2.0)) == (30.0, 10.0)
    assert total_torque((26.0, 8.0), (math.nan, 0.0), 0.0, (-1.5, 2.0)) == (24.5, 10.0)
    assert xi_norm((3.0, 0.0), (0.0, 4.0), 0.1) == 5.0
    assert xi_norm((3.0, 0.0), (0.0, 4.0), 0.0) == 3.0


def test_output_matches_hand_computation():
    ctrl = CompositeNNController()
    W0 = random_weights(1, 10, 2, 3.0)
    W1 = random_weights(2, 10, 2, 2.0)
    phi = [0.7, -1.3]
    set_weights(ctrl, W0, W1, phi)
    t = 2.3
    tau = ctrl.output(t, **INPUTS)
    p = ctrl.params
    q, dq, dqf = INPUTS["q"], INPUTS["dq"], INPUTS["dqf"]
    w = 0.1 * math.pi
    qd = [2 * math.sin(w * t), 3 * math.sin(w * t)]
    dqd = [2 * w * math.cos(w * t), 3 * w * math.cos(w * t)]
    ddqd = [-2 * w * w * math.sin(w * t), -3 * w * w * math.sin(w * t)]
    e = [qd[i] - q[i] for i in range(2)]
    r = [dqd[i] - dq[i] + 20.0 * e[i] for i in range(2)]
    x = ddqd + dqd + list(dq) + list(q) + [1.0, -1.0] + [1.0]
    F0 = hand_WT_sigma(W0, hand_sigma(ctrl.V0.tolist(), x))
    tau0 = [F0[i] + 50.0 * r[i] for i in range(2)]
    y = tau0 + list(q) + list(dq) + [W1[j][0] for j in range(10)] + [W1[j][1] for j in range(10)] + [1.0]
    F1 = hand_WT_sigma(W1, hand_sigma(ctrl.V1.tolist(), y))
    tau1 = [F1[i] + 5.0 * phi[i] for i in range(2)]
    tauf = [-3.0 * (dqf[i] - dq[i]) for i in range(2)]
    expected = [tau0[i] + p.gamma * tau1[i] + tauf[i] for i in range(2)]
    assert tau == pytest.approx(expected, rel=1e-12)
    d = ctrl.diagnostics
    assert set(d) == {"e", "r", "q_d", "phi", "tau0", "tau1", "tauf", "W0_norm", "W1_norm"}
    assert d["e"] == pytest.approx(e, rel=1e-14) and d["r"] == pytest.approx(r, rel=1e-13)
    assert d["q_d"] == pytest.approx(qd, rel=1e-15)
    assert d["phi"] == tuple(phi)
    assert d["tau0"] == pytest.approx(tau0, rel=1e-12)
    assert d["tau1"] == pytest.approx(tau1, rel=1e-12)
    assert d["tauf"] == pytest.approx(tauf, rel=1e-14)
    assert d["W0_norm"] == pytest.approx(frobenius(W0), rel=1e-14)
    assert d["W1_norm"] == pytest.approx(frobenius(W1), rel=1e-14)
    assert ctrl.tau == tau


def test_one_step_of_each_update_law_against_its_closed_form():
    ctrl = CompositeNNController()
    W0 = random_weights(3, 10, 2, 3.0)
    W1 = random_weights(4, 10, 2, 2.0)
    phi = [0.7, -1.3]
    set_weights(ctrl, W0, W1, phi)
    ctrl.output(1.1, **INPUTS)
    d = ctrl.diagnostics
    st = ctrl.get_state()["sample"]
    s0, s1 = st["sigma0"], st["sigma1"]
    r, tau0 = d["r"], d["tau0"]
    z = [INPUTS["qf"][i] - INPUTS["q"][i] for i in range(2)]
    xi = math.sqrt(r[0] ** 2 + r[1] ** 2 + phi[0] ** 2 + phi[1] ** 2)
    h = 2e-3
    ctrl.advance(h)
    p = ctrl.params

    def held_solution(W, Gamma, sigma, v):
        c = p.k * Gamma * xi          # W' = Gamma sigma v^T - c W, held over h
        return [[math.exp(-c * h) * W[j][i] + (1 - math.exp(-c * h)) / c * Gamma * sigma[j] * v[i]
                 for i in range(2)] for j in range(len(W))]

    def euler(W, Gamma, sigma, v):
        return [[W[j][i] + h * (Gamma * sigma[j] * v[i] - p.k * Gamma * xi * W[j][i])
                 for i in range(2)] for j in range(len(W))]

    v1 = [phi[0] + r[0], phi[1] + r[1]]
    np.testing.assert_allclose(ctrl.W0, held_solution(W0, 10.0, s0, r), rtol=1e-13, atol=1e-13)  # (56)
    np.testing.assert_allclose(ctrl.W1, held_solution(W1, 20.0, s1, v1), rtol=1e-13, atol=1e-13)  # (57)
    # the held solution is explicit Euler to O(h^2)
    np.testing.assert_allclose(ctrl.W0, euler(W0, 10.0, s0, r), atol=(p.k * 10 * xi * h) ** 2 * 10)
    np.testing.assert_allclose(ctrl.W1, euler(W1, 20.0, s1, v1), atol=(p.k * 20 * xi * h) ** 2 * 10)
    # (50): exact for held inputs
    assert ctrl.phi == pytest.approx([phi[i] + h * (tau0[i] - 100.0 * z[i]) for i in range(2)], rel=1e-14)
    assert ctrl.time == pytest.approx(1.1 + h, rel=1e-15)


def test_emod_gains():
    assert emod_gains(0.0, 1e-3) == (1.0, 1e-3)
    decay, gain = emod_gains(2.0, 1e-3)
    assert decay == pytest.approx(math.exp(-2e-3), rel=1e-15)
    assert gain == pytest.approx((1 - math.exp(-2e-3)) / 2.0, rel=1e-12)
    decay, gain = emod_gains(1e9, 1e-3)      # explicit Euler would explode here
    assert decay == 0.0 and gain == pytest.approx(1e-9)


# ------------------------------------------------------------------------- behaviour
def drive(ctrl, steps, t0=0.0, seed=0):
    """Feed a deterministic pseudo-random input sequence; return the torques."""
    rng = random.Random(seed)
    taus = []
    for n in range(steps):
        u = [rng.uniform(-1, 1) for _ in range(8)]
        taus.append(ctrl.output(t0 + n * H, u[0:2], u[2:4], u[4:6], u[6:8]))
        ctrl.advance(H)
    return taus


def test_determinism_for_a_seed_and_difference_for_another():
    a = drive(CompositeNNController(), 300)
    b = drive(CompositeNNController(), 300)
    c = drive(CompositeNNController(CompositeParams(seed=9)), 300)
    assert a == b
    assert a[0] == c[0]            # W0 = W1 = 0: the first output does not depend on V
    assert a[-1] != c[-1]


def test_gamma_zero_is_exactly_the_rigid_law():
    """gamma = 0: tau = W0^T sigma(V0^T x) + Kv r - Kf z' with (36)'s update (||r||)."""
    ctrl = CompositeNNController(CompositeParams.preset("rigid"))
    V0 = ctrl.V0.tolist()
    W0 = [[0.0, 0.0] for _ in range(10)]
    rng = random.Random(4)
    ref = SineReference()
    for n in range(300):
        t = n * H
        q, dq, qf, dqf = ([rng.uniform(-1, 1) for _ in range(2)] for _ in range(4))
        tau = ctrl.output(t, q, dq, qf, dqf)
        qd, dqd, ddqd = ref.evaluate(t)
        e = [qd[i] - q[i] for i in range(2)]
        r = [(dqd[i] - dq[i]) + 20.0 * e[i] for i in range(2)]
        x = list(ddqd) + list(dqd) + dq + q + [math.copysign(1.0, v) for v in dq] + [1.0]
        sigma = hand_sigma(V0, x)
        F0 = hand_WT_sigma(W0, sigma)
        expected = [F0[i] + 50.0 * r[i] - 3.0 * (dqf[i] - dq[i]) for i in range(2)]
        assert tau == pytest.approx(expected, rel=1e-11, abs=1e-11)
        c = 0.1 * 10.0 * math.hypot(*r)
        decay, gain = math.exp(-c * H), (1 - math.exp(-c * H)) / c
        W0 = [[decay * W0[j][i] + gain * 10.0 * sigma[j] * r[i] for i in range(2)] for j in range(10)]
        ctrl.advance(H)
    np.testing.assert_allclose(ctrl.W0, W0, rtol=1e-10, atol=1e-12)
    assert np.all(ctrl.W1 == 0.0)              # the corrective network is off at gamma = 0


def test_gamma_and_gamma0_zero_is_exactly_pd():
    ctrl = CompositeNNController(CompositeParams.preset("pd"))
    ref = SineReference()
    rng = random.Random(8)
    for n in range(300):
        t = n * H
        q, dq, qf, dqf = ([rng.uniform(-2, 2) for _ in range(2)] for _ in range(4))
        tau = ctrl.output(t, q, dq, qf, dqf)
        qd, dqd, _ = ref.evaluate(t)
        r = [(dqd[i] - dq[i]) + 20.0 * (qd[i] - q[i]) for i in range(2)]
        assert tau == tuple(50.0 * r[i] - 3.0 * (dqf[i] - dq[i]) for i in range(2))   # bit for bit
        ctrl.advance(H)
    assert np.all(ctrl.W0 == 0.0) and np.all(ctrl.W1 == 0.0)


def test_emodification_bounds_the_weights_for_a_frozen_plant():
    """Frozen plant, large constant r: the weights stay within the e-modification ball.

    Setting the right-hand side of (56) to zero gives the equilibrium
    ``W0* = sigma0 r^T / (k |xi|)``, so ``|W0*|_F = |sigma0| |r| / (k |xi|) <= sqrt(s0) / k``
    (the W_N-free part of the radius in (41), (65)); likewise
    ``|W1*|_F <= |sigma1| |phi + r| / (k |xi|) <= sqrt(2 s1) / k``. The held
    (zero-order-hold) discretisation makes every step a convex combination of
    W and that equilibrium, so the bound holds at every sample for any |xi|,
    here up to ~1e5 as phi integrates the unanswered tau0.
    """
    k = 0.1
    for preset in ("composite", "rigid"):
        ctrl = CompositeNNController(CompositeParams.preset(preset, reference="external"))
        q, dq, qf, dqf = (0.5, -0.5), (0.0, 0.0), (0.5, -0.5), (0.0, 0.0)
        ref = ((3.0, -3.0), (0.0, 0.0), (0.0, 0.0))       # e = (2.5, -2.5), r = (50, -50)
        max_xi = 0.0
        for n in range(20000):
            ctrl.output(n * H, q, dq, qf, dqf, *ref)
            d = ctrl.diagnostics
            assert d["r"] == (50.0, -50.0)
            assert d["W0_norm"] <= math.sqrt(10) / k * (1 + 1e-12)
            assert d["W1_norm"] <= math.sqrt(2 * 10) / k * (1 + 1e-12)
            max_xi = max(max_xi, math.hypot(*d["r"], *d["phi"]))
            ctrl.advance(H)
        sample = ctrl.get_state()["sample"]
        sigma0 = np.array(sample["sigma0"])
        r = np.array(d["r"])
        xi = sample["xi"]
        W0_star = np.outer(sigma0, r) / (k * xi)
        if preset == "rigid":
            # |xi| = |r| is constant: W0 converges to the equilibrium, |W0*| = |sigma0| / k
            assert xi == pytest.approx(50 * math.sqrt(2))
            np.testing.assert_allclose(ctrl.W0, W0_star, rtol=1e-9)
            assert np.linalg.norm(ctrl.W0) == pytest.approx(np.linalg.norm(sigma0) / k, rel=1e-9)
        else:
            assert max_xi > 1e4          # far beyond explicit Euler's limit 2 / (h k Gamma1) = 1000
            # quasi-static: W0 tracks the slowly moving equilibrium
            np.testing.assert_allclose(ctrl.W0, W0_star, rtol=1e-3)


def test_output_argument_rules_and_advance_semantics():
    ctrl = CompositeNNController()
    with pytest.raises(ControllerUsageError):
        ctrl.advance(H)
    with pytest.raises(TypeError):
        ctrl.output(0.0, **INPUTS, qd=(0.0, 0.0))
    ext = CompositeNNController(CompositeParams(reference="external"))
    with pytest.raises(ControllerUsageError):
        ext.output(0.0, **INPUTS)
    # an explicit reference equal to the internal one gives the same torque
    t = 0.7
    internal = ctrl.output(t, **INPUTS)
    assert ext.output(t, **INPUTS, **dict(zip(("qd", "dqd", "ddqd"), SineReference().evaluate(t)))) == internal
    with pytest.raises(ValueError):
        ctrl.advance(-1.0)
    # two advances in a row: the second recomputes the output at t + h from the held inputs
    a, b = CompositeNNController(), CompositeNNController()
    for c in (a, b):
        c.output(0.0, **INPUTS)
        c.advance(H)
    a.advance(H)
    b.output(H, **INPUTS)
    b.advance(H)
    assert a.to_bytes() == b.to_bytes()


def test_state_round_trip_is_bit_exact():
    ctrl = CompositeNNController(CompositeParams(seed=3))
    drive(ctrl, 200, seed=1)
    ctrl.output(0.2, **INPUTS)                 # save between output() and advance()
    saved, blob = ctrl.get_state(), ctrl.to_bytes()
    json.dumps(saved)                          # plain data
    ctrl.advance(H)
    first = drive(ctrl, 200, t0=0.2 + H, seed=2)
    end_first = ctrl.to_bytes()
    for restored in (ctrl, CompositeNNController(), CompositeNNController(CompositeParams(hidden0=3))):
        if restored is ctrl:
            restored.set_state(saved)
        else:
            restored.from_bytes(blob)
        assert restored.to_bytes() == blob
        restored.advance(H)
        assert drive(restored, 200, t0=0.2 + H, seed=2) == first
        assert restored.to_bytes() == end_first
    assert ctrl.params.seed == 3 and ctrl.W0.shape == (10, 2)
    ctrl.reset()                               # back to zero weights, as constructed
    assert ctrl.to_bytes() == CompositeNNController(CompositeParams(seed=3)).to_bytes()


def test_set_state_rejects_malformed_states():
    ctrl = CompositeNNController()
    state = ctrl.get_state()
    bad = dict(state, W0=[[0.0, 0.0]])
    with pytest.raises(StateError):
        ctrl.set_state(bad)
    with pytest.raises(StateError):
        ctrl.set_state(dict(state, format="something else"))
    with pytest.raises(StateError):
        ctrl.from_bytes(b"not json")
    with pytest.raises(ValueError):            # invalid parameters inside the state
        ctrl.set_state(dict(state, params=dict(state["params"], hidden0=0)))
    assert ctrl.to_bytes() == CompositeNNController().to_bytes()   # unchanged by the failures


# ------------------------------------------------------------------------- the loop
class RecordingPlant:
    """Plant double: a unit mass per joint, and a log of the calls it receives."""

    def __init__(self, log, blow_up_at=None):
        self.log, self.blow_up_at = log, blow_up_at
        self.q, self.dq, self.qf, self.dqf = (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)

    def step(self, t, h, tau, tau_load=(0.0, 0.0)):
        self.log.append(("plant.step", t, h, tuple(tau), tuple(tau_load)))
        self.dq = tuple(v + h * a for v, a in zip(self.dq, tau))
        self.q = tuple(v + h * w for v, w in zip(self.q, self.dq))
        if self.blow_up_at is not None and t >= self.blow_up_at:
            self.q = (self.q[0], 1e3)


class RecordingController:
    def __init__(self, log):
        self.log = log
        self.diagnostics = {}

    def output(self, t, q, dq, qf, dqf):
        self.log.append(("ctrl.output", t, tuple(q)))
        self.diagnostics = {"e": (-q[0], -q[1]), "theta_norm": t}
        return (1.0, 2.0)

    def advance(self, h):
        self.log.append(("ctrl.advance", h))


def test_loop_is_sampled_data_in_the_documented_order():
    log = []
    rec = run_inprocess(RecordingPlant(log), RecordingController(log), 0.5, 0.1, t0=0.2,
                        tau_load=lambda t: (t, 0.0))
    assert rec.divergence is None and not rec.diverged
    assert rec.dtype.names == ("time", "plant.q[1]", "plant.q[2]", "plant.dq[1]", "plant.dq[2]",
                               "plant.qf[1]", "plant.qf[2]", "plant.dqf[1]", "plant.dqf[2]",
                               "ctrl.tau[1]", "ctrl.tau[2]", "ctrl.e[1]", "ctrl.e[2]",
                               "ctrl.theta_norm")
    assert rec["time"].tolist() == [0.2 + n * 0.1 for n in range(4)]
    kinds = [entry[0] for entry in log]
    assert kinds == ["ctrl.output", "plant.step", "ctrl.advance"] * 3 + ["ctrl.output"]
    steps = [entry for entry in log if entry[0] == "plant.step"]
    assert [s[1] for s in steps] == [0.2, 0.2 + 0.1, 0.2 + 2 * 0.1]
    assert steps[1][3:] == ((1.0, 2.0), (0.2 + 0.1, 0.0))
    # the controller sees the plant output at t_n, i.e. before the step from t_n
    outputs = [entry for entry in log if entry[0] == "ctrl.output"]
    assert outputs[0][2] == (0.0, 0.0) and outputs[1][2] == pytest.approx((0.1 * 0.1 * 1.0, 0.1 * 0.1 * 2.0))
    assert rec["ctrl.e[1]"][1] == -rec["plant.q[1]"][1]
    kept = run_inprocess(RecordingPlant([]), RecordingController([]), 0.3, 0.1, record=["ctrl.tau[2]"])
    assert kept.dtype.names == ("time", "ctrl.tau[2]") and len(kept) == 4
    with pytest.raises(KeyError):
        run_inprocess(RecordingPlant([]), RecordingController([]), 0.3, 0.1, record=["nope"])
    with pytest.raises(ValueError):
        run_inprocess(RecordingPlant([]), RecordingController([]), 0.35, 0.1)


def test_loop_stops_and_reports_divergence():
    log = []
    rec = run_inprocess(RecordingPlant(log, blow_up_at=0.25), RecordingController(log), 1.0, 0.1,
                        q_bound=50.0)
    assert rec.diverged
    div = rec.divergence
    assert div.signal == "plant.q[2]" and div.value == 1e3
    # the step from t_3 = 0.3 (>= 0.25) throws q2 out; the sample at t_4 shows it
    assert div.time == pytest.approx(0.4) and div.index == 4
    assert rec["time"][-1] == div.time and len(rec) == 5
    assert rec[1:].divergence is div           # survives slicing


# ------------------------------------------------------------------ closed loop, real plant
@pytest.fixture(scope="module")
def nominal_runs():
    from plant_fmu.dynamics import ArmParameters
    from plant_fmu.model import FlexibleJointArm

    runs = {}
    for name in ("composite", "pd"):
        arm = FlexibleJointArm(ArmParameters(), internal_step=1e-4)
        ctrl = CompositeNNController(CompositeParams.preset(name))
        runs[name] = run_inprocess(arm, ctrl, 40.0, H)
    return runs


def test_nominal_closed_loop_tracks_and_composite_beats_pd(nominal_runs):
    rms = {}
    for name, rec in nominal_runs.items():
        assert not rec.diverged, rec.divergence
        assert len(rec) == 40001 and rec["time"][-1] == pytest.approx(40.0)
        late = rec["time"] >= 5.0
        for j in (1, 2):
            e = rec[f"ctrl.e[{j}]"]
            assert np.max(np.abs(e)) < 0.2                 # bounded from the start
            assert np.max(np.abs(e[late])) < 0.1           # against amplitudes of 2 and 3 rad
            rms[name, j] = float(np.sqrt(np.mean(e[late] ** 2)))
        # the e-modification ball holds along the whole trajectory
        assert np.max(rec["ctrl.W0_norm"]) <= math.sqrt(10) / 0.1
        assert np.max(rec["ctrl.W1_norm"]) <= math.sqrt(20) / 0.1
    for j in (1, 2):
        assert rms["composite", j] < rms["pd", j], rms


@pytest.mark.parametrize("sampled", [True, False])
def test_rollback_undoes_an_advance_exactly(sampled):
    # sampled: output() at the current time first (as the FMU does), so
    # advance() only moves the weights; else advance() samples by itself
    ctrl = CompositeNNController()
    for k in range(30):
        ctrl.output(k * 1e-3, (0.1, -0.2), (0.3, 0.0), (0.1, -0.1), (0.2, 0.1))
        ctrl.advance(1e-3)
    if sampled:
        ctrl.output(ctrl.time, (0.2, -0.1), (0.1, 0.1), (0.2, -0.2), (0.0, 0.3))
    before = ctrl.to_bytes()
    mark = ctrl.checkpoint()
    ctrl.advance(1e-3)
    assert ctrl.to_bytes() != before
    ctrl.rollback(mark)
    assert ctrl.to_bytes() == before
