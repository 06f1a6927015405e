"""Closed-loop trials count every tick whose action the env replaced by its own filter's
estimate as a failure of the estimator that produced it."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.envs import ActionSubstitutedWarning
from optistate_env.study import trial
from optistate_env.study.closed_loop import run_trials, write_trials


def test_a_broken_estimator_is_never_rescued_silently(tmp_path, monkeypatch):
    """An estimator that outputs NaN on every other tick and 1e9 on the rest walks fine (the
    env's KF stands in), but every one of its ticks is a failure in the metrics and table."""

    def broken(spec, feedback, checkpoint):
        ticks = iter(range(10**9))
        return "optistate_kf", lambda obs, info: np.full(12, np.nan if next(ticks) % 2 else 1e9)

    monkeypatch.setattr(trial, "_setup", broken)
    with pytest.warns(ActionSubstitutedWarning):
        metrics, rows = run_trials(["optistate_kf"], ["flat"], [0, 1], seconds=0.5,
                                   progress=False)  # fmt: skip
    m = metrics["optistate_kf"]["flat"]
    assert [r["substituted_ticks"] for r in rows] == [100, 100] and m["falls"] == 0
    assert m["substituted_ticks"] == 200 and m["failures"] == 200
    lines = write_trials(tmp_path, metrics, rows)
    assert "substituted ticks" in lines[0] and "| 0 / 2 | 200 | 200 |" in lines[2]
