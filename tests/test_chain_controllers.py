"""The controllers for n joints: the composite and AIM adapters of a robot, and the AIM regressor.

The adapters are driven in Python, as an FMI host would call them
(setup, initialization, set inputs, get outputs, doStep, FMU state), without
building an FMU: the FMI glue is the one every FMU of the project runs on.
The test robot is the UR5 (6 joints) written out by hand below, limits from
its URDF, with drive and friction values that only need to be plausible.
"""
from __future__ import annotations

import json
import math
import random
import shutil
import sysconfig
from pathlib import Path

import numpy as np
import pytest
from pythonfmu.enums import Fmi2Status

from controller_fmu import aim
from controller_fmu.composite import CompositeNNController, CompositeParams
from controller_fmu.fmu import CompositeNNController as TwoLinkComposite
from controller_fmu.chain_fmu import PRESET_PARAMETERS, composite_adapter, reference_problems, robot_gains
from controller_fmu.reference import SineReference
from cosim.fmi.robot import RobotSpec

H = 1e-3
TWO_PI = 2.0 * math.pi
ROBOTS = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
UR5_URDF = ROBOTS / "ur_description" / "urdf" / "ur5_robot.urdf"
PANDA_URDF = ROBOTS / "panda_description" / "urdf" / "panda.urdf"
PAPER_URDF = Path(__file__).resolve().parents[1] / "cosim" / "urdf" / "paper_two_link.urdf"
UR5_HOME = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)


def ur5_spec(**changes) -> RobotSpec:
    """The UR5 of example-robot-data's ``ur5_robot.urdf`` (its limits), the reference about a home pose."""
    six = lambda a, b: (a,) * 3 + (b,) * 3  # noqa: E731 (shoulder/elbow, wrist)
    spec = RobotSpec(
        name="ur5", n=6, urdf="ur5_robot.urdf", locked={},
        joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                "wrist_2_joint", "wrist_3_joint"),
        K=six(4000.0, 1000.0), J=six(0.4, 0.05), B=six(2.0, 0.2),
        alpha0=six(6.0, 1.2), alpha1=six(1.0, 0.2), beta1=(50.0,) * 6, alpha2=six(1.0, 0.2),
        beta2=(60.0,) * 6, q0=UR5_HOME, qf0=UR5_HOME,
        lower=(-TWO_PI, -TWO_PI, -math.pi, -TWO_PI, -TWO_PI, -TWO_PI),
        upper=(TWO_PI, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI),
        velocity=(3.15, 3.15, 3.15, 3.2, 3.2, 3.2), effort=six(150.0, 28.0),
        A=(0.5, 0.4, 0.4, 0.5, 0.5, 0.5), offset=UR5_HOME, g0=9.81, omega=0.1 * math.pi, payload=0.0,
        source="tests: UR5 limits from ur5_robot.urdf, drives made up")
    return spec.replace(**changes).validate()


def paper_spec(**changes) -> RobotSpec:
    """The paper's two-link arm (docs/model.md, section 1.4) with 100 N.m drives."""
    two = lambda v: (v, v)  # noqa: E731
    spec = RobotSpec(
        name="paper", n=2, joints=("joint1", "joint2"), urdf="paper_two_link.urdf", locked={},
        K=two(100.0), J=two(0.01), B=two(0.1), alpha0=(35.0, 38.0), alpha1=(1.1, 1.0), beta1=(50.0, 55.0),
        alpha2=(0.9, 0.95), beta2=(65.0, 60.0), q0=two(0.0), qf0=two(0.0), lower=two(-math.pi),
        upper=two(math.pi), velocity=two(100.0), effort=two(100.0), A=(2.0, 3.0), offset=two(0.0),
        g0=9.8, omega=0.1 * math.pi, payload=0.0, source="docs/model.md, section 1.4")
    return spec.replace(**changes).validate()


# ------------------------------------------------------------------ driving an adapter
def start(cls, resources=None, parameters=None, name="ctrl"):
    """An initialised instance of the adapter class ``cls`` (parameters set in initialization mode)."""
    slave = cls(instance_name=name, resources=None if resources is None else str(resources))
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    setters = {"Real": slave.set_real, "Integer": slave.set_integer, "Boolean": slave.set_boolean}
    for key, value in (parameters or {}).items():
        vr = slave._index[key]
        setters[slave._vars[vr].type]([vr], [value])
    assert_no_error(slave)
    slave.exit_initialization_mode()
    assert_no_error(slave)
    return slave


