"""The lag normalisation of the adaptation (docs/model.md, section 3.9): its factor, that it is
the same law on a slower clock, and the FMU parameter."""
from __future__ import annotations

import numpy as np
import pytest

from controller_fmu.composite import CompositeNNController, CompositeParams, lag_scale

H = 1e-3
#: A state with a deflection, so that the spring torque lags the rigid law's demand.
STATE = (0.7, (0.3, -0.2), (0.1, 0.4), (0.35, -0.1), (0.0, 0.5))


def test_the_factor_halves_the_rate_at_a_lag_of_tau_lag():
    assert lag_scale((3.0, 4.0), 0.0) == 1.0                  # off
    assert lag_scale((3.0, 4.0), 5.0) == pytest.approx(0.5)   # |phi'| = 5 = tau_lag
    assert lag_scale((0.0, 0.0), 5.0) == 1.0
    lags = np.linspace(0.0, 1e3, 50)
    factors = [lag_scale((x, 0.0), 20.0) for x in lags]
    assert all(0.0 < f <= 1.0 for f in factors)
    assert all(a > b for a, b in zip(factors, factors[1:]))  # the more it lags, the slower


def _sampled(**settings) -> CompositeNNController:
    ctrl = CompositeNNController(CompositeParams(k=0.01, sigma_mod=0.1, hidden0=7, hidden1=5, **settings))
    rng = np.random.default_rng(5)
    state = ctrl.get_state()
    state["W0"] = rng.normal(0.0, 2.0, (7, 2)).tolist()
    state["W1"] = rng.normal(0.0, 1.0, (5, 2)).tolist()
    ctrl.set_state(state)
    ctrl.output(*STATE)
    return ctrl


def _lag() -> float:
    """|phi'| [N.m] of the sample of :func:`_sampled`."""
    return float(np.linalg.norm(_sampled()._sample["phi_rate"]))


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_a_step_with_the_normalisation_is_the_plain_laws_step_over_a_shorter_time(ratio):
    """Both networks' leaky laws, integrated exactly over ``kappa h`` with ``kappa`` the factor
    of the sample's lag: W0 and W1 land where the law without it lands after ``kappa h``; phi
    (not a weight) still moves over the whole step."""
    tau_lag = ratio * _lag()
    slow, plain = _sampled(tau_lag=tau_lag), _sampled()
    s = slow._sample
    kappa = lag_scale(s["phi_rate"], tau_lag)
    assert kappa == pytest.approx(ratio ** 2 / (1.0 + ratio ** 2), rel=1e-12)
    phi_before = np.array(slow.phi)
    slow.advance(H)
    plain.advance(kappa * H)
    np.testing.assert_allclose(slow.W0, plain.W0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(slow.W1, plain.W1, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.array(slow.phi) - phi_before, H * np.array(s["phi_rate"]), rtol=1e-12)
    assert np.max(np.abs(slow.W0 - _sampled().W0)) > 1e-6    # the weights did move


def test_the_projection_bound_holds_with_the_normalisation():
    ctrl = CompositeNNController(CompositeParams(k=0.0, M0=0.5, M1=0.3, tau_lag=_lag(), hidden0=7, hidden1=5))
    for step in range(3000):
        ctrl.output(step * H, (0.3, -0.2), (0.1, 0.4), (0.35, -0.1), (0.0, 0.5))
        ctrl.advance(H)
    assert np.linalg.norm(ctrl.W0) <= 0.5 * (1 + 1e-12) and np.linalg.norm(ctrl.W1) <= 0.3 * (1 + 1e-12)
    assert np.linalg.norm(ctrl.W0) > 0.45                     # it reached the bound


def test_tau_lag_is_an_fmu_parameter_with_its_unit():
    from controller_fmu.fmu import VARIABLES

    v = {x.name: x for x in VARIABLES}["tau_lag"]
    assert v.causality == "parameter" and v.start == 0.0 and v.unit == "N.m"
    with pytest.raises(ValueError, match="tau_lag"):
        CompositeParams(tau_lag=-1.0).validate()
