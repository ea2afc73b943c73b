"""The plants' sub-step rule and their two arithmetic paths (compiled kernels and pure Python).

The compiled kernels (numba, the ``fast`` extra) must reproduce the
pure-Python path to rounding; without numba the plants must fall back to it
and refuse a request for the kernels by name.
"""
from __future__ import annotations

import cmath
import math
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.fmi import jit
from cosim.robots import robot_spec
from plant_fmu.dynamics import ArmParameters
from plant_fmu.integrator import (ERROR_CONSTANT, GROWTH_CONSTANT, GROWTH_RATE, STEP_ERROR, amplification,
                                  compiled_kernels, max_omega_h, substep_bound, substep_count)
from plant_fmu.model import FlexibleJointArm
from plant_fmu.chain import FlexibleJointChain, JointParameters
from plant_fmu.rigid_body import RigidBodyArm

H = 1e-3
HAVE_NUMBA = jit.numba_available()


def _chain(robot, friction=True, compiled=None):
    spec, text = robot_spec(robot)
    p = JointParameters.of(spec)
    if not friction:
        zero = (0.0,) * spec.n
        p = JointParameters(K=p.K, J=p.J, B=p.B, alpha0=zero, alpha1=zero, beta1=p.beta1, alpha2=zero,
                            beta2=p.beta2)
    arm = RigidBodyArm(text, spec.joints, spec.locked, spec.g0)
    return spec, FlexibleJointChain(arm, p, spec.q0, spec.qf0, lower=spec.lower, upper=spec.upper,
                                    compiled=compiled)


def _wiggle(spec, amplitude):
    hold = [float(k * (f - q)) for k, f, q in zip(spec.K, spec.qf0, spec.q0)]
    return lambda t: [h + amplitude * math.sin(5.0 * t + i) for i, h in enumerate(hold)]


def _stick_slip(t):
    return (60.0 * math.sin(3.0 * t) + 10.0, 45.0 * math.cos(2.6 * t))


# ------------------------------------------------------------- the sub-step rule
def test_error_and_growth_constants_are_those_of_the_tableau():
    for y in (0.1, 0.2):
        r = amplification(y)
        assert abs(r - cmath.exp(1j * y)) / y ** 7 == pytest.approx(ERROR_CONSTANT, rel=1e-2)
        assert (abs(r) - 1.0) / y ** 8 == pytest.approx(GROWTH_CONSTANT, rel=1e-2)
    # no stable interval on the imaginary axis: a lightly damped mode grows at any step
    assert all(abs(amplification(y)) > 1.0 for y in (0.05, 0.3, 0.6, 1.0))
    assert abs(amplification(1.15)) - 1.0 == pytest.approx(1.567e-3, rel=1e-3)
    # the leading terms the rule uses are on the safe side where the rule operates
    for y in (0.1, 0.3, 0.6):
        assert abs(amplification(y) - cmath.exp(1j * y)) <= ERROR_CONSTANT * y ** 7
        assert abs(amplification(y)) - 1.0 <= GROWTH_CONSTANT * y ** 8


def test_rule_meets_its_error_and_growth_targets():
    for lam in (10.0, 461.0, 1149.0, 1e6, 1e8):
        y = max_omega_h(lam)
        assert abs(amplification(y) - cmath.exp(1j * y)) <= STEP_ERROR * (1 + 1e-12)
        assert lam * (abs(amplification(y)) - 1.0) / y <= GROWTH_RATE * (1 + 1e-12)
    assert max_omega_h(1e3) == pytest.approx(0.1474, abs=1e-4)  # the accuracy term decides
    assert max_omega_h(1e8) < 0.12 < max_omega_h(1e7)  # the growth term decides for very fast modes
    assert substep_bound(1e12, 1e-3) == 1e-6  # never below the minimum sub-step
    assert substep_bound(100.0, 5e-4) == 5e-4  # internal_step caps it


@pytest.mark.parametrize("K, count", [(100.0, 1), (300.0, 2)])
def test_two_link_substep_counts(K, count):
    arm = FlexibleJointArm(ArmParameters().replace(K=(K, K)))
    assert substep_count(H, arm.max_substep) == count


@pytest.mark.parametrize("robot, omega, count", [("ur5", 461.0, 4), ("panda", 1149.0, 8)])
def test_robot_substep_counts(robot, omega, count):
    _, chain = _chain(robot)
    assert chain.omega == pytest.approx(omega, abs=1.0)
    assert substep_count(H, chain.max_substep) == count


def test_fast_links_get_more_substeps_from_the_coriolis_rate():
    # counted on the pure path, whose every sub-step is a call of _rk6; the compiled
    # path must end where it does
    arm = FlexibleJointArm(ArmParameters(), compiled=False)
    fast = FlexibleJointArm(ArmParameters(), compiled=HAVE_NUMBA)
    for a in (arm, fast):
        a.x[2:4] = [20.0, -20.0]  # 40 rad/s of link speed: the Coriolis rate exceeds omega
        a.modes = [1, -1]
    rate = arm._speed_gain * 40.0
    assert rate > arm.omega
    calls = []
    original = arm._rk6

    def counted(x, h, u, modes):
        calls.append(h)
        return original(x, h, u, modes)

    arm._rk6 = counted
    arm.advance(H, (0.0, 0.0))
    assert len(calls) >= substep_count(H, substep_bound(rate, H)) > 1
    fast.advance(H, (0.0, 0.0))
    assert max(abs(u - v) for u, v in zip(fast.x, arm.x)) <= 1e-12