def errors(slave):
    return [m.msg for m in slave.log_queue if m.status == Fmi2Status.error]


def assert_no_error(slave):
    assert errors(slave) == []


def measured(n, t, centre=None):
    """Link and motor angles and rates at time t: a smooth, deterministic formula (not a closed loop)."""
    centre = centre or (0.0,) * n
    q = [centre[i] + 0.3 * math.sin(2.0 * t + i) for i in range(n)]
    dq = [0.6 * math.cos(2.0 * t + i) for i in range(n)]
    qf = [q[i] + 0.01 * math.sin(5.0 * t + i) for i in range(n)]
    dqf = [dq[i] + 0.05 * math.cos(5.0 * t + i) for i in range(n)]
    return q, dq, qf, dqf


def set_measured(slave, n, t, centre=None):
    values = measured(n, t, centre)
    names = [f"{v}[{i}]" for v in ("q", "dq", "qf", "dqf") for i in range(1, n + 1)]
    slave.set_real([slave._index[k] for k in names], [x for vec in values for x in vec])
    return values


def output_names(slave):
    return [v.name for v in slave._vars if v.causality == "output"]


def run(slave, n, t0, steps, centre=None, names=None):
    """``steps`` steps from t0 with driven inputs; every output read at every point (floats, exact)."""
    names = names or output_names(slave)
    vrs = [slave._index[k] for k in names]
    rows, t = [], t0
    for _ in range(steps):
        set_measured(slave, n, t, centre)
        rows.append(slave.get_real(vrs))
        assert slave.do_step(t, H) is True
        t += H
    assert_no_error(slave)
    return rows, t


def law_rows(law, n, steps, centre, names):
    """The same drive through a plain law object: its outputs by the adapter's names."""
    rows = []
    t = 0.0
    for _ in range(steps):
        tau = law.output(t, *measured(n, t, centre))
        signals = dict(law.diagnostics, tau=tau)
        row = []
        for name in names:
            key, _, rest = name.partition("[")
            row.append(signals[key] if not rest else signals[key][int(rest[:-1]) - 1])
        rows.append(row)
        law.advance(H)
        t += H
    return rows


# ------------------------------------------------------------------ composite, n joints
@pytest.fixture(scope="module")
def ur5_composite():
    return composite_adapter(ur5_spec())


def test_paper_arm_with_100_Nm_drives_gets_the_papers_gains():
    # the scaling rules of robot_gains are calibrated on the paper's arm
    assert robot_gains(paper_spec()) == CompositeParams()


def test_robot_gains_scale_with_each_joints_drive():
    spec = ur5_spec()
    gains = robot_gains(spec)
    assert gains.n == 6
    assert gains.Kv == tuple(e / 2.0 for e in spec.effort)          # 0.1 rad asks the whole effort
    assert gains.Kf == pytest.approx([3.0 * math.sqrt(k * j) for k, j in zip(spec.K, spec.J)])
    assert gains.K_nom == spec.K and gains.offset == spec.offset and gains.A == spec.A
    assert gains.gamma == pytest.approx(1.0 / math.sqrt(1000.0))
    assert gains.Gamma0 == pytest.approx(15.0) and gains.k == pytest.approx(0.1 / 1.5)


def test_a_joint_without_an_effort_limit_gets_no_silent_zero_gain():
    with pytest.raises(ValueError, match=r"effort\[5\] \(wrist_2_joint\) = 0"):
        robot_gains(ur5_spec(effort=(150.0, 150.0, 150.0, 28.0, 0.0, 28.0)))


def test_composite_adapter_ports_grow_with_n(ur5_composite):
    names = {v.name: v for v in ur5_composite.VARIABLES}
    assert ur5_composite.__name__ == "CompositeNNController"
    for sig in ("q", "dq", "qf", "dqf", "qd", "dqd", "ddqd"):
        assert [names[f"{sig}[{i}]"].causality for i in range(1, 7)] == ["input"] * 6
    for sig in ("tau", "e", "r", "phi", "tau0", "tau1", "tauf"):
        assert all(names[f"{sig}[{i}]"].causality == "output" for i in range(1, 7))
    for par in ("Lambda", "Kv", "Ku", "Kf", "K_nom", "A", "offset"):
        assert all(names[f"{par}[{i}]"].causality == "parameter" for i in range(1, 7))
    assert f"q[7]" not in names and "W0_norm" in names and "W1_norm" in names
    spec = ur5_spec()
    assert [names[f"K_nom[{i}]"].start for i in range(1, 7)] == list(spec.K)
    assert [names[f"offset[{i}]"].start for i in range(1, 7)] == list(spec.offset)


