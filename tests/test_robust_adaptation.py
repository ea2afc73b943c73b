"""The robust adaptation laws (docs/model.md, section 3.7): projection, sigma-modification, dead-zone.

Each law's guarantee is checked under inputs chosen to break it (huge, random, adversarial in
direction), the laws switched off are checked to be the e-modification operation for operation,
and the controller's and the FMU's saved states stay bit-exact with the laws on.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller_fmu.composite import CompositeNNController, CompositeParams
from controller_fmu.nn import (PROJECTION_EPSILON, deadzone_scale, output_layer_update, project_increment,
                               robust_layer_update)
from controller_fmu.params import ParameterError

try:
    from childproc import run_body
    from fmihelpers import rows_after_restore, slaves
except ImportError:  # collected as a package
    from tests.childproc import run_body
    from tests.fmihelpers import rows_after_restore, slaves

H = 1e-3
ROBUST = dict(M0=3.0, M1=2.0, sigma_mod=0.05, r_dead=0.01)


def buffers(n, s):
    return np.zeros((n, 1)), np.zeros((n, s)), np.zeros((n, s))


# ------------------------------------------------------------------ the laws as functions
def test_deadzone_scale_is_zero_below_the_width_one_above_twice_and_linear_between():
    assert deadzone_scale(0.3, 0.0) == 1.0                      # switched off
    assert deadzone_scale(0.0, 0.1) == 0.0
    assert deadzone_scale(0.1, 0.1) == 0.0
    assert deadzone_scale(0.15, 0.1) == pytest.approx(0.5, rel=1e-12)
    assert deadzone_scale(0.2, 0.1) == pytest.approx(1.0, rel=1e-12)
    assert deadzone_scale(5.0, 0.1) == 1.0
    # Lipschitz with constant 1/width: no jump anywhere
    r = np.linspace(0.0, 0.5, 5001)
    k = np.array([deadzone_scale(v, 0.1) for v in r])
    assert np.max(np.abs(np.diff(k))) <= (r[1] - r[0]) / 0.1 + 1e-12


def test_switched_off_the_robust_update_is_the_emodification_bit_for_bit():
    rng = np.random.default_rng(0)
    n, s = 2, 7
    W_a = rng.normal(size=(n, s))
    W_b = W_a.copy()
    for _ in range(200):
        sigma, v, rate = rng.uniform(size=s), rng.normal(size=n) * 3, rng.uniform(0, 50)
        scratch, work, before = buffers(n, s)
        output_layer_update(W_a, sigma, v.tolist(), rate, 4.0, H, scratch, work)
        robust_layer_update(W_b, sigma, v.tolist(), rate, 4.0, H, scratch, work, 0.0, 1.0, before)
        assert np.array_equal(W_a, W_b)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), bound=st.floats(0.01, 1e4),
       magnitude=st.floats(1e-3, 1e8), gamma=st.floats(0.0, 1e4), h=st.floats(1e-6, 1.0))
def test_projection_keeps_the_norm_within_its_bound_for_any_input(seed, bound, magnitude, gamma, h):
    """Adversarial: huge drives, pointing outwards along W half the time, no leak, long steps."""
    rng = np.random.default_rng(seed)
    n, s = 2, 5
    W = rng.normal(size=(n, s))
    W *= 0.99 * bound / np.linalg.norm(W)
    scratch, work, before = buffers(n, s)
    for k in range(40):
        sigma = rng.uniform(size=s)
        v = rng.normal(size=n) * magnitude
        if k % 2:  # drive straight out: v sigma^T parallel to W's largest direction
            v = W @ sigma / max(np.linalg.norm(W @ sigma), 1e-300) * magnitude
        robust_layer_update(W, sigma, v.tolist(), 0.0, gamma, h, scratch, work, bound, 1.0, before)
        assert np.all(np.isfinite(W))
        assert np.linalg.norm(W) <= bound * (1.0 + 1e-12)


def test_projection_acts_only_near_the_bound_and_never_on_inward_steps():
    n, s, M = 2, 4, 10.0
    inner = M / math.sqrt(1.0 + PROJECTION_EPSILON)
    rng = np.random.default_rng(1)
    W = rng.normal(size=(n, s))
    W *= 0.5 * inner / np.linalg.norm(W)
    step = 1e-3 * rng.normal(size=(n, s))
    free = W + step
    projected = free.copy()
    project_increment(projected, W, M)
    assert np.array_equal(projected, free)                       # inside the inner ball: untouched
    # on the bound, an outward step loses exactly its radial part
    W = W * (M / np.linalg.norm(W))
    outward = 1e-3 * W / np.linalg.norm(W) + 1e-3 * rng.normal(size=(n, s))
    result = W + outward
    project_increment(result, W, M)
    radial = np.vdot(result - W, W)
    assert radial == pytest.approx(0.0, abs=1e-15) or np.linalg.norm(result) == pytest.approx(M, rel=1e-12)
    assert np.linalg.norm(result) <= M * (1 + 1e-12)
    # an inward step at the bound is kept as it is
    inward = -1e-3 * W / np.linalg.norm(W)
    result = W + inward
    project_increment(result, W, M)
    np.testing.assert_array_equal(result, W + inward)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), sigma_mod=st.floats(1e-3, 10.0), vmax=st.floats(1e-2, 1e3),
       gamma=st.floats(0.1, 100.0))
def test_sigma_modification_bounds_the_weights_by_sigma_v_over_sigma_mod(seed, sigma_mod, vmax, gamma):
    """Each held step is a convex combination of W and sigma v^T / sigma_mod, so |W| never exceeds
    max(|W(0)|, max |sigma| |v| / sigma_mod), however long or adversarial the drive."""
    rng = np.random.default_rng(seed)
    n, s = 2, 6
    W = np.zeros((n, s))
    scratch, work, before = buffers(n, s)
    bound = math.sqrt(s) * vmax / sigma_mod
    for _ in range(300):
        sigma = rng.uniform(size=s)
        v = rng.normal(size=n)
        v *= vmax / np.linalg.norm(v)                            # |v| at its largest, random direction
        robust_layer_update(W, sigma, v.tolist(), gamma * sigma_mod, gamma, 0.05, scratch, work)
        assert np.linalg.norm(W) <= bound * (1 + 1e-12)


def test_deadzone_is_a_slower_clock_of_the_same_law():
    rng = np.random.default_rng(2)
    n, s = 2, 3
    W = rng.normal(size=(n, s))
    sigma, v, rate = rng.uniform(size=s), rng.normal(size=n), 2.0
    scratch, work, before = buffers(n, s)
    half, slow = W.copy(), W.copy()
    robust_layer_update(half, sigma, v.tolist(), rate, 3.0, H, scratch, work, 0.0, 0.5, before)
    output_layer_update(slow, sigma, v.tolist(), rate, 3.0, 0.5 * H, scratch, work)
    assert np.array_equal(half, slow)
    frozen = W.copy()
    robust_layer_update(frozen, sigma, v.tolist(), rate, 3.0, H, scratch, work, 0.0, 0.0, before)
    assert np.array_equal(frozen, W)


# --------------------------------------------------------------------------- in the law
def drive(ctrl, steps, scale=1.0, seed=0, t0=0.0):
    rng = random.Random(seed)
    out = []
    for k in range(steps):
        u = [scale * rng.uniform(-1, 1) for _ in range(8)]
        out.append(ctrl.output(t0 + k * H, u[0:2], u[2:4], u[4:6], u[6:8]))
        ctrl.advance(H)
    return out


def test_the_defaults_leave_the_robust_laws_off():
    p = CompositeParams()
    assert (p.M0, p.M1, p.sigma_mod, p.r_dead) == (0.0, 0.0, 0.0, 0.0)
    a = CompositeNNController(CompositeParams(k=0.01))
    b = CompositeNNController(CompositeParams(k=0.01, M0=0.0, M1=0.0, sigma_mod=0.0, r_dead=0.0))
    assert drive(a, 300) == drive(b, 300)


@pytest.mark.parametrize("field", ["M0", "M1", "sigma_mod", "r_dead"])
def test_a_negative_setting_is_refused_by_name(field):
    with pytest.raises(ParameterError, match=f"{field} = -1"):
        CompositeParams(**{field: -1.0}).validate()


def test_projected_controller_keeps_both_norms_within_bound_under_wild_inputs():
    # no leak at all (k = 0) and inputs up to 50 rad and 50 rad/s: only the projection holds W
    ctrl = CompositeNNController(CompositeParams(k=0.0, M0=5.0, M1=3.0, Gamma0=100.0, Gamma1=100.0))
    for k in range(3000):
        ctrl.output(k * H, *([50.0 * math.sin(0.37 * k + j) for j in range(2 * i, 2 * i + 2)] for i in range(4)))
        ctrl.advance(H)
        assert np.linalg.norm(ctrl.W0) <= 5.0 * (1 + 1e-12)
        assert np.linalg.norm(ctrl.W1) <= 3.0 * (1 + 1e-12)
    assert np.linalg.norm(ctrl.W0) > 4.5 and np.linalg.norm(ctrl.W1) > 2.5    # it was pushed there


def test_dead_zone_holds_the_weights_at_zero_while_r_is_below_its_width():
    # the arm exactly on the reference but for small measurement-like jitter: |r| < r_dead
    params = CompositeParams(r_dead=0.05, gamma=0.1)
    ctrl = CompositeNNController(params)
    rng = random.Random(4)
    for k in range(2000):
        t = k * H
        qd, dqd, _ = ctrl._reference.evaluate(t)
        q = [a + 1e-4 * rng.uniform(-1, 1) for a in qd]
        dq = [a + 1e-2 * rng.uniform(-1, 1) for a in dqd]
        ctrl.output(t, q, dq, q, dq)
        ctrl.advance(H)
    assert np.count_nonzero(ctrl.W0) == 0 and np.count_nonzero(ctrl.W1) == 0
    # without the dead-zone the same jitter moves them
    free = CompositeNNController(CompositeParams(gamma=0.1))
    drive(free, 50, scale=1e-3)
    assert np.count_nonzero(free.W0) > 0


def test_state_round_trip_is_bit_exact_with_the_robust_laws_on():
    ctrl = CompositeNNController(CompositeParams(**ROBUST))
    drive(ctrl, 400, seed=1)
    saved, blob = ctrl.get_state(), ctrl.to_bytes()
    first = drive(ctrl, 300, seed=2, t0=0.4)
    other = CompositeNNController()
    other.from_bytes(blob)
    assert other.params == ctrl.params
    assert drive(other, 300, seed=2, t0=0.4) == first
    ctrl.set_state(saved)
    assert drive(ctrl, 300, seed=2, t0=0.4) == first
    assert np.linalg.norm(ctrl.W0) <= ROBUST["M0"] * (1 + 1e-12)


# ---------------------------------------------------------------------------- in the FMU
def _body_fmu_state_with_robust_laws(fmu):
    import math as m

    names = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in (1, 2)]

    def run(slave, t, steps):
        rows = []
        for _ in range(steps):
            slave.setReal([slave.vr[n] for n in names], [m.sin(3.0 * t + k) for k in range(8)])
            rows.append(slave.getReal([slave.vr["tau[1]"], slave.vr["tau[2]"], slave.vr["W0_norm"],
                                       slave.vr["W1_norm"]]))
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
            t += 1e-3
        return rows, t

    robust = {"k": 0.0, "Gamma0": 100.0, "Gamma1": 100.0, "M0": 3.0, "M1": 2.0, "sigma_mod": 0.05, "r_dead": 0.01}
    with slaves(fmu, "ctrl", parameters=robust) as (slave,):
        first, second = rows_after_restore(slave, run, 300, 200)
    assert first == second
    assert max(row[2] for row in first) <= 3.0 * (1 + 1e-12)
    assert max(row[3] for row in first) <= 2.0 * (1 + 1e-12)
    assert max(row[2] for row in first) > 2.5       # the bound was reached, not idle


def test_fmu_state_is_bit_exact_and_bounded_with_the_robust_laws_on(fmu_dir):
    run_body(__file__, "_body_fmu_state_with_robust_laws", str(fmu_dir / "CompositeNNController.fmu"),
             timeout=300)


def test_the_n_joint_controller_takes_the_robust_laws_too(tmp_path):
    """The UR5's composite controller FMU class: the same four parameters, and a projection
    bound set on it holds in its law."""
    pytest.importorskip("pinocchio")
    from cosim.robots import robot_spec
    from controller_fmu.chain_fmu import composite_adapter

    spec, text = robot_spec("ur5")
    (tmp_path / spec.urdf).write_text(text, encoding="utf-8")
    cls = composite_adapter(spec)
    names = {v.name for v in cls.VARIABLES}
    assert {"sigma_mod", "M0", "M1", "r_dead"} <= names
    slave = cls(instance_name="ur5", resources=str(tmp_path))
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    for name, value in (("M0", 2.0), ("k", 0.0), ("Gamma0", 500.0)):
        slave.set_real([slave._index[name]], [value])
    slave.exit_initialization_mode()
    n = spec.n
    t = 0.0
    for k in range(300):
        values = [0.5 * math.sin(3.0 * t + j) for j in range(4 * n)]
        slave.set_real([slave._index[f"{v}[{i}]"] for v in ("q", "dq", "qf", "dqf") for i in range(1, n + 1)],
                       values)
        assert slave.do_step(t, H) is True
        t += H
    (w0,) = slave.get_real([slave._index["W0_norm"]])
    assert 1.5 < w0 <= 2.0 * (1 + 1e-12)
