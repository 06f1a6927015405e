"""Collections that start elsewhere: ``start_pose=`` and held-out data of other lengths."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import optistate_env  # noqa: F401  (registers the envs)
from optistate_env.data.collect import collect, collect_settings, trajectory_seed
from optistate_env.data.dataset import open_dataset

TINY = {"terrains": "flat", "trajectories": 2, "seconds": 0.2, "workers": 1, "depth": False,
        "progress": False, "frames_per_batch": 50}  # fmt: skip


def test_the_origin_adds_no_setting():
    assert "start_pose" not in collect_settings({})  # earlier datasets' settings keys hold
    assert collect_settings({"start_pose": "random"})["start_pose"] == "random"
    assert collect_settings({"start_pose": (1, 2, 0.5)})["start_pose"] == [1.0, 2.0, 0.5]
    with pytest.raises(ValueError, match="start_pose: expected"):
        collect_settings({"start_pose": "north"})


def test_held_out_trajectories_can_start_elsewhere_and_last_longer(tmp_path):
    out = tmp_path / "ds"
    collect({**TINY, "out": str(out)})  # training: at the origin, 0.2 s
    # held out: other seeds, random start poses, another length and command mode
    held = {**TINY, "out": str(out), "append": True, "seed": 50, "seconds": 0.3,
            "start_pose": "random", "command": "straight"}  # fmt: skip
    collect(held)
    ds = open_dataset(out)
    records = ds.trajectory_records()
    assert len(records) == 4
    env = gym.make("OptiState/Estimation-v0", start_pose="random", command="straight")
    for tid, rec in records.items():
        settings = ds.meta["settings"][rec["settings_key"]]
        rows = ds.ticks[ds.ticks["traj_id"] == tid]
        first = rows["true_state"][0].numpy()
        if tid < 2:
            assert "start_pose" not in settings and len(rows) == 40
            assert first[2:5].tolist() == [0.0, 0.0, 0.0]
            continue
        assert settings["start_pose"] == "random" and settings["seconds"] == 0.3
        assert len(rows) == 60
        seed = trajectory_seed(50, "flat", tid - 2)
        assert rec["seed"] == seed
        env.reset(seed=seed)  # the pose is the trajectory's seed's
        x, y, yaw = env.unwrapped.start_pose
        assert first[3:5].tolist() == [x, y] and first[2] == pytest.approx(yaw, abs=1e-12)
        assert max(abs(x), abs(y)) > 0.0
    env.close()
    # a resumed collection with the same settings finds them all
    again = collect({**held, "append": False, "resume": True})
    assert again["trajectories"] == 0 and again["complete"] == 2
    assert np.isfinite(ds.ticks["features"].numpy()).all()