def test_composite_dependencies_are_the_two_link_ones_grown_with_n(ur5_composite):
    deps = {v.name: set(v.depends) for v in ur5_composite.VARIABLES if v.causality == "output"}
    every = lambda *sigs: {f"{s}[{j}]" for s in sigs for j in range(1, 7)}  # noqa: E731
    for i in range(1, 7):
        assert deps[f"tau[{i}]"] == every("q", "dq", "qd", "dqd", "ddqd") | {f"dqf[{i}]"}
        assert deps[f"tau1[{i}]"] == every("q", "dq", "qd", "dqd", "ddqd")
        assert deps[f"tau0[{i}]"] == every("q", "dq", "dqd", "ddqd") | {f"qd[{i}]"}
        assert deps[f"tauf[{i}]"] == {f"dq[{i}]", f"dqf[{i}]"}
        assert deps[f"e[{i}]"] == {f"q[{i}]", f"qd[{i}]"}
        assert deps[f"phi[{i}]"] == set()
    assert deps["W0_norm"] == deps["W1_norm"] == set()


def check_declared_dependencies_are_true(cls, n, resources=None, centre=None):
    """Changing an input an output does not declare leaves that output unchanged, bit for bit."""
    slave = start(cls, resources, {"external_reference": True})
    outputs = [v for v in slave._vars if v.causality == "output"]
    inputs = [v.name for v in slave._vars if v.causality == "input"]
    run(slave, n, 0.0, 30, centre)                      # weights or estimates away from their start
    state = slave._get_fmu_state()
    rng = random.Random(1)
    base = {k: rng.uniform(-0.5, 0.5) for k in inputs}
    for i in range(n):                                  # link angles about the pose of the run
        base[f"q[{i + 1}]"] += (centre or (0.0,) * n)[i]
    vrs = [slave._index[v.name] for v in outputs]

    def outputs_for(values):
        slave._set_fmu_state(state)
        slave.set_real([slave._index[k] for k in values], list(values.values()))
        return slave.get_real(vrs)

    reference = outputs_for(base)
    for name in inputs:
        got = outputs_for(dict(base, **{name: base[name] + 0.25}))
        for var, before, after in zip(outputs, reference, got):
            if name not in var.depends:
                assert after == before, f"{var.name} changed with {name}, which it does not declare"
    assert_no_error(slave)


def test_composite_declared_dependencies_are_true(ur5_composite):
    check_declared_dependencies_are_true(ur5_composite, 6, centre=UR5_HOME)


def check_initial_dependencies_are_true(cls, n, resources=None, centre=None):
    """In Initialization Mode, changing an input or parameter an output does not declare
    (InitialUnknowns) leaves that output unchanged, bit for bit."""
    slave = cls(instance_name="init", resources=None if resources is None else str(resources))
    slave.setup_experiment(1.3)                  # no zero of sin or cos in the reference
    slave.enter_initialization_mode()
    set_measured(slave, n, 1.3, centre)
    external = [f"{s}[{i}]" for s in ("qd", "dqd", "ddqd") for i in range(1, n + 1)]
    slave.set_real([slave._index[k] for k in external], [0.1 * k + 0.2 for k in range(len(external))])
    outputs = [v for v in slave._vars if v.causality == "output"]
    knowns = [v for v in slave._vars if v.causality in ("input", "parameter")]
    vrs = [slave._index[v.name] for v in outputs]
    setters = {"Real": slave.set_real, "Integer": slave.set_integer, "Boolean": slave.set_boolean}
    reference = slave.get_real(vrs)
    state = slave._get_fmu_state()
    for known in knowns:
        vr = slave._index[known.name]
        value = slave._values[vr]
        changed = {"Real": lambda v: 1.1 * v + 0.05, "Integer": lambda v: v + 1,
                   "Boolean": lambda v: not v}[known.type](value)
        setters[known.type]([vr], [changed])
        got = slave.get_real(vrs)
        for var, before, after in zip(outputs, reference, got):
            if known.name not in var.init_depends:
                assert after == before, f"{var.name} changed with {known.name}, which it does not declare"
        slave._set_fmu_state(state)
    assert_no_error(slave)


def test_composite_declared_initial_dependencies_are_true(ur5_composite):
    check_initial_dependencies_are_true(ur5_composite, 6, centre=UR5_HOME)


