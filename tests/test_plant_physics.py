"""Physics of the flexible-joint arm: the rigid-body terms, friction (3) and
the hybrid stick/slip integrator of :class:`plant_fmu.model.FlexibleJointArm`.

Everything here runs in-process on the plain-Python model, so the file is
fast; the FMU wrapping of the same model is tested in ``test_plant_fmu.py``.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_fmu.dynamics import (ArmParameters, coriolis, gravity, inertia_constants, mass_matrix,
                                potential_energy, total_energy)
from plant_fmu.friction import breakaway, friction, slip_magnitude
from plant_fmu.model import DEFAULT_INTERNAL_STEP, FlexibleJointArm

H = 1e-3  # communication step of the project's experiments [s]
FRICTIONLESS = dict(alpha0=(0.0, 0.0), alpha1=(0.0, 0.0), alpha2=(0.0, 0.0))


def energy(arm: FlexibleJointArm) -> float:
    """Total energy of the arm's current state.

    Parameters
    ----------
    arm : FlexibleJointArm

    Returns
    -------
    float
        :func:`plant_fmu.dynamics.total_energy` of ``arm.x`` [J].
    """
    return total_energy(arm.params, arm.q, arm.dq, arm.qf, arm.dqf)


def simulate(arm: FlexibleJointArm, torque, steps: int, record_modes: bool = False):
    """Step ``arm`` over ``steps`` communication steps of ``H`` with open-loop torques.

    Parameters
    ----------
    arm : FlexibleJointArm
    torque : callable
        ``torque(k) -> (tau1, tau2)``, held over step ``k`` (from ``t = k H``).
    steps : int
    record_modes : bool
        Also return the friction modes after every step.

    Returns
    -------
    x : ndarray, shape (steps + 1, 8)
        The state at ``t = 0, H, ..., steps H``.
    modes : ndarray of int, shape (steps + 1, 2)
        Only when ``record_modes``.
    """
    xs, modes = [list(arm.x)], [list(arm.modes)]
    for k in range(steps):
        arm.step(k * H, H, torque(k))
        xs.append(list(arm.x))
        if record_modes:
            modes.append(list(arm.modes))
    return (np.array(xs), np.array(modes)) if record_modes else np.array(xs)


def _params_grid():
    """Default parameters and every +-20 % combination of link lengths and masses."""
    base = ArmParameters()
    out = []
    for f in itertools.product((0.8, 1.0, 1.2), repeat=4):
        out.append(base.replace(l=(base.l[0] * f[0], base.l[1] * f[1]), m=(base.m[0] * f[2], base.m[1] * f[3])))
    return out


PARAMS_GRID = _params_grid()
Q_GRID = [(q1, q2) for q1 in np.linspace(-math.pi, math.pi, 9) for q2 in np.linspace(-math.pi, math.pi, 25)]


# ----------------------------------------------------------- rigid-body terms
def test_mass_matrix_symmetric_positive_definite():
    for p in PARAMS_GRID:
        for q in Q_GRID:
            M = np.array(mass_matrix(p, q))
            assert M[0, 1] == M[1, 0]
            # Cholesky succeeds only for a positive definite matrix.
            np.linalg.cholesky(M)
            assert np.linalg.eigvalsh(M).min() > 1e-3


def test_mass_matrix_matches_lumped_constants():
    p = ArmParameters()
    a, b, c, d, e = inertia_constants(p)
    # a = 1 * 2.3 + 1 * 3.1, b = 2 * 2.3, c = 2.3, d = 3.1 * 9.8, e = 2.3 * 9.8
    assert (a, b, c, d, e) == pytest.approx((5.4, 4.6, 2.3, 30.38, 22.54), rel=1e-15)
    M = mass_matrix(p, (0.7, math.pi / 2))
    assert np.allclose(M, [[5.4, 2.3], [2.3, 2.3]], rtol=0, atol=1e-15)


def _mdot_analytic(p, q, dq):
    """Time derivative of ``M(q)`` along ``dq``; M depends on ``q2`` only.

    Parameters
    ----------
    p : ArmParameters
    q, dq : (2,) sequence of float

    Returns
    -------
    ndarray, shape (2, 2)
    """
    _, b, _, _, _ = inertia_constants(p)
    s = math.sin(q[1]) * dq[1]
    return np.array([[-b * s, -0.5 * b * s], [-0.5 * b * s, 0.0]])


def _mdot_numeric(p, q, dq, h=1e-6):
    """Central difference of ``M(q + s dq)`` in ``s`` at ``s = 0``.

    Parameters
    ----------
    p : ArmParameters
    q, dq : (2,) array of float
    h : float
        Difference step.

    Returns
    -------
    ndarray, shape (2, 2)
    """
    plus = np.array(mass_matrix(p, q + h * dq))
    minus = np.array(mass_matrix(p, q - h * dq))
    return (plus - minus) / (2.0 * h)


def test_property3_skew_symmetry():
    rng = np.random.default_rng(3)
    for p in (ArmParameters(), PARAMS_GRID[0], PARAMS_GRID[-1]):
        for _ in range(200):
            q = rng.uniform(-math.pi, math.pi, 2)
            dq = rng.normal(0.0, 3.0, 2)
            Vm = np.array(coriolis(p, q, dq))
            Md = _mdot_analytic(p, q, dq)
            # The finite difference checks the analytic derivative itself.
            np.testing.assert_allclose(_mdot_numeric(p, q, dq), Md, rtol=0, atol=1e-7)
            N = Md - 2.0 * Vm
            np.testing.assert_allclose(N + N.T, 0.0, atol=1e-9)
            Nn = _mdot_numeric(p, q, dq) - 2.0 * Vm
            np.testing.assert_allclose(Nn + Nn.T, 0.0, atol=1e-7)
            for _ in range(3):
                x = rng.normal(size=2)
                assert abs(x @ N @ x) <= 1e-9 * (1.0 + x @ x)


def test_gravity_is_gradient_of_potential():
    h = 1e-6
    for p in (ArmParameters(), PARAMS_GRID[0], PARAMS_GRID[-1]):
        for q in Q_GRID[::7]:
            G = gravity(p, q)
            for i in (0, 1):
                qp, qm = list(q), list(q)
                qp[i] += h
                qm[i] -= h
                grad = (potential_energy(p, qp) - potential_energy(p, qm)) / (2.0 * h)
                assert grad == pytest.approx(G[i], abs=1e-7)


def test_gravity_corrected_first_row():
    """Row 1 carries e cos(q1 + q2) (docs/model.md, decision "gravity"), not the paper's e cos q2."""
    p = ArmParameters()
    _, _, _, d, e = inertia_constants(p)
    q = (0.4, 0.9)
    assert gravity(p, q)[0] == pytest.approx(d * math.cos(0.4) + e * math.cos(1.3), rel=1e-15)
    assert gravity(p, q)[0] != pytest.approx(d * math.cos(0.4) + e * math.cos(0.9), rel=1e-3)


