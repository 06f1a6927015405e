"""Closed-loop trials: every estimator feeds the MPC; the table, JSON and plot are written."""

from __future__ import annotations

import json

import pytest

from optistate_env.study.closed_loop import run_trials, write_trials


def test_trials_for_each_model_based_estimator(tmp_path):
    metrics, rows = run_trials(
        ["truth", "optistate_kf", "linear_kf"], ["flat"], [0], seconds=1.5, progress=False
    )
    assert len(rows) == 3 and all(not r["fell"] for r in rows)
    assert metrics["truth"]["flat"]["est_rmse"]["mean"] < 1e-6  # the oracle (float32 action)
    for e in ("optistate_kf", "linear_kf"):
        assert 1e-4 < metrics[e]["flat"]["est_rmse"]["mean"] < 0.1
        assert all(v < 0.3 for v in metrics[e]["flat"]["vel_rmse"])
    lines = write_trials(tmp_path, metrics, rows)
    assert len(lines) == 2 + 3
    assert (
        json.loads((tmp_path / "closed_loop.json").read_text())["metrics"].keys() == metrics.keys()
    )
    assert (tmp_path / "closed_loop.png").stat().st_size > 1000


def test_bad_trial_settings_are_refused():
    with pytest.raises(ValueError, match="unknown estimator"):
        run_trials(["psychic"], ["flat"], [0], progress=False)
    with pytest.raises(ValueError, match="unknown terrain"):
        run_trials(["truth"], ["lava"], [0], progress=False)
    with pytest.raises(ValueError, match="checkpoint"):
        run_trials(["gru"], ["flat"], [0], progress=False)