def test_composite_adapter_outputs_equal_the_plain_law(ur5_composite):
    slave = start(ur5_composite)
    names = output_names(slave)
    got, _ = run(slave, 6, 0.0, 200, UR5_HOME, names)
    want = law_rows(CompositeNNController(robot_gains(ur5_spec())), 6, 200, UR5_HOME, names)
    assert got == want
    assert got[-1][names.index("W0_norm")] > 0.0 and got[-1][names.index("W1_norm")] > 0.0


@pytest.mark.parametrize("preset", sorted(PRESET_PARAMETERS))
def test_composite_at_two_joints_equals_the_two_link_fmu_bit_for_bit(preset):
    n_link = start(composite_adapter(paper_spec()), parameters=PRESET_PARAMETERS[preset])
    two_link = start(TwoLinkComposite, parameters=PRESET_PARAMETERS[preset])
    names = output_names(two_link)
    assert set(names) <= set(output_names(n_link))
    got, _ = run(n_link, 2, 0.0, 300, names=names)
    want, _ = run(two_link, 2, 0.0, 300, names=names)
    assert got == want


def test_presets_are_the_same_law_with_gamma_and_Gamma0_zero(ur5_composite):
    spec = ur5_spec()
    names = ["tau[1]", "tau[6]", "tau1[3]", "W1_norm"]
    pd = start(ur5_composite, parameters=PRESET_PARAMETERS["pd"])
    got, _ = run(pd, 6, 0.0, 50, UR5_HOME, names)
    law = CompositeNNController(robot_gains(spec).replace(gamma=0.0, Gamma0=0.0))
    assert got == law_rows(law, 6, 50, UR5_HOME, names)
    assert all(row[3] == 0.0 for row in got)  # pd: W1 is not adapted


def test_offset_shifts_the_reference_and_nothing_else():
    ref = SineReference((2.0, 3.0), 0.5, (0.25, -1.0))
    plain = SineReference((2.0, 3.0), 0.5)
    for t in (0.0, 0.7, 3.1):
        (q, dq, ddq), (q0, dq0, ddq0) = ref.evaluate(t), plain.evaluate(t)
        assert q == (0.25 + q0[0], -1.0 + q0[1]) and dq == dq0 and ddq == ddq0
    # no offset and an all-zero one are the same reference, zeros' signs included
    assert SineReference((-2.0, 3.0), 0.5, (0.0, 0.0)).evaluate(0.0) == SineReference((-2.0, 3.0), 0.5).evaluate(0.0)


def test_reference_outside_the_limits_is_refused_naming_the_joint(ur5_composite):
    slave = ur5_composite(instance_name="bad")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.set_real([slave._index["A[3]"]], [2.0])      # elbow: 1.57 + 2 > pi
    slave.exit_initialization_mode()
    (message,) = errors(slave)
    assert "joint 3 (elbow_joint)" in message and "1.57 +- 2.0" in message and "3.14159" in message
    # refused, not fatal: a reference inside the limits initialises the same instance
    slave.log_queue.clear()
    slave.set_real([slave._index["A[3]"]], [1.5])
    slave.exit_initialization_mode()
    assert_no_error(slave)
    run(slave, 6, 0.0, 3, UR5_HOME)


def test_reference_speed_above_the_velocity_limit_is_refused():
    found = reference_problems(ur5_spec(), (0.5,) * 6, UR5_HOME, 7.0)   # 3.5 rad/s
    assert len(found) == 6 and "joint 4 (wrist_1_joint)" in found[3] and "3.2" in found[3]


def test_external_reference_is_not_held_to_the_limits(ur5_composite):
    start(ur5_composite, parameters={"A[3]": 2.0, "external_reference": True})


def test_a_spec_whose_reference_leaves_the_limits_makes_no_adapter():
    spec = ur5_spec()
    bad = RobotSpec(**{**spec.__dict__, "A": (0.5, 0.4, 2.0, 0.5, 0.5, 0.5)})
    with pytest.raises(ValueError, match="joint 3 \\(elbow_joint\\)"):
        composite_adapter(bad)


def check_state_round_trip(cls, n, resources=None, centre=None):
    """FMU state get/set and serialisation continue bit for bit, in the same and in a new instance."""
    a = start(cls, resources)
    _, t = run(a, n, 0.0, 60, centre)
    state = a._get_fmu_state()
    blob = cls._fmu_state_to_bytes(state)
    expected, _ = run(a, n, t, 40, centre)
    a._set_fmu_state(state)
    again, _ = run(a, n, t, 40, centre)
    b = start(cls, resources, name="other")
    b._set_fmu_state(cls._fmu_state_from_bytes(blob))
    moved, _ = run(b, n, t, 40, centre)
    assert again == expected and moved == expected
    assert_no_error(a)
    assert_no_error(b)


