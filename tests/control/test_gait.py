"""Gait scheduler: contact plans, phases, bad gaits."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.control.gait import GAITS, Gait, GaitScheduler


def test_trot_pairs_diagonals_and_duty():
    g = GaitScheduler("trot")
    ts = np.linspace(0, 3 * g.gait.period, 2000, endpoint=False)
    c = np.array([g.contact(t) for t in ts])
    np.testing.assert_array_equal(c[:, 0], c[:, 3])  # FL with RR
    np.testing.assert_array_equal(c[:, 1], c[:, 2])  # FR with RL
    assert np.all(c[:, 0] != c[:, 1])
    assert c.mean() == pytest.approx(0.5, abs=0.01)


def test_plan_matches_pointwise_contact():
    g = GaitScheduler("walk")
    plan = g.plan(0.123, 10, 0.03)
    for k in range(10):
        np.testing.assert_array_equal(plan[k], g.contact(0.123 + 0.03 * k))
    assert np.all(plan.sum(1) >= 2)  # a walk keeps at least 2 (usually 3) feet down


def test_swing_progress_runs_0_to_1():
    g = GaitScheduler("trot")
    ts = np.linspace(0, g.gait.period, 400, endpoint=False)
    s = np.array([g.swing_progress(t)[1] for t in ts])  # FR swings first half
    swing = s[s > 0]
    assert np.all(np.diff(swing) > 0) and swing.max() > 0.98


def test_stand_is_always_in_contact():
    assert np.all(GaitScheduler("stand").plan(0.0, 50, 0.02) == 1)


def test_bad_gaits():
    with pytest.raises(ValueError, match="unknown gait"):
        GaitScheduler("gallop-ish")
    with pytest.raises(ValueError, match="duty"):
        Gait("x", 0.4, 0.0, (0, 0, 0, 0))
    with pytest.raises(ValueError, match="period"):
        Gait("x", 0.0, 0.5, (0, 0, 0, 0))
    assert set(GAITS) >= {"trot", "stand", "walk"}
