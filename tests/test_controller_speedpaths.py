"""The composite controller's compiled kernels against its numpy path.

The numpy path is the reference (it is what runs without numba or with ``FLEXCOSIM_NUMBA=0``);
the kernels must give the same torque and adaptation to 1e-12 when both are fed
the same inputs, with every robust law switched on, and must not compile again
for a second controller.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu import composite
from controller_fmu.composite import CompositeNNController, CompositeParams, TUNED
from cosim.fmi import jit
from plant_fmu.dynamics import ArmParameters
from plant_fmu.model import FlexibleJointArm

pytestmark = pytest.mark.fast

CASES = {
    "nominal": CompositeParams(),
    "robust": CompositeParams().replace(sigma_mod=0.05, M0=0.1, M1=0.05, r_dead=0.02),
    "tuned": CompositeParams().replace(**TUNED),
    "rigid": CompositeParams.preset("rigid"),
    # the composite adaptation and the lag normalisation, on the dead-zone's slower clock
    "lag": CompositeParams().replace(tau_lag=20.0, k_pred=0.01, r_dead=0.02, M0=0.1),
}
H = 1e-3


def _pair(monkeypatch, params):
    monkeypatch.setenv(jit.ENV, "0")
    plain = CompositeNNController(params)
    monkeypatch.setenv(jit.ENV, "1")
    fast = CompositeNNController(params)
    assert plain._kernels is None and fast._kernels is not None
    return plain, fast


def _inputs(t, n):
    q = tuple(0.4 * math.sin(1.3 * t + i) for i in range(n))
    dq = tuple(0.5 * math.cos(1.3 * t + i) for i in range(n))
    qf = tuple(v + 0.01 * math.sin(40.0 * t) for v in q)
    dqf = tuple(v + 0.3 * math.cos(40.0 * t) for v in dq)
    return q, dq, qf, dqf


def _measured(arm):
    x = arm.x
    return x[0:2], x[2:4], x[4:6], x[6:8]


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_sample_and_advance_matches_the_numpy_path(monkeypatch, name):
    """Along a closed-loop run of the numpy path, the kernels from the same state give the same step."""
    params = CASES[name]
    plain, fast = _pair(monkeypatch, params)
    arm = FlexibleJointArm(ArmParameters())
    worst = {"tau": 0.0, "W": 0.0, "signals": 0.0}
    projected = False
    for k in range(2000):
        t = k * H
        fast.rollback(plain.checkpoint())
        a = plain.output(t, *_measured(arm))
        b = fast.output(t, *_measured(arm))
        worst["tau"] = max(worst["tau"], max(abs(x - y) for x, y in zip(a, b)))
        da, db = plain.diagnostics, fast.diagnostics
        for key in ("e", "r", "phi", "tau0", "tau1", "tauf"):
            worst["signals"] = max(worst["signals"], max(abs(x - y) for x, y in zip(da[key], db[key])))
        plain.advance(H)
        fast.advance(H)
        worst["W"] = max(worst["W"], float(np.max(np.abs(plain.W0 - fast.W0))),
                         float(np.max(np.abs(plain.W1 - fast.W1))))
        projected |= bool(params.M0) and np.linalg.norm(plain.W0) > 0.95 * params.M0
        arm.step(t, H, a)
    assert max(worst.values()) <= 1e-12, worst
    assert np.max(np.abs(fast.W0)) > 1e-3  # the weights moved: not a comparison of zeros
    if name == "robust":
        assert projected  # the projection acted, so its kernel was compared too


def test_a_closed_loop_run_on_the_kernels_follows_the_numpy_path(monkeypatch):
    """Each path in its own loop with the plant: the torques stay within 1e-12 N.m over 1 s."""
    plain, fast = _pair(monkeypatch, CompositeParams())
    arms = [FlexibleJointArm(ArmParameters()) for _ in range(2)]
    worst = 0.0
    for k in range(1000):
        t = k * H
        taus = []
        for ctrl, arm in zip((plain, fast), arms):
            tau = ctrl.output(t, *_measured(arm))
            ctrl.advance(H)
            arm.step(t, H, tau)
            taus.append(tau)
        worst = max(worst, max(abs(x - y) for x, y in zip(*taus)))
    assert worst <= 1e-12, worst
    assert max(abs(v) for v in taus[0]) > 1.0


def test_n_joint_kernels_with_an_offset_reference(monkeypatch):
    params = CompositeParams().replace(
        Lambda=(20.0, 20.0, 15.0), Kv=(50.0, 40.0, 30.0), Ku=(5.0, 5.0, 5.0), Kf=(3.0, 3.0, 2.0),
        K_nom=(100.0, 100.0, 80.0), A=(0.5, 0.4, 0.3), offset=(0.1, -0.2, 0.0))
    plain, fast = _pair(monkeypatch, params)
    worst = 0.0
    for k in range(200):
        t = k * H
        fast.rollback(plain.checkpoint())
        a = plain.output(t, *_inputs(t, 3))
        b = fast.output(t, *_inputs(t, 3))
        worst = max(worst, max(abs(x - y) for x, y in zip(a, b)))
        assert plain.diagnostics["e"] == fast.diagnostics["e"]  # the reference itself is exact
        plain.advance(H)
        fast.advance(H)
    assert worst <= 1e-12 and len(a) == 3


def test_state_round_trip_and_rollback_on_the_compiled_path(monkeypatch):
    plain, fast = _pair(monkeypatch, CASES["robust"])
    for k in range(50):
        fast.output(k * 1e-3, *_inputs(k * 1e-3, 2))
        fast.advance(1e-3)
    data = fast.to_bytes()
    again = CompositeNNController(CASES["robust"]).from_bytes(data)
    saved = fast.checkpoint()
    outs = []
    for ctrl in (fast, again):
        rows = []
        for k in range(50, 80):
            rows.append(ctrl.output(k * 1e-3, *_inputs(k * 1e-3, 2)))
            ctrl.advance(1e-3)
        outs.append(rows)
    assert outs[0] == outs[1]
    fast.rollback(saved)
    assert [fast.output(k * 1e-3, *_inputs(k * 1e-3, 2)) or fast.advance(1e-3) for k in range(50, 51)]
    assert fast.tau == outs[0][0]


def test_kernels_are_loaded_once_and_cached_outside_the_temporary_folder(monkeypatch, tmp_path):
    monkeypatch.setenv(jit.ENV, "1")
    first = composite.compiled_kernels()
    ctrl = CompositeNNController()
    ctrl.output(0.0, *_inputs(0.0, 2))
    ctrl.advance(1e-3)
    assert composite.compiled_kernels() is first and ctrl._kernels is first
    assert tmp_path not in jit.cache_dir().parents
    assert any(p.suffix == ".nbi" for p in (jit.cache_dir() / "__pycache__").iterdir())


def test_the_switch_reads_the_environment(monkeypatch):
    for value, wanted in (("0", False), ("1", True), ("off", False), ("yes", True)):
        monkeypatch.setenv(jit.ENV, value)
        assert jit.numba_wanted() is wanted
    monkeypatch.setenv(jit.ENV, "0")
    assert CompositeNNController()._kernels is None
    monkeypatch.delenv(jit.ENV)
    # unset: compiled when numba imports (it does here: it is in the test extras)
    assert jit.numba_wanted() is True
    assert CompositeNNController()._kernels is not None