def test_composite_state_save_restore_is_bit_exact(ur5_composite):
    check_state_round_trip(ur5_composite, 6, centre=UR5_HOME)


def check_bad_input_is_an_error_and_harmless(cls, n, resources=None, centre=None):
    """NaN inputs, a bad parameter and a zero step are fmi2Error with a message; the run goes on unchanged."""
    ref = start(cls, resources, name="ref")
    reference, _ = run(ref, n, 0.0, 10, centre)
    bad = start(cls, resources, name="bad")
    first, t = run(bad, n, 0.0, 5, centre)
    bad.set_real([bad._index[f"dq[{n}]"]], [float("nan")])
    bad.set_real([bad._index["Kv[1]"]], [10.0])          # a fixed parameter while stepping
    set_measured(bad, n, t, centre)
    assert bad.do_step(t, 0.0) is False
    found = errors(bad)
    assert len(found) == 3
    assert f"dq[{n}] = nan" in found[0] and "Kv[1]" in found[1] and "0.0" in found[2]
    bad.log_queue.clear()
    rest, _ = run(bad, n, t, 5, centre)
    assert first + rest == reference


def test_composite_bad_input_is_an_error_with_a_message(ur5_composite):
    check_bad_input_is_an_error_and_harmless(ur5_composite, 6, centre=UR5_HOME)


def test_composite_bad_parameter_is_refused_in_initialization(ur5_composite):
    slave = ur5_composite(instance_name="bad")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.set_real([slave._index["Lambda[5]"]], [0.0])
    assert "Lambda[5] = 0.0 must be > 0" in errors(slave)[0]


# ------------------------------------------------------------------ AIM, n joints
@pytest.fixture(scope="module")
def pinocchio():
    return pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def aim_chain(pinocchio):
    from controller_fmu import aim_chain
    return aim_chain


@pytest.fixture(scope="module")
def aim_chain_fmu(pinocchio):
    from controller_fmu import aim_chain_fmu
    return aim_chain_fmu


@pytest.fixture(scope="module")
def ur5_resources(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ur5_resources")
    shutil.copy(UR5_URDF, folder / "ur5_robot.urdf")
    return folder


@pytest.fixture(scope="module")
def ur5_aim(aim_chain_fmu, ur5_resources):
    return aim_chain_fmu.aim_adapter(ur5_spec(), urdf=str(ur5_resources / "ur5_robot.urdf"))


def random_motion(rng, n, scale=2.0):
    return [np.array([rng.uniform(-scale, scale) for _ in range(n)]) for _ in range(4)]


@pytest.mark.parametrize("urdf,locked", [(UR5_URDF, ()), (PANDA_URDF, ("panda_finger_joint1", "panda_finger_joint2"))])
def test_pinocchio_regressor_times_the_urdf_parameters_is_the_rnea_torque(pinocchio, aim_chain, urdf, locked):
    pin = pinocchio
    model = pin.buildModelFromUrdf(str(urdf))
    if locked:
        model = pin.buildReducedModel(model, [model.getJointId(j) for j in locked], pin.neutral(model))
    data = model.createData()
    rigid = aim_chain.RigidBodyRegressor(model)
    rng = random.Random(2)
    worst = 0.0
    for _ in range(50):
        q, dq, ddq, v = random_motion(rng, model.nv)
        torque = pin.rnea(model, data, q, dq, ddq)
        Y = pin.computeJointTorqueRegressor(model, data, q, dq, ddq)
        worst = max(worst, np.max(np.abs(Y @ rigid.nominal - torque)) / max(1.0, np.max(np.abs(torque))))
        # the Slotine-Li form: M a + C(q, q') v + g with Pinocchio's own C (Christoffel, skew M' - 2C)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, dq)
        g = pin.computeGeneralizedGravity(model, data, q)
        want = M @ ddq + C @ v + g
        got = rigid(q, dq, v, ddq) @ rigid.nominal
        worst = max(worst, np.max(np.abs(got - want)) / max(1.0, np.max(np.abs(want))))
    assert worst <= 1e-12, worst


def paper_theta_n(aim_chain, rigid, J, B, fc, fv):
    return tuple(rigid.nominal.tolist()) + tuple(J) + tuple(B) + tuple(fc) + tuple(fv)


def test_n_joint_regressor_on_the_papers_urdf_gives_the_two_link_torque(aim_chain):
    spec = paper_spec()
    rigid = aim_chain.RigidBodyRegressor(aim_chain.arm_model(spec, str(PAPER_URDF)))
    rng = random.Random(4)
    worst = 0.0
    for _ in range(500):
        J, B, fc, fv = ([rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)] for _ in range(4))
        q, dq, v, a = ([rng.uniform(-4, 4), rng.uniform(-4, 4)] for _ in range(4))
        if rng.random() < 0.1:
            dq[rng.randrange(2)] = 0.0
        theta2 = aim.arm_theta((1.0, 1.0), (0.8, 2.3), 9.8, J, B, fc, fv)
        want = aim.times(aim.regressor(q, dq, v, a), theta2)
        Y = aim_chain.full_regressor(rigid, q, dq, v, a)
        got = Y @ np.array(paper_theta_n(aim_chain, rigid, J, B, fc, fv))
        worst = max(worst, max(abs(g - w) / max(1.0, abs(w)) for g, w in zip(got, want)))
    assert worst <= 1e-12, worst