# ------------------------------------------------------------------- friction
def test_friction_values_by_hand():
    p = ArmParameters()
    # Joint 1 at 0.1 rad/s: 35 + 1.1 e^-5 + 0.9 (1 - e^-6.5); joint 2 at -0.2 rad/s:
    # -(38 + 1.0 e^-11 + 0.95 (1 - e^-12)).
    f1 = 35.0 + 1.1 * 0.006737946999085467 + 0.9 * (1.0 - 0.0015034391929775724)
    f2 = -(38.0 + 1.0 * 1.670170079024566e-05 + 0.95 * (1.0 - 6.14421235332821e-06))
    F = friction(p, (0.1, -0.2))
    assert F[0] == pytest.approx(f1, rel=1e-14)
    assert F[1] == pytest.approx(f2, rel=1e-14)
    assert F[0] == pytest.approx(35.9061, abs=1e-4)
    assert F[1] == pytest.approx(-38.950011, abs=1e-6)
    # Breakaway (v -> 0+) and the high-speed limit.
    assert breakaway(p, 0) == pytest.approx(36.1) and breakaway(p, 1) == pytest.approx(39.0)
    assert slip_magnitude(p, 0, 0.0) == pytest.approx(36.1, rel=1e-15)
    assert slip_magnitude(p, 1, 0.0) == pytest.approx(39.0, rel=1e-15)
    assert slip_magnitude(p, 0, 1e3) == pytest.approx(35.9, rel=1e-15)
    assert slip_magnitude(p, 1, 1e3) == pytest.approx(38.95, rel=1e-15)
    # sgn(0) = 0: the set-valued case is the integrator's business.
    assert friction(p, (0.0, 0.0)) == (0.0, 0.0)


