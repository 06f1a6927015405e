"""scripts/recalibrate_mu.py: a checkpoint's μ refitted on another dataset; refitted on the very
trajectories it is scored on, 60 % of their errors lie within μ (the calibration's target)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from optistate_env.learning.checkpoint import load_checkpoint
from tests.learning.configs import tiny_config
from trainers.train_gru import train

_PATH = Path(__file__).resolve().parents[2] / "scripts" / "recalibrate_mu.py"
_spec = importlib.util.spec_from_file_location("recalibrate_mu", _PATH)
recalibrate_mu = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(recalibrate_mu)


def test_refitted_on_the_scored_trajectories_60_percent_lie_within(small_dataset, tmp_path):
    train(tiny_config(small_dataset, tmp_path / "gru", **{"optim.steps": 20}))
    ck = tmp_path / "gru" / "best.pt"
    res = recalibrate_mu.recalibrate(ck, small_dataset, small_dataset, tmp_path / "out", 0.0)
    np.testing.assert_allclose(res["recalibrated"]["within"], 0.6, atol=0.02)
    assert res["original"]["within"] != res["recalibrated"]["within"]  # fitted on another split
    refit = load_checkpoint(tmp_path / "out" / "recalibrated.pt")["mu_calibration"]
    assert refit["fitted_on"]["dataset"] == str(small_dataset)
    stored = load_checkpoint(ck)["mu_calibration"]["fitted_on"]  # its validation split: 2 of 4
    assert len(stored["traj_ids"]) == 2 and len(refit["fitted_on"]["traj_ids"]) == 4
    assert recalibrate_mu.main([]) == 2


def test_a_vision_checkpoint_is_refused(tmp_path, monkeypatch):
    class Vision:
        class cfg:
            uses_vision = True

    import optistate_env.learning as learning

    ck = tmp_path / "v.pt"
    ck.write_bytes(b"")
    monkeypatch.setattr(learning, "load_model", lambda path: Vision())
    with pytest.raises(ValueError, match="a vision GRU"):
        recalibrate_mu.recalibrate(ck, tmp_path, tmp_path, tmp_path / "out")
