"""The n-joint plant: rigid-body terms (Pinocchio), eqs. (1)-(3) for n joints, its FMU.

The reference is the analytic two-link plant (plant_fmu.model): the paper's
arm written as a URDF must reproduce it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from cosim.robots import PAPER_URDF, robot_spec, urdf_path  # noqa: E402
from plant_fmu.dynamics import ArmParameters, gravity, mass_matrix  # noqa: E402
from plant_fmu.model import FlexibleJointArm  # noqa: E402
from plant_fmu.chain import FlexibleJointChain, JointParameters  # noqa: E402
from plant_fmu.rigid_body import RigidBodyArm  # noqa: E402

H = 1e-3


def _paper_pair(params: ArmParameters):
    """The analytic plant and the URDF plant of the same arm."""
    arm = RigidBodyArm.from_file(PAPER_URDF, g0=params.g0)
    return FlexibleJointArm(params), FlexibleJointChain(arm, JointParameters.of(params))


def _frictionless(spec):
    zero = (0.0,) * spec.n
    p = JointParameters.of(spec)
    return JointParameters(K=p.K, J=p.J, B=zero, alpha0=zero, alpha1=zero, beta1=p.beta1, alpha2=zero,
                           beta2=p.beta2)


@pytest.fixture(scope="module")
def ur5():
    spec, text = robot_spec("ur5")
    return spec, text, RigidBodyArm(text, spec.joints, spec.locked, spec.g0)


@pytest.fixture(scope="module")
def panda():
    spec, text = robot_spec("panda")
    return spec, text, RigidBodyArm(text, spec.joints, spec.locked, spec.g0)


# ------------------------------------------------------------ rigid-body terms
def test_paper_urdf_has_the_papers_terms():
    p = ArmParameters()
    arm = RigidBodyArm.from_file(PAPER_URDF, g0=p.g0)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 2)
        assert np.allclose(arm.mass_matrix(q), np.array(mass_matrix(p, q)), rtol=0, atol=1e-13)
        assert np.allclose(arm.gravity(q), np.array(gravity(p, q)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_mass_matrix_and_coriolis_properties(robot, request):
    """M symmetric positive definite; M' - 2 C skew-symmetric; G the gradient of the potential."""
    spec, _, arm = request.getfixturevalue(robot)
    rng = np.random.default_rng(7)
    eps = 1e-6
    for _ in range(10):
        q = rng.uniform(np.maximum(spec.lower, -math.pi), np.minimum(spec.upper, math.pi))
        v = rng.normal(size=spec.n)
        m = arm.mass_matrix(q)
        assert np.array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0.0
        m_dot = (arm.mass_matrix(q + eps * v) - arm.mass_matrix(q - eps * v)) / (2 * eps)
        skew = m_dot - 2.0 * arm.coriolis(q, v)
        assert np.abs(skew + skew.T).max() < 1e-6 * max(1.0, np.abs(m_dot).max())
        # C q' + G is the bias, and ABA inverts M
        assert np.allclose(arm.bias(q, v), arm.coriolis(q, v) @ v + arm.gravity(q), atol=1e-10)
        tau = rng.normal(size=spec.n)
        assert np.allclose(m @ arm.forward(q, v, tau) + arm.bias(q, v), tau, atol=1e-9)
        grad = [(arm.potential_energy(q + eps * e) - arm.potential_energy(q - eps * e)) / (2 * eps)
                for e in np.eye(spec.n)]
        assert np.allclose(grad, arm.gravity(q), atol=1e-6)


def test_payload_is_a_point_mass_at_the_tool(ur5):
    spec, text, light = ur5
    heavy = RigidBodyArm(text, spec.joints, spec.locked, spec.g0, payload=2.0)
    q = np.array(spec.q0)
    z = light.tool_position(q)[2]
    assert heavy.potential_energy(q) - light.potential_energy(q) == pytest.approx(2.0 * spec.g0 * z, rel=1e-12)
    assert np.linalg.eigvalsh(heavy.mass_matrix(q) - light.mass_matrix(q)).min() > -1e-12
    assert np.array_equal(heavy.tool_position(q), light.tool_position(q))