@pytest.mark.parametrize("compiled", [False, True])
def test_ur5_within_1e6_of_solve_ivp_without_friction(compiled):
    """0.5 s of the wiggled UR5, each held-input interval integrated by DOP853 on Pinocchio's field."""
    if compiled and not HAVE_NUMBA:
        pytest.skip("the compiled kernels need numba (the fast extra)")
    spec, chain = _chain("ur5", friction=False, compiled=compiled)
    _, ref = _chain("ur5", friction=False, compiled=False)
    torque = _wiggle(spec, 3.0)
    n, y, worst = spec.n, ref.x.copy(), 0.0
    zero = [0.0] * n
    for k in range(500):
        u = torque(k * H)
        chain.step(k * H, H, u)
        sol = solve_ivp(lambda t, s: ref.derivative(s, u, zero), (k * H, (k + 1) * H), y, method="DOP853",
                        rtol=1e-11, atol=1e-13)
        assert sol.success
        y = sol.y[:, -1]
        worst = max(worst, float(np.abs(chain.x[:n] - y[:n]).max()))
    assert np.abs(chain.x[:n] - spec.q0).max() > 1e-4  # it moved
    assert worst < 1e-6, worst


# ------------------------------------------------- compiled and pure-Python paths
def test_flexcosim_numba_0_selects_the_pure_python_path(monkeypatch):
    monkeypatch.setenv("FLEXCOSIM_NUMBA", "0")
    assert compiled_kernels() is None
    assert FlexibleJointArm().compiled is False
    assert compiled_kernels(compiled=False) is None
    with pytest.raises(ImportError, match="FLEXCOSIM_NUMBA unset or 1"):
        compiled_kernels(compiled=True)


def test_without_numba_a_request_for_kernels_names_the_extra(monkeypatch):
    monkeypatch.setenv("FLEXCOSIM_NUMBA", "1")
    if HAVE_NUMBA:
        assert compiled_kernels(compiled=True) is compiled_kernels()  # one module per process
        assert FlexibleJointArm().compiled is True
    else:
        assert compiled_kernels() is None
        with pytest.raises(ImportError, match=r"flexjoint-cosim\[fast\]"):
            FlexibleJointArm(compiled=True)


@pytest.mark.parametrize("path", ["plant_fmu/_plant_kernels.py", "controller_fmu/_composite_kernels.py"])
def test_kernel_modules_are_plain_python_without_numba(monkeypatch, path):
    """Imported as part of their package, the kernels need no numba: their functions are plain Python."""
    import importlib.util
    import types
    from pathlib import Path

    monkeypatch.setitem(sys.modules, "numba", None)  # `import numba` now raises ImportError
    source = Path(__file__).resolve().parents[1] / path
    spec = importlib.util.spec_from_file_location("kernels_without_numba", source)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    functions = [v for v in vars(module).values() if isinstance(v, types.FunctionType)]
    assert functions and all(f.__module__ == "kernels_without_numba" for f in functions)


def test_two_link_plain_path_calls_the_kernels_equations():
    """The pure-Python derivative is :func:`two_link_rates` itself (one copy of the equations)."""
    from plant_fmu import _plant_kernels

    arm = FlexibleJointArm(compiled=False)
    x = [0.3, -0.4, 0.5, -0.6, 0.31, -0.41, 0.7, 0.8]
    for modes in ((1, 1), (1, 0), (0, -1), (0, 0)):
        fr = tuple(bool(m) and arm._sliding_friction[i] for i, m in enumerate(modes))
        expected = _plant_kernels.two_link_rates(arm._const, 1.5, -2.0, 0.25, -0.5, *modes, *fr, *x)
        assert arm.derivative(x, (1.5, -2.0), (0.25, -0.5), modes) == list(expected)


def _two_link_paths(params, torque, steps):
    runs = []
    for compiled in (False, HAVE_NUMBA):
        arm = FlexibleJointArm(params, compiled=compiled)
        rows, modes = [], []
        for k in range(steps):
            arm.step(k * H, H, torque(k * H))
            rows.append(list(arm.x))
            modes.append(list(arm.modes))
        runs.append((np.array(rows), modes))
    return runs


@pytest.mark.parametrize("friction", [True, False])
def test_two_link_compiled_step_equals_pure_python(monkeypatch, friction):
    monkeypatch.setenv("FLEXCOSIM_NUMBA", "1")
    p = ArmParameters()
    if not friction:
        p = p.replace(alpha0=(0.0, 0.0), alpha1=(0.0, 0.0), alpha2=(0.0, 0.0))
    (pure, pure_modes), (fast, fast_modes) = _two_link_paths(p, _stick_slip, 2000)
    assert fast_modes == pure_modes
    diff = np.abs(fast - pure)
    assert diff[:, [0, 1, 4, 5]].max() <= 1e-12  # the angles
    # rounding grows over 2 s of free swinging: the rates agree to 1e-12 of their size
    assert (diff.max(axis=0) <= 1e-12 * np.maximum(1.0, np.abs(pure).max(axis=0))).all()
    if friction:
        assert sum(a != b for a, b in zip(pure_modes, pure_modes[1:])) > 3  # it stuck and slipped