def test_friction_odd_and_opposes_motion():
    p = ArmParameters()
    for v1, v2 in itertools.product(np.concatenate([-np.logspace(-8, 2, 21), np.logspace(-8, 2, 21)]), repeat=2):
        F = friction(p, (v1, v2))
        Fm = friction(p, (-v1, -v2))
        assert Fm == (-F[0], -F[1])
        assert F[0] * v1 > 0.0 and F[1] * v2 > 0.0
        # alpha0 <= |F| <= alpha0 + alpha1 + alpha2 (joint 1 rises slightly above
        # breakaway just after it, since alpha2 beta2 > alpha1 beta1 there).
        assert 35.0 <= abs(F[0]) <= 37.0 and 38.0 <= abs(F[1]) <= 39.95


# --------------------------------------------------------------------- energy
def test_energy_conserved_without_losses():
    p = ArmParameters().replace(B=(0.0, 0.0), **FRICTIONLESS)
    arm = FlexibleJointArm(p, q0=(0.3, 0.2))
    assert arm.internal_step == DEFAULT_INTERNAL_STEP
    E0 = energy(arm)
    x = simulate(arm, lambda k: (0.0, 0.0), 10000)
    E = np.array([total_energy(p, s[0:2], s[2:4], s[4:6], s[6:8]) for s in x])
    drift = np.abs(E - E0).max() / abs(E0)
    assert drift < 1e-8, drift
    # The arm really swings (otherwise conservation would be trivial).
    assert np.ptp(x[:, 0]) > 1.0 and np.abs(x[:, 2]).max() > 1.0


@pytest.mark.parametrize("q0, qf0", [((0.3, 0.2), (0.3, 0.2)), ((0.3, 0.2), (1.0, -0.5)),
                                      ((-1.2, 1.5), (0.5, 0.0))])
def test_energy_never_increases_with_friction_and_damping(q0, qf0):
    p = ArmParameters()
    arm = FlexibleJointArm(p, q0=q0, qf0=qf0)
    x = simulate(arm, lambda k: (0.0, 0.0), 10000)
    E = np.array([total_energy(p, s[0:2], s[2:4], s[4:6], s[6:8]) for s in x])
    assert np.diff(E).max() <= 1e-9
    # Friction and damping really removed energy: the run was not at rest.
    assert E[0] - E[-1] > 1.0


def test_energy_balance_under_torque():
    """dE/dt = qf'^T tau - qf'^T B qf' without friction: E changes by the work done."""
    p = ArmParameters().replace(**FRICTIONLESS)
    arm = FlexibleJointArm(p, q0=(-1.2, 0.3))
    tau = (4.0, -2.0)
    E0 = energy(arm)
    work = dissipated = 0.0
    # The trapezoidal rule on a fine grid resolves the 110 rad/s motor mode.
    h = 1e-4
    w_prev = arm.dqf
    for k in range(5000):
        arm.step(k * h, h, tau)
        w = arm.dqf
        work += 0.5 * h * sum(tau[i] * (w_prev[i] + w[i]) for i in (0, 1))
        dissipated += 0.5 * h * sum(p.B[i] * (w_prev[i] ** 2 + w[i] ** 2) for i in (0, 1))
        w_prev = w
    assert energy(arm) - E0 == pytest.approx(work - dissipated, rel=1e-4, abs=1e-5)


# ---------------------------------------------------------------------- stick
@pytest.mark.parametrize("q_hold, delta", [((math.pi / 2, 0.0), (0.0, 0.0)),
                                           ((math.pi / 2 - 0.3, 0.2), (0.0, 0.0)),
                                           ((0.3, 0.2), (15.0, -15.0)),
                                           ((-2.0, 1.0), (-12.0, 14.0))])