def test_nominal_estimates_are_the_urdf_and_the_spec(aim_chain):
    spec = paper_spec()
    rigid = aim_chain.RigidBodyRegressor(aim_chain.arm_model(spec, str(PAPER_URDF)))
    theta = aim_chain.nominal_theta(rigid, spec)
    names = aim_chain.parameter_names(2)
    assert len(theta) == len(names) == 28
    value = dict(zip(names, theta))
    assert value["m_1"] == 0.8 and value["m_2"] == 2.3 and value["mcy_2"] == 2.3
    assert value["J_1"] == 0.01 and value["B_2"] == 0.1
    assert value["fc_1"] == 35.0 + 0.9 and value["fv_2"] == 0.0


def paper_aim_parameters(aim_chain, rigid, spec, gamma_theta):
    """The two-link AIM's defaults, on the n-joint FMU, estimates from the nominal plant."""
    theta = aim_chain.nominal_theta(rigid, spec)
    out = {f"theta0[{k}]": v for k, v in enumerate(theta, start=1)}
    out.update({"Gamma_theta": gamma_theta, "theta_bound": 100.0})
    return out


@pytest.mark.parametrize("gamma_theta", [0.0, 0.1])
def test_aim_at_two_joints_follows_the_two_link_fmu(aim_chain, aim_chain_fmu, tmp_path, gamma_theta):
    from controller_fmu.aim_fmu import AdaptiveManifoldController as TwoLinkAim

    spec = paper_spec()
    shutil.copy(PAPER_URDF, tmp_path / spec.urdf)
    rigid = aim_chain.RigidBodyRegressor(aim_chain.arm_model(spec, str(PAPER_URDF)))
    cls = aim_chain_fmu.aim_adapter(spec, urdf=str(PAPER_URDF))
    n_link = start(cls, tmp_path, paper_aim_parameters(aim_chain, rigid, spec, gamma_theta))
    two_link = start(TwoLinkAim, parameters={
        **{f"theta0[{k}]": v for k, v in enumerate(aim.NOMINAL_THETA, start=1)}, "Gamma_theta": gamma_theta})
    names = ["tau[1]", "tau[2]", "tau0[1]", "tau0[2]", "tau1[1]", "tau1[2]", "e[1]", "r[2]"]
    got, _ = run(n_link, 2, 0.0, 200, names=names)
    want, _ = run(two_link, 2, 0.0, 200, names=names)
    # rounding differs (Pinocchio against the closed form); the first sample has the same estimates
    assert np.allclose(got[0], want[0], rtol=1e-12, atol=1e-11)
    if gamma_theta == 0.0:
        assert np.allclose(got, want, rtol=1e-10, atol=1e-10)
    # with adaptation the two parameterisations move along different directions Y^T r, so
    # only the first sample (and the torque for equal estimates, above) is common