# ------------------------------------------------- the URDF two-link arm = analytic
def test_paper_urdf_reproduces_the_analytic_plant_without_friction():
    """Friction off, 10 s at 1 ms: the arm falling from the horizontal, then under a torque."""
    p = ArmParameters().replace(alpha0=(0.0, 0.0), alpha1=(0.0, 0.0), alpha2=(0.0, 0.0))
    ref, chain = _paper_pair(p)
    worst = 0.0
    for k in range(10000):
        ref.step(k * H, H, (0.0, 0.0))
        chain.step(k * H, H, (0.0, 0.0))
        worst = max(worst, abs(ref.x[0] - chain.x[0]), abs(ref.x[1] - chain.x[1]))
    assert worst <= 1e-10, worst
    assert max(abs(v) for v in ref.x[2:4]) > 1.0  # it really swung
    ref.reset(), chain.reset()
    worst = 0.0
    for k in range(10000):
        t = k * H
        tau = (20.0 * math.sin(1.3 * t) + 30.0, 10.0 * math.cos(0.7 * t))
        ref.step(t, H, tau)
        chain.step(t, H, tau)
        worst = max(worst, abs(ref.x[0] - chain.x[0]), abs(ref.x[1] - chain.x[1]))
    assert worst <= 1e-10, worst


def test_paper_urdf_reproduces_the_analytic_stick_slip():
    """With the paper's friction the same modes switch at the same steps (33 switches in 10 s)."""
    ref, chain = _paper_pair(ArmParameters())
    assert chain.modes == ref.modes == [-1, 0]  # joint 1 slides from rest: gravity beats breakaway
    worst, switches, last = 0.0, 0, list(ref.modes)
    for k in range(10000):
        t = k * H
        tau = (60.0 * math.sin(3.0 * t) + 10.0, 45.0 * math.cos(2.6 * t))
        ref.step(t, H, tau)
        chain.step(t, H, tau)
        assert chain.modes == ref.modes, t
        switches += ref.modes != last
        last = list(ref.modes)
        worst = max(worst, abs(ref.x[0] - chain.x[0]), abs(ref.x[1] - chain.x[1]))
    assert switches > 20
    assert worst < 1e-8, worst


def test_step_size_bound_from_the_arms_frequency():
    p = ArmParameters()
    ref, chain = _paper_pair(p)
    # the highest frequency of the linearised arm is 103 rad/s (docs/model.md, section 1.3)
    assert chain.omega == pytest.approx(103.2, abs=0.1)
    assert chain.max_substep == ref.max_substep == 1e-3


# ------------------------------------------------------------------ n joints
def test_ur5_conserves_energy_without_friction_and_damping(ur5):
    spec, _, arm = ur5
    chain = FlexibleJointChain(arm, _frictionless(spec), spec.q0, np.array(spec.qf0) + 0.02,
                               lower=spec.lower, upper=spec.upper)
    e0 = chain.total_energy()
    for k in range(500):
        chain.step(k * H, H, (0.0,) * spec.n)
    assert np.abs(chain.q - spec.q0).max() > 0.05
    assert abs(chain.total_energy() - e0) < 1e-8 * abs(e0)


def _holding_torque(spec):
    return tuple(float(k * (f - q)) for k, f, q in zip(spec.K, spec.qf0, spec.q0))


def test_held_arm_with_friction_stays_exactly_still(ur5):
    """At q0 with the motors holding gravity, load torques below breakaway move no link."""
    spec, _, arm = ur5
    chain = FlexibleJointChain(arm, JointParameters.of(spec), spec.q0, spec.qf0,
                               lower=spec.lower, upper=spec.upper)
    assert chain.modes == [0] * spec.n
    load = tuple(0.9 * (a0 + a1) * (-1) ** i for i, (a0, a1) in enumerate(zip(spec.alpha0, spec.alpha1)))
    start = chain.x.copy()
    for k in range(300):
        chain.step(k * H, H, _holding_torque(spec), load)
    assert chain.modes == [0] * spec.n
    n = spec.n
    assert np.array_equal(chain.x[:2 * n], start[:2 * n])  # the links: not a bit moved
    # the motors hang on their springs without friction: only round-off in the balance moves them
    assert np.abs(chain.x[2 * n:] - start[2 * n:]).max() < 1e-9