def test_static_friction_holds_the_arm(q_hold, delta):
    """Where static friction exceeds what gravity and the spring ask for, the links do not move.

    The motor starts with its spring balancing gravity and then gets a torque
    ``G + delta``: the motor moves to a new equilibrium and friction must hold
    ``delta`` (plus the motor's damped overshoot, below twice ``delta``).
    At (0.3, 0.2) gravity alone (48.8 N.m) exceeds the breakaway torque of
    joint 1, so without the spring's help the arm would fall.
    """
    p = ArmParameters()
    G = gravity(p, q_hold)
    assert all(2 * abs(delta[i]) < breakaway(p, i) for i in (0, 1))
    qf0 = (q_hold[0] + G[0] / p.K[0], q_hold[1] + G[1] / p.K[1])
    arm = FlexibleJointArm(p, q0=q_hold, qf0=qf0)
    tau = (G[0] + delta[0], G[1] + delta[1])
    x, modes = simulate(arm, lambda k: tau, 10000, record_modes=True)
    assert np.abs(x[:, 0:2] - np.array(q_hold)).max() < 1e-3
    # The model holds a stuck joint exactly, not just approximately.
    assert (x[:, 0:2] == np.array(q_hold)).all()
    assert (x[:, 2:4] == 0.0).all()
    assert (modes == 0).all()
    # The spring really carries the extra torque that friction resists.
    spring = np.array(p.K) * (x[-1, 4:6] - x[-1, 0:2])
    np.testing.assert_allclose(spring, tau, atol=1e-3)


def test_arm_breaks_away_beyond_static_friction():
    """Counter-check of the holding test: the same set-up with an excess over breakaway moves."""
    p = ArmParameters()
    q_hold = (0.3, 0.2)
    G = gravity(p, q_hold)
    qf0 = (q_hold[0] + G[0] / p.K[0], q_hold[1] + G[1] / p.K[1])
    arm = FlexibleJointArm(p, q0=q_hold, qf0=qf0)
    tau = (G[0] + 40.0, G[1])
    x, modes = simulate(arm, lambda k: tau, 500, record_modes=True)
    assert x[-1, 0] - q_hold[0] > 1e-2
    assert 1 in modes[:, 0]


# ----------------------------------------------------------------- stick/slip
def _sinusoid(k):
    """Open-loop torque that makes both joints slide, stop and reverse.

    Parameters
    ----------
    k : int
        Communication step index (time ``k H``).

    Returns
    -------
    tuple of float
    """
    t = k * H
    return (45.0 * math.sin(2 * math.pi * 0.4 * t), 45.0 * math.sin(2 * math.pi * 0.55 * t + 1.0))


def test_stick_slip_converges_when_internal_step_halved():
    p = ArmParameters()
    q0 = (math.pi / 2, 0.0)
    coarse, modes = simulate(FlexibleJointArm(p, q0=q0), _sinusoid, 10000, record_modes=True)
    fine = simulate(FlexibleJointArm(p, internal_step=DEFAULT_INTERNAL_STEP / 2, q0=q0), _sinusoid, 10000)
    for j in (0, 1):
        m = modes[:, j]
        # Several stick/slip switches in both directions, and stuck for part of the run.
        assert np.count_nonzero(np.diff(m)) >= 10
        assert {-1, 0, 1} <= set(m.tolist())
        assert 0.05 < np.mean(m == 0) < 0.95
        # While stuck the joint is exactly at rest.
        assert (coarse[m == 0, 2 + j] == 0.0).all()
    diff = np.abs(coarse[:, 0:2] - fine[:, 0:2]).max()
    assert diff < 1e-4, diff


