"""scripts/smoothing_bound.py: smoothing a filter's angular rates loses, because the truth moves
more per tick than the gyro's noise (the bound quoted in docs/study.md)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[2] / "scripts" / "smoothing_bound.py"
_spec = importlib.util.spec_from_file_location("smoothing_bound", _PATH)
smoothing_bound = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(smoothing_bound)


def test_smoothing_the_rates_of_a_trotting_robot_loses(small_dataset):
    r = smoothing_bound.smoothing_ratios(str(small_dataset), "rates", "linear_kf")
    # roll and pitch rates change by more per tick than the gyro's 0.004 rad/s noise
    assert min(r["truth_step_std"][:2]) > 0.004
    for ratios in (*r["ema"].values(), *r["centred"].values()):
        assert min(ratios[:2]) > 1.0  # every smoother is worse on ω_x, ω_y
    assert np.all(np.isfinite(r["rmse"])) and min(r["rmse"]) > 0.0


def test_a_bad_group_is_refused(small_dataset):
    with pytest.raises(ValueError, match="group: expected one of"):
        smoothing_bound.smoothing_ratios(str(small_dataset), "positions")
    assert smoothing_bound.main([]) == 2