def test_breakaway_when_the_holding_torque_exceeds_static_friction(ur5):
    """A load ramp on the wrist breaks it away once it exceeds alpha0 + alpha1, not before."""
    spec, _, arm = ur5
    chain = FlexibleJointChain(arm, JointParameters.of(spec), spec.q0, spec.qf0,
                               lower=spec.lower, upper=spec.upper)
    j = spec.n - 1
    static = spec.alpha0[j] + spec.alpha1[j]
    rate = 10.0  # N.m/s
    expected = static / rate
    broke = None
    for k in range(200):
        t = k * H
        load = [0.0] * spec.n
        load[j] = rate * (t + H)  # held over the step: the value at its end
        chain.step(t, H, _holding_torque(spec), load)
        if chain.modes[j] != 0:
            broke = t + H
            break
        assert chain.x[j] == spec.q0[j]
    assert broke == pytest.approx(expected, abs=1.5 * H)
    assert chain.modes[j] == -1  # the load pushes the link backwards
    assert chain.modes[:j] == [0] * j  # the others hold: their holding torques came from the coupled dynamics


def test_ur5_energy_balance_with_motor_damping_and_torques(ur5):
    """dE/dt = qf'^T tau - qf'^T B qf' (no friction, no load): the change of E over 0.2 s equals
    the trapezoid integral of the power, up to the rule's O(h^2) error, which halving h quarters."""
    spec, _, arm = ur5
    p = JointParameters.of(spec)
    zero = (0.0,) * spec.n
    params = JointParameters(K=p.K, J=p.J, B=tuple(0.5 for _ in range(spec.n)), alpha0=zero, alpha1=zero,
                             beta1=p.beta1, alpha2=zero, beta2=p.beta2)
    n = spec.n
    tau = np.array(_holding_torque(spec)) + 2.0 * np.cos(np.arange(n))
    B = np.array(params.B)

    def mismatch(h):
        chain = FlexibleJointChain(arm, params, spec.q0, np.array(spec.qf0) + 0.01, lower=spec.lower,
                                   upper=spec.upper)

        def power(x):
            w = x[3 * n:]
            return float(w @ tau - w @ (B * w))

        e0, supplied, before = chain.total_energy(), 0.0, power(chain.x)
        for k in range(int(round(0.2 / h))):
            chain.step(k * h, h, tau)
            after = power(chain.x)
            supplied += 0.5 * h * (before + after)
            before = after
        assert np.abs(chain.qf - spec.qf0).max() > 1e-3                 # it moved
        return chain.total_energy() - e0 - supplied, supplied

    coarse, supplied = mismatch(1e-4)
    fine, _ = mismatch(5e-5)
    assert abs(supplied) > 1e-2
    assert abs(fine) < 1e-4 * abs(supplied)
    assert 3.0 < coarse / fine < 5.0                                      # second order: the quadrature's


def test_a_sliding_joint_that_stops_sticks_with_zero_velocity(ur5):
    """Slide to stick for n > 2: the wrist, pushed off at 0.05 rad/s against friction, is located
    at v = 0, set to exactly zero, and held there (mode 0) while the others hold too."""
    spec, _, arm = ur5
    chain = FlexibleJointChain(arm, JointParameters.of(spec), spec.q0, spec.qf0, lower=spec.lower,
                               upper=spec.upper)
    n, j = spec.n, spec.n - 1
    state = chain.get_state()
    state["x"][n + j] = 0.05
    state["modes"][j] = 1
    chain.set_state(state)
    stuck_at = None
    for k in range(200):
        chain.step(k * H, H, _holding_torque(spec))
        if chain.modes[j] == 0 and stuck_at is None:
            stuck_at = k
            assert chain.x[n + j] == 0.0
    assert stuck_at is not None and stuck_at < 100
    assert chain.x[n + j] == 0.0 and chain.modes[j] == 0
    assert chain.x[j] > spec.q0[j]                                        # it slid forwards first