def test_two_link_single_step_equal_to_1e_12_in_every_mode(monkeypatch):
    monkeypatch.setenv("FLEXCOSIM_NUMBA", "1")
    pure = FlexibleJointArm(compiled=False)
    fast = FlexibleJointArm(compiled=HAVE_NUMBA)
    x = [0.3, -0.7, 1.2, -2.1, 0.31, -0.69, 3.0, 1.0]
    for modes in ((1, 1), (-1, 1), (0, 1), (1, 0), (0, 0), (-1, -1)):
        a = pure._rk6(x, H, (3.0, -2.0, 0.5, 0.1), modes)
        b = fast._rk6(x, H, (3.0, -2.0, 0.5, 0.1), modes)
        assert max(abs(u - v) for u, v in zip(a, b)) <= 1e-12, modes


@pytest.mark.parametrize("robot, steps", [("ur5", 150), ("panda", 60)])
def test_chain_compiled_step_equals_pure_python(monkeypatch, robot, steps):
    """With stick and slip (the wiggle is above breakaway on some joints) and stuck-joint fields."""
    monkeypatch.setenv("FLEXCOSIM_NUMBA", "1")
    spec, pure = _chain(robot, compiled=False)
    _, fast = _chain(robot, compiled=HAVE_NUMBA)
    torque = _wiggle(spec, 8.0)
    stuck_seen = False
    for k in range(steps):
        pure.step(k * H, H, torque(k * H))
        fast.step(k * H, H, torque(k * H))
        assert fast.modes == pure.modes, k
        stuck_seen = stuck_seen or 0 in pure.modes
        diff = np.abs(fast.x - pure.x)
        assert max(diff[:spec.n].max(), diff[2 * spec.n:3 * spec.n].max()) <= 1e-12, k  # the angles
        assert diff.max() <= 1e-12 * max(1.0, np.abs(pure.x).max()), k
    assert stuck_seen
    assert np.abs(pure.q - spec.q0).max() > 1e-6  # it moved
    x = pure.x + 0.01
    u = tuple(torque(0.0)) + (0.5,) * spec.n
    for modes in ((1,) * spec.n, (0,) + (1,) * (spec.n - 1), (0, 1, 0) + (-1,) * (spec.n - 3)):
        # a stuck joint is at rest (the plant sticks only joints at rest); the pure path
        # holds it at the angle its field was made for, the compiled one at the stage's
        x = x.copy()
        x[[spec.n + i for i, m in enumerate(modes) if m == 0]] = 0.0
        a = pure._rk6(x, H, pure._field(u, modes, x))
        b = fast._rk6(x, H, fast._field(u, modes, x))
        assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(a).max()), modes


@pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled kernels need numba (the fast extra)")
@pytest.mark.parametrize("robot", ["paper", "ur5", "panda"])
def test_compiled_rigid_body_algorithms_equal_pinocchio(robot):
    """ABA (with held joints, against Pinocchio's reduced model) and RNEA on random states, with a payload."""
    import pinocchio as pin

    kernels = compiled_kernels(compiled=True)
    spec, text = robot_spec(robot)
    arm = RigidBodyArm(text, spec.joints, spec.locked, spec.g0, payload=1.5)
    geo, inertia, grav = arm.chain_arrays()
    n = arm.n
    ws = np.zeros((n, 6, kernels.WS_COLUMNS))
    rng = np.random.default_rng(7)
    for trial in range(60):
        q, v, tau = rng.normal(size=n) * 2.0, rng.normal(size=n) * 3.0, rng.normal(size=n) * 20.0
        held = sorted(rng.choice(n, size=trial % n, replace=False).tolist())
        v[held] = 0.0
        locked = np.array([i in held for i in range(n)], dtype=np.int64)
        out = np.empty(n)
        kernels.chain_aba(geo, inertia, grav, locked, q, v, tau, out, ws)
        expected = np.zeros(n)
        free = [i for i in range(n) if i not in held]
        model = arm.model
        if held:
            model = pin.buildReducedModel(arm.model, [i + 1 for i in held], q)
            model.gravity = arm.model.gravity
        expected[free] = pin.aba(model, model.createData(), q[free], v[free], tau[free])
        assert np.abs(out - expected).max() <= 1e-12 * max(1.0, np.abs(expected).max()), (trial, held)
        assert (out[held] == 0.0).all()
        acc = rng.normal(size=n) * 5.0
        kernels.chain_rnea(geo, inertia, grav, q, v, acc, out, ws)
        expected = pin.rnea(arm.model, arm.data, q, v, acc)
        assert np.abs(out - expected).max() <= 1e-12 * max(1.0, np.abs(expected).max()), trial