# -------------------------------------------------------- against solve_ivp
def _smooth_torque(tau_hold):
    """Small torque around ``tau_hold`` sampled every ``H`` (held between samples).

    Parameters
    ----------
    tau_hold : (2,) sequence of float
        Static torque that balances gravity at the start posture.

    Returns
    -------
    callable
        ``torque(k) -> (tau1, tau2)``.
    """
    def torque(k):
        t = k * H
        step = 0.5 if (k // 1500) % 2 else 0.0
        return (tau_hold[0] + 1.0 * math.sin(2 * math.pi * 0.7 * t) + step,
                tau_hold[1] + 0.7 * math.sin(2 * math.pi * 1.3 * t + 0.4))
    return torque


def test_frictionless_arm_matches_solve_ivp():
    p = ArmParameters().replace(**FRICTIONLESS)
    q_star = (-1.2, 0.3)
    G = gravity(p, q_star)
    qf0 = (q_star[0] + G[0] / p.K[0], q_star[1] + G[1] / p.K[1])
    torque = _smooth_torque(G)
    n = 10000
    x_arm = simulate(FlexibleJointArm(p, q0=q_star, qf0=qf0), torque, n)

    ref = FlexibleJointArm(p, q0=q_star, qf0=qf0)
    y = np.array(ref.x)
    ys = [y]
    for k in range(n):
        u = torque(k)
        # Each communication interval separately: the held torque is smooth inside it.
        sol = solve_ivp(lambda t, s: ref.derivative(s, u, (0.0, 0.0)), (k * H, (k + 1) * H), y,
                        method="DOP853", rtol=1e-10, atol=1e-13)
        assert sol.success
        y = sol.y[:, -1]
        ys.append(y)
    ys = np.array(ys)
    err = np.abs(x_arm[:, 0:2] - ys[:, 0:2]).max()
    assert err < 1e-6, err
    # Moderate motion around the posture, away from the chaotic large swings:
    # a tiny change of the start posture stays tiny over the 10 s.
    assert np.abs(x_arm[:, 0:2] - np.array(q_star)).max() < 0.5
    nudged = simulate(FlexibleJointArm(p, q0=(q_star[0] + 1e-8, q_star[1]), qf0=qf0), torque, n)
    assert np.abs(nudged[:, 0:2] - x_arm[:, 0:2]).max() < 1e-7


# --------------------------------------------------------------- parameters
@pytest.mark.parametrize("changes, label", [
    (dict(m=(-1.0, 2.3)), "m[1] = -1.0"),
    (dict(m=(0.8, 0.0)), "m[2] = 0.0"),
    (dict(K=(0.0, 100.0)), "K[1] = 0.0"),
    (dict(J=(0.01, -1.0)), "J[2] = -1.0"),
    (dict(l=(math.nan, 1.0)), "l[1] = nan"),
    (dict(g0=math.nan), "g0 = nan"),
    (dict(K=(100.0, math.inf)), "K[2] = inf"),
    (dict(B=(-0.1, 0.1)), "B[1] = -0.1"),
    (dict(alpha0=(35.0, -1.0)), "alpha0[2] = -1.0"),
])
def test_bad_parameters_are_named(changes, label):
    bad = ArmParameters().replace(**changes)
    with pytest.raises(ValueError, match=label.replace("[", r"\[").replace("]", r"\]")):
        bad.validate()
    with pytest.raises(ValueError, match=label.replace("[", r"\[").replace("]", r"\]")):
        FlexibleJointArm(bad)


def test_every_problem_is_reported_and_defaults_are_valid():
    assert ArmParameters().problems() == []
    assert ArmParameters().validate() == ArmParameters()
    bad = ArmParameters().replace(m=(-1.0, 2.3), K=(100.0, 0.0))
    with pytest.raises(ValueError) as info:
        bad.validate()
    assert "m[1] = -1.0" in str(info.value) and "K[2] = 0.0" in str(info.value)


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
def test_bad_internal_step_rejected(h):
    with pytest.raises(ValueError, match="internal_step"):
        FlexibleJointArm(ArmParameters(), internal_step=h)


def test_integrator_is_sixth_order():
    # over a fixed 4 ms from a moving state (friction off, so the field is
    # smooth), halving the sub-step must cut the error by about 2^6 = 64
    p = ArmParameters(alpha0=(0.0, 0.0), alpha1=(0.0, 0.0), alpha2=(0.0, 0.0))
    arm = FlexibleJointArm(p)
    x0 = [0.3, -0.5, 1.2, -0.8, 0.35, -0.45, 3.0, -2.0]
    u = (20.0, -10.0, 0.0, 0.0)

    def integrate(n):
        x = list(x0)
        for _ in range(n):
            x = arm._rk6(x, 4e-3 / n, u, (1, 1))
        return x

    ref = integrate(256)
    errors = [max(abs(a - b) for a, b in zip(integrate(n), ref)) for n in (1, 2, 4)]
    assert errors[0] / errors[1] > 40 and errors[1] / errors[2] > 40, errors