def test_wrong_lengths_and_bad_states_are_refused_by_name(ur5):
    spec, _, arm = ur5
    chain = FlexibleJointChain(arm, JointParameters.of(spec), spec.q0, spec.qf0, lower=spec.lower,
                               upper=spec.upper)
    n = spec.n
    before = chain.get_state()
    for tau, load in (((0.0,) * (n - 1), None), ((0.0,) * (n + 1), None),
                      ((0.0,) * (n - 1), (0.0,) * (n + 1)), ((0.0,) * n, (0.0,) * (n - 1))):
        with pytest.raises(ValueError, match=f"expected {n} torques and {n} load torques"):
            chain.step(0.0, H, tau, load)
    assert chain.get_state() == before                                     # nothing moved
    for bad in ({**before, "x": before["x"][:-1]}, {**before, "modes": [0] * (n - 1)},
                {**before, "modes": [2] + [0] * (n - 1)}):
        with pytest.raises(ValueError, match=f"not a state of this {n}-joint arm"):
            chain.set_state(bad)
    assert chain.get_state() == before


def test_state_round_trip_is_bit_exact(panda):
    spec, _, arm = panda
    chain = FlexibleJointChain(arm, JointParameters.of(spec), spec.q0, spec.qf0, lower=spec.lower,
                               upper=spec.upper)
    tau = np.array(_holding_torque(spec)) + 3.0 * np.sin(np.arange(spec.n))
    for k in range(40):
        chain.step(k * H, H, tau)
    state = chain.get_state()
    first = [chain.step((40 + k) * H, H, tau) or chain.x.copy() for k in range(30)]
    chain.set_state(state)
    again = [chain.step((40 + k) * H, H, tau) or chain.x.copy() for k in range(30)]
    assert np.array_equal(np.array(first), np.array(again))


# -------------------------------------------------------------------- the FMU
@pytest.fixture(scope="module")
def ur5_fmu(tmp_path_factory):
    from cosim.fmi.export import build_all
    from cosim.fmi.specs import robot_fmus

    spec, text = robot_spec("ur5")
    plant = robot_fmus(spec, text, str(urdf_path("ur5")))[0]
    out = tmp_path_factory.mktemp("ur5_fmus")
    (path,) = build_all(out, specs=[plant])
    return path, plant, spec


def test_ur5_fmu_validates_and_passes_the_checks(ur5_fmu):
    from fmpy.validation import validate_fmu

    from cosim.tools.check import check_fmu

    path, _, _ = ur5_fmu
    assert validate_fmu(str(path)) == []
    outcomes = {}
    assert check_fmu(path, outcomes=outcomes) == []
    assert {name: o.status for name, o in outcomes.items()}.get("state") == "ok"


def test_ur5_fmu_ports_resources_and_start_values(ur5_fmu):
    import zipfile

    from fmpy import read_model_description

    path, _, spec = ur5_fmu
    md = read_model_description(str(path))
    by_name = {v.name: v for v in md.modelVariables}
    for i in range(1, spec.n + 1):
        assert by_name[f"tau[{i}]"].causality == "input"
        for out in ("q", "dq", "qf", "dqf"):
            assert by_name[f"{out}[{i}]"].causality == "output"
        assert float(by_name[f"K[{i}]"].start) == spec.K[i - 1]
        assert float(by_name[f"qf0[{i}]"].start) == spec.qf0[i - 1]
    assert float(by_name["payload"].start) == 0.0
    assert all(not u.dependencies for u in md.outputs)  # no direct feedthrough
    with zipfile.ZipFile(path) as z:
        assert z.read(f"resources/{spec.urdf}").decode() == robot_spec("ur5")[1]