def test_aim_adapter_ports_and_defaults(ur5_aim, aim_chain):
    names = {v.name: v for v in ur5_aim.VARIABLES}
    p = 14 * 6
    assert ur5_aim.__name__ == "AdaptiveManifoldController"
    assert f"theta[{p}]" in names and f"theta0[{p}]" in names and f"theta[{p + 1}]" not in names
    assert names["theta0[1]"].start == pytest.approx(3.7)          # the UR5 base link's 3.7 kg
    theta0 = [names[f"theta0[{k}]"].start for k in range(1, p + 1)]
    assert names["theta_bound"].start == pytest.approx(2.0 * np.linalg.norm(theta0))
    deps = {v.name: set(v.depends) for v in ur5_aim.VARIABLES if v.causality == "output"}
    every = {f"{s}[{j}]" for s in ("q", "dq", "qd", "dqd", "ddqd") for j in range(1, 7)}
    assert deps["tau[4]"] == every | {"dqf[4]"} and deps["tau0[2]"] == every
    assert deps["theta_norm"] == deps["theta[5]"] == set()


def test_aim_declared_dependencies_are_true(ur5_aim, ur5_resources):
    check_declared_dependencies_are_true(ur5_aim, 6, ur5_resources, UR5_HOME)


def test_aim_declared_initial_dependencies_are_true(ur5_aim, ur5_resources):
    check_initial_dependencies_are_true(ur5_aim, 6, ur5_resources, UR5_HOME)


def test_aim_adapter_outputs_equal_the_plain_law(ur5_aim, ur5_resources, aim_chain, aim_chain_fmu):
    slave = start(ur5_aim, ur5_resources)
    names = output_names(slave)
    got, _ = run(slave, 6, 0.0, 100, UR5_HOME, names)
    spec = ur5_spec()
    rigid = aim_chain.RigidBodyRegressor(aim_chain.arm_model(spec, str(UR5_URDF)))
    law = aim_chain.ArmManifoldController(rigid, aim_chain_fmu.aim_defaults(spec, aim_chain.nominal_theta(rigid, spec)))
    assert got == law_rows(law, 6, 100, UR5_HOME, names)
    thetas = [names.index(f"theta[{k}]") for k in range(1, 14 * 6 + 1)]
    assert [got[-1][k] for k in thetas] != [got[0][k] for k in thetas]   # it adapts


def test_aim_state_save_restore_is_bit_exact(ur5_aim, ur5_resources):
    check_state_round_trip(ur5_aim, 6, ur5_resources, UR5_HOME)


def test_aim_bad_input_is_an_error_with_a_message(ur5_aim, ur5_resources):
    check_bad_input_is_an_error_and_harmless(ur5_aim, 6, ur5_resources, UR5_HOME)


def test_aim_without_its_urdf_is_an_error_naming_the_file(ur5_aim, tmp_path):
    for resources in (None, tmp_path):
        slave = ur5_aim(instance_name="lost", resources=None if resources is None else str(resources))
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        (message,) = errors(slave)
        assert "ur5_robot.urdf" in message


def test_aim_reference_outside_the_limits_is_refused(ur5_aim, ur5_resources):
    slave = ur5_aim(instance_name="bad", resources=str(ur5_resources))
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.set_real([slave._index["offset[3]"]], [3.0])
    slave.exit_initialization_mode()
    (message,) = errors(slave)
    assert "joint 3 (elbow_joint)" in message and "3.0 +- 0.4" in message


def test_locked_joints_are_removed_from_the_arm(aim_chain, pinocchio):
    pin = pinocchio
    spec = RobotSpec(**{**ur5_spec().__dict__})  # joints of a 6-axis arm, checked against Panda's below
    names = tuple(f"panda_joint{k}" for k in range(1, 8))
    full = pin.buildModelFromUrdf(str(PANDA_URDF))
    lower, upper = tuple(full.lowerPositionLimit[:7]), tuple(full.upperPositionLimit[:7])
    centre = tuple(0.5 * (lo + hi) for lo, hi in zip(lower, upper))
    seven = lambda v: (v,) * 7  # noqa: E731
    panda = RobotSpec(
        name="panda", n=7, joints=names, urdf="panda.urdf",
        locked={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02},
        K=seven(3000.0), J=seven(0.1), B=seven(1.0), alpha0=seven(1.0), alpha1=seven(0.1), beta1=seven(50.0),
        alpha2=seven(0.1), beta2=seven(60.0), q0=centre, qf0=centre, lower=lower, upper=upper,
        velocity=tuple(full.velocityLimit[:7]), effort=tuple(full.effortLimit[:7]), A=seven(0.0),
        offset=centre, g0=9.81, omega=0.5, payload=0.0, source="tests").validate()
    model = aim_chain.arm_model(panda, str(PANDA_URDF))
    assert model.nv == 7 and list(model.names)[1:] == list(names)
    # the fingers' mass rides on the hand: the arm is as heavy as the full URDF
    full_mass = sum(full.inertias[k].mass for k in range(1, full.njoints))
    assert sum(model.inertias[k].mass for k in range(1, model.njoints)) == pytest.approx(full_mass)
    with pytest.raises(ValueError, match="neither in the arm nor locked"):
        aim_chain.arm_model(panda.replace(locked={"panda_finger_joint1": 0.02}), str(PANDA_URDF))
    with pytest.raises(ValueError, match="ur5"):
        aim_chain.arm_model(spec.replace(name="ur5"), str(PANDA_URDF))


