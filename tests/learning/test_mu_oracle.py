"""The μ oracle (data/metrics.py ``mu_oracle``): the true local error level without the tick's own
error, the bound of the Spearman target where the errors are white. Checked against a direct
loop, on white noise of a known level (where the best possible ranking is that of the true σ),
on constant-level noise (nothing to rank), across trajectory boundaries; the lag-1
autocorrelation that says where it is a bound."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from optistate_env.data.metrics import error_autocorrelation, mu_oracle, mu_spearman

C = np.sqrt(2.0 / np.pi)


def _direct(err: np.ndarray, traj: np.ndarray, k: int) -> np.ndarray:
    """The oracle by a loop over ticks: the RMS over the same trajectory's ticks within k, t out."""
    out = np.full(err.shape, np.nan)
    for t in range(len(err)):
        near = [s for s in range(max(t - k, 0), min(t + k + 1, len(err))) if s != t]
        near = [s for s in near if traj[s] == traj[t]]
        if near:
            out[t] = C * np.sqrt(np.mean(err[near] ** 2, axis=0))
    return out


def test_the_oracle_equals_a_direct_loop_and_stays_in_its_trajectory():
    rng = np.random.default_rng(0)
    err = rng.normal(size=(90, 12)) * rng.uniform(0.1, 3.0, size=12)
    traj = np.repeat([4, 7, 2], [40, 35, 15])  # ids need not be sorted, only contiguous
    for k in (1, 5, 50):
        np.testing.assert_allclose(mu_oracle(err, traj, k), _direct(err, traj, k), rtol=1e-12)


def test_the_ticks_own_error_is_left_out():
    err = np.full((41, 12), 0.1)
    err[20] = 100.0  # a spike: its own μ must not see it, its neighbours' do
    mu = mu_oracle(err, np.zeros(41), half_width=3)
    np.testing.assert_allclose(mu[20], C * 0.1)
    assert (mu[17:20] > 10.0).all() and (mu[21:24] > 10.0).all()
    np.testing.assert_allclose(mu[:17], C * 0.1)


def test_on_white_noise_the_oracle_ranks_as_the_true_level_does():
    rng = np.random.default_rng(1)
    t = np.arange(40_000)
    sigma = 0.1 * np.exp(np.sin(2 * np.pi * t / 4000.0))[:, None] * np.ones(12)  # ×7 range
    err = sigma * rng.normal(size=sigma.shape)
    traj = t // 10_000
    mu = mu_oracle(err, traj, half_width=50)
    best = np.array([spearmanr(sigma[:, j], np.abs(err[:, j])).statistic for j in range(12)])
    got = np.array(mu_spearman(mu, np.abs(err)))
    assert 0.5 < best.mean() < 0.7  # the best a μ can rank white errors of this level
    assert np.abs(got - best).max() < 0.03
    within = np.mean(np.abs(err) <= mu, axis=0)  # P(|z| ≤ √(2/π)) = 0.575 for Gaussian errors
    assert np.abs(within - 0.575).max() < 0.02
    assert np.abs(error_autocorrelation(err, traj)).max() < 0.03


def test_constant_level_white_noise_leaves_nothing_to_rank():
    rng = np.random.default_rng(2)
    err = 0.3 * rng.normal(size=(20_000, 12))
    rho = np.array(mu_spearman(mu_oracle(err, np.zeros(20_000), 50), np.abs(err)))
    assert np.abs(rho).max() < 0.04


def test_autocorrelation_tells_drift_from_white_noise_and_skips_boundaries():
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.normal(size=(5000, 12)), axis=0)
    assert (error_autocorrelation(walk, np.zeros(5000)) > 0.99).all()
    # two trajectories, each constant at ±1: within each the pairs agree; across the boundary
    # they would not, and that pair is not counted
    steps = np.vstack([np.ones((50, 12)), -np.ones((50, 12))])
    np.testing.assert_allclose(error_autocorrelation(steps, np.repeat([0, 1], 50)), 1.0)
    assert (error_autocorrelation(steps, np.zeros(100)) < 1.0).all()
    assert np.isnan(error_autocorrelation(np.ones((10, 12)), np.zeros(10))).all()


def test_bad_inputs_are_refused():
    err = np.zeros((10, 12))
    with pytest.raises(ValueError, match="half_width >= 1"):
        mu_oracle(err, np.zeros(10), half_width=0)
    with pytest.raises(ValueError, match=r"expected err \(T, n\) and traj_id \(T,\)"):
        mu_oracle(err, np.zeros(9))
    with pytest.raises(ValueError, match=r"expected err \(T, n\)"):
        mu_oracle(np.zeros(10), np.zeros(10))