def _run(slave, t0, steps, spec, wiggle=8.0):
    vr = slave.vr
    tau_vr = [vr[f"tau[{i}]"] for i in range(1, spec.n + 1)]
    out_vr = [vr[f"{o}[{i}]"] for o in ("q", "dq", "qf", "dqf") for i in range(1, spec.n + 1)]
    hold = _holding_torque(spec)
    rows, t = [], t0
    for k in range(steps):
        slave.setReal(tau_vr, [h + wiggle * math.sin(5.0 * t + i) for i, h in enumerate(hold)])
        slave.doStep(t, H)
        t += H
        rows.append(slave.getReal(out_vr))
    return rows, t


def test_ur5_fmu_matches_the_in_process_plant_and_restores_bit_exact(ur5_fmu):
    from fmihelpers import check_serialized_state_moves_between_instances, slaves

    path, _, spec = ur5_fmu
    arm = RigidBodyArm(robot_spec("ur5")[1], spec.joints, spec.locked, spec.g0)
    chain = FlexibleJointChain(arm, JointParameters.of(spec), spec.q0, spec.qf0, lower=spec.lower,
                               upper=spec.upper)
    with slaves(path, "a") as (a,):
        rows, t = _run(a, 0.0, 60, spec)
        state = a.getFMUstate()
        first, _ = _run(a, t, 40, spec)
        a.setFMUstate(state)
        again, _ = _run(a, t, 40, spec)
        a.freeFMUstate(state)
    assert first == again
    hold = _holding_torque(spec)
    t = 0.0
    for k in range(60):
        chain.step(t, H, [h + 8.0 * math.sin(5.0 * t + i) for i, h in enumerate(hold)])
        t += H
    assert chain.x.tolist() == rows[-1]
    assert np.abs(np.array(rows[-1][:spec.n]) - spec.q0).max() > 1e-6  # it moved
    check_serialized_state_moves_between_instances(path, lambda s, t0, n: _run(s, t0, n, spec))


def test_ur5_fmu_payload_and_stiffness_are_parameters(ur5_fmu):
    """What a sweep varies: a payload the motors do not hold makes the arm sag; the stiffness counts."""
    from fmihelpers import slaves

    path, _, spec = ur5_fmu
    sag = {}
    for label, parameters in (("none", {}), ("payload", {"payload": 3.0}),
                              ("stiff", {"payload": 3.0, "K[2]": 3 * spec.K[1], "K[3]": 3 * spec.K[2]})):
        with slaves(path, label, parameters=parameters) as (s,):
            rows, _ = _run(s, 0.0, 100, spec, wiggle=0.0)
        sag[label] = abs(rows[-1][1] - spec.q0[1])  # the shoulder
        # the FMU is the in-process chain with those values: the parameters reached the model
        chain = _ur5_chain(spec, parameters.get("payload", 0.0), 3.0 if label == "stiff" else 1.0)
        for k in range(100):
            chain.step(k * H, H, _holding_torque(spec))
        assert chain.x.tolist() == rows[-1], label
    assert sag["none"] == 0.0  # held by the motors (and stuck)
    assert sag["payload"] > 1e-3
    assert sag["stiff"] != sag["payload"]


def _ur5_chain(spec, payload=0.0, k_scale=1.0, friction=True, J_scale=1.0, qf0=None):
    """The UR5 chain with a payload, joints 2 and 3 stiffened by ``k_scale``, optionally frictionless."""
    arm = RigidBodyArm(robot_spec("ur5")[1], spec.joints, spec.locked, spec.g0, payload)
    p = JointParameters.of(spec)
    zero = (0.0,) * spec.n
    K = tuple(k * (k_scale if i in (1, 2) else 1.0) for i, k in enumerate(p.K))
    params = JointParameters(K=K, J=tuple(j * J_scale for j in p.J), B=p.B,
                             alpha0=p.alpha0 if friction else zero, alpha1=p.alpha1 if friction else zero,
                             beta1=p.beta1, alpha2=p.alpha2 if friction else zero, beta2=p.beta2)
    return FlexibleJointChain(arm, params, spec.q0, spec.qf0 if qf0 is None else qf0, lower=spec.lower,
                              upper=spec.upper)


