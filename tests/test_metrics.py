"""optistate_env.metrics equals, bit for bit, the formulas it replaced in every caller."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.conventions import STATE_NAMES
from optistate_env.metrics import (
    body_velocity,
    per_component,
    rmse,
    state_error,
    state_rmse,
    velocity_tracking_error,
)
from optistate_env.rotations import wrap_angle


@pytest.fixture
def data():
    rng = np.random.default_rng(7)
    truth = rng.normal(size=(257, 12)) * 3.0
    est = truth + rng.normal(size=(257, 12))
    est[:, :3] += rng.integers(-3, 4, size=(257, 3)) * 2 * np.pi  # whole turns are no error
    return est, truth


def test_state_error_equals_the_old_copies(data):
    est, truth = data
    # evaluate.py / data/metrics.py / heldout.py (arrays)
    e_old = np.asarray(est, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    e_old[:, :3] = wrap_angle(e_old[:, :3])
    assert np.array_equal(state_error(est, truth), e_old)
    # trial.py / closed_loop.py (one tick)
    for k in (0, 5, 100):
        e = np.asarray(est[k], dtype=float) - truth[k]
        e[:3] = wrap_angle(e[:3])
        assert np.array_equal(state_error(est[k], truth[k]), e)
    assert np.all(np.abs(state_error(est, truth)[:, :3]) <= np.pi)


def test_rmse_equals_the_old_copies(data):
    est, truth = data
    e = state_error(est, truth)
    assert np.array_equal(rmse(e), np.sqrt(np.mean(e**2, axis=0)))  # evaluate, fit, heldout
    rows = list(e)  # trial.py / closed_loop.py: a list of per-tick errors
    assert np.array_equal(rmse(rows), np.sqrt(np.mean(np.square(rows), axis=0)))
    assert np.array_equal(state_rmse(est, truth), rmse(e))


def test_per_component_equals_the_old_copies(data):
    est, truth = data
    r = state_rmse(est, truth)
    old = {name: float(v) for name, v in zip(STATE_NAMES, r, strict=True)}
    old["mean"] = float(r.mean())  # evaluate.py, closed_loop.py
    assert per_component(r) == old
    assert per_component(r)["mean"] == float(np.nanmean(r))  # heldout.py, data/metrics.py
    r[4] = np.nan
    assert per_component(r)["mean"] == float(np.nanmean(r))
    assert np.isnan(per_component(np.full(12, np.nan))["mean"])
    with pytest.raises(ValueError, match=r"\(12,\)"):
        per_component(np.zeros(3))


def test_velocity_tracking_equals_the_old_copies(data):
    _, truth = data
    cmd = np.array([0.4, -0.1, 0.3])
    for x in truth[:20]:
        c, s = np.cos(x[2]), np.sin(x[2])
        v_b = np.array([c * x[9] + s * x[10], -s * x[9] + c * x[10], x[8]])
        assert np.array_equal(body_velocity(x), v_b)
        assert np.array_equal(velocity_tracking_error(x, cmd), v_b - cmd)
