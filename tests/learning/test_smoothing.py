"""The position low-pass of the gru estimators: online equals offline, its limits, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.learning.smoothing import PositionSmoother, smooth_positions


def _walk(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    xhat = np.cumsum(rng.normal(0, 0.01, (n, 12)), axis=0)
    drift = np.linspace(0, 0.3, n)[:, None] * np.ones((1, 12))
    xbar = xhat + drift + rng.normal(0, 0.05, (n, 12))  # a correction: drift + window noise
    return xbar, xhat, drift


def test_online_equals_offline_and_only_positions_change():
    xbar, xhat, _ = _walk()
    off = smooth_positions(xbar, xhat, tau=2.0)
    sm = PositionSmoother(2.0)
    on = np.array([sm(a, b) for a, b in zip(xbar, xhat, strict=True)])
    np.testing.assert_allclose(on, off, rtol=0, atol=1e-12)
    keep = [i for i in range(12) if i not in (3, 4, 5)]
    np.testing.assert_array_equal(off[:, keep], xbar[:, keep])
    assert np.array_equal(smooth_positions(xbar, xhat, 0.0), xbar)  # tau 0: unchanged
    sm.reset()
    assert np.allclose(sm(xbar[5], xhat[5]), xbar[5])  # a reset starts from the correction


def test_the_low_pass_keeps_the_slow_correction_and_drops_the_noise():
    xbar, xhat, drift = _walk()
    err_raw = xbar[:, 3:6] - (xhat + drift)[:, 3:6]
    err = smooth_positions(xbar, xhat, tau=1.0)[:, 3:6] - (xhat + drift)[:, 3:6]
    assert np.std(err[400:]) < 0.25 * np.std(err_raw[400:])  # noise σ / √(2τ/dt) and a lag
    rate = 0.3 / (len(xbar) * 0.005)  # m/s of the drift
    assert np.mean(err[400:]) == pytest.approx(-1.0 * rate, abs=0.005)  # it lags by τ · rate


@pytest.mark.parametrize("tau", [-1.0, float("nan"), "10", True])
def test_a_bad_tau_is_refused(tau):
    with pytest.raises(ValueError, match="position_tau: expected a number of seconds"):
        PositionSmoother(tau)