def test_n_joint_aim_state_does_not_restore_into_another_arm(aim_chain, aim_chain_fmu, ur5_resources):
    spec = paper_spec()
    rigid2 = aim_chain.RigidBodyRegressor(aim_chain.arm_model(spec, str(PAPER_URDF)))
    two = aim_chain.ArmManifoldController(rigid2, aim_chain_fmu.aim_defaults(spec, aim_chain.nominal_theta(rigid2, spec)))
    six_spec = ur5_spec()
    rigid6 = aim_chain.RigidBodyRegressor(aim_chain.arm_model(six_spec, str(UR5_URDF)))
    six = aim_chain.ArmManifoldController(rigid6, aim_chain_fmu.aim_defaults(six_spec, aim_chain.nominal_theta(rigid6, six_spec)))
    with pytest.raises(aim.StateError, match="2-joint arm"):
        six.set_state(json.loads(two.to_bytes()))



@pytest.mark.parametrize("robot", ["paper", "ur5", "panda"])
def test_catalogue_robots_make_controllers_that_run_from_their_defaults(aim_chain, aim_chain_fmu, tmp_path, robot):
    from cosim.robots import robot_spec, urdf_path

    spec, text = robot_spec(robot)
    (tmp_path / spec.urdf).write_text(text, encoding="utf-8")
    for cls in (composite_adapter(spec), aim_chain_fmu.aim_adapter(spec, urdf=str(urdf_path(robot)))):
        slave = start(cls, tmp_path)
        rows, _ = run(slave, spec.n, 0.0, 5, spec.offset, [f"tau[{i}]" for i in range(1, spec.n + 1)])
        assert all(math.isfinite(x) for row in rows for x in row)
    # from zero weights the composite controller's first torque is the PD law Kv r - Kf z' (Remark 2),
    # with the robot's default gains and reference, computed here
    gains = robot_gains(spec)
    q, dq, qf, dqf = measured(spec.n, 0.0, spec.offset)
    qd, dqd, _ = SineReference(tuple(spec.A), spec.omega, tuple(spec.offset)).evaluate(0.0)
    first = run(start(composite_adapter(spec), tmp_path), spec.n, 0.0, 1, spec.offset,
                [f"tau[{i}]" for i in range(1, spec.n + 1)])[0][0]
    for i in range(spec.n):
        r = (dqd[i] - dq[i]) + gains.Lambda[i] * (qd[i] - q[i])
        assert first[i] == pytest.approx(gains.Kv[i] * r - gains.Kf[i] * (dqf[i] - dq[i]), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("make", ["composite", "aim"])
def test_q_d_is_the_external_reference_input_when_it_is_on(make, ur5_composite, ur5_aim, ur5_resources):
    """With ``external_reference`` the outputs ``q_d[i]`` are the inputs ``qd[i]`` of the point, bit for bit,
    and ``e[i] = q_d[i] - q[i]``; without it they follow the internal reference, whatever ``qd`` says."""
    cls, resources = (ur5_composite, None) if make == "composite" else (ur5_aim, ur5_resources)
    on, off = start(cls, resources, {"external_reference": True}), start(cls, resources)
    q_d, e, qd = ([on._index[f"{s}[{i}]"] for i in range(1, 7)] for s in ("q_d", "e", "qd"))
    t = 0.0
    for _ in range(5):
        reference = [0.1 * i + math.sin(3.0 * t + i) / 7.0 for i in range(1, 7)]
        for slave in (on, off):
            q, _, _, _ = set_measured(slave, 6, t, UR5_HOME)
            slave.set_real(qd, reference)
        assert on.get_real(q_d) == reference
        assert on.get_real(e) == [r - a for r, a in zip(reference, q)]
        assert off.get_real(q_d) == list(off.ctrl._reference.evaluate(t)[0]) != reference
        for slave in (on, off):
            assert slave.do_step(t, H) is True
        t += H
    assert_no_error(on)
    assert_no_error(off)