def test_ur5_payload_sag_on_held_motors_is_what_statics_predicts():
    """Motors held (a 1e6 times heavier rotor barely moves in 2 s) at the angles that hold the arm
    without payload, no friction: with 3 kg at the tool the links swing about the static
    equilibrium K (qf0 - q) = G(q), and tripling the shoulder and elbow springs cuts their sag to
    what the same statics says, about a third."""
    from scipy.optimize import root

    spec = robot_spec("ur5")[0]
    q0 = np.array(spec.q0)
    bare = RigidBodyArm(robot_spec("ur5")[1], spec.joints, spec.locked, spec.g0, 0.0)
    sags = {}
    for k_scale in (1.0, 3.0):
        probe = _ur5_chain(spec, 3.0, k_scale, friction=False, J_scale=1e6)
        K = np.array(probe.params.K)
        qf0 = q0 + bare.gravity(q0) / K                    # the springs hold the bare arm at q0
        chain = _ur5_chain(spec, 3.0, k_scale, friction=False, J_scale=1e6, qf0=qf0)
        hold = K * (qf0 - q0)
        solved = root(lambda q: K * (qf0 - q) - chain.arm.gravity(q), q0, tol=1e-13)
        assert solved.success
        qs = []
        for k in range(2000):
            chain.step(k * H, H, hold)
            qs.append(chain.q.copy())
        assert np.abs(chain.qf - qf0).max() < 1e-3                               # the motors held
        mean = np.mean(qs[500:], axis=0)                    # the swing's centre, after the first 0.5 s
        predicted = solved.x - q0
        np.testing.assert_allclose(mean - q0, predicted, atol=0.05 * np.abs(predicted).max())
        sags[k_scale] = predicted
    assert abs(sags[1.0][1]) > 5e-4                                              # a real sag: 0.05 deg
    ratio = sags[3.0][1] / sags[1.0][1]                                          # the shoulder
    print(f"shoulder sag {sags[1.0][1]:.3e} rad, tripled springs {sags[3.0][1]:.3e} rad, ratio {ratio:.3f}")
    assert 0.25 < ratio < 0.42, ratio


@pytest.mark.parametrize("name, value, fragment", [
    ("K[3]", 0.0, "K[3] = 0.0 must be > 0"),
    ("J[6]", -1.0, "J[6] = -1.0 must be > 0"),
    ("payload", -0.5, "payload = -0.5 must be >= 0.0"),
    ("alpha0[2]", math.nan, "alpha0[2] = nan is not a finite number"),
    ("q0[1]", math.inf, "q0[1] = inf is not a finite number"),
])
def test_ur5_fmu_bad_parameter_is_an_fmi2_error(ur5_fmu, name, value, fragment):
    from fmihelpers import assert_fmi_error, slaves

    from cosim.fmi.specs import adapter_class

    path, plant, spec = ur5_fmu
    with slaves(path, "bad", initialize=False) as (s,):
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        assert_fmi_error(lambda: s.setReal([s.vr[name]], [value]))
        s.exitInitializationMode()  # the bad value was not applied
        _run(s, 0.0, 2, spec)
    # the message names the value (the adapter in this process, as in the FMU)
    slave = adapter_class(plant)(instance_name="log")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.set_real([slave._index[name]], [value])
    assert any(fragment in m.msg for m in slave.log_queue), [m.msg for m in slave.log_queue]


def test_ur5_fmu_nan_input_is_an_fmi2_error(ur5_fmu):
    from fmihelpers import check_nan_input_is_rejected_and_harmless

    path, _, spec = ur5_fmu
    check_nan_input_is_rejected_and_harmless(path, lambda s, t0, n: _run(s, t0, n, spec), "tau_load[4]")
