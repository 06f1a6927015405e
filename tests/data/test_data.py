"""Collection into on-disk datasets, windows, splits, loaders and refusals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

import optistate_env  # noqa: F401
from optistate_env.conventions import FEATURE_NAMES
from optistate_env.data.collect import collect
from optistate_env.data.dataset import SCHEMA_VERSION, DatasetWriter, open_dataset
from optistate_env.data.loaders import (
    WindowDataset,
    split_trajectories,
    window_batches,
)

SEED = 7
SMALL = {"terrains": "flat,rough", "seconds": 0.5, "trajectories": 2, "workers": 1,
         "frames_per_batch": 50, "progress": False, "seed": SEED, "depth": True}  # fmt: skip


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "d"
    written = collect({**SMALL, "out": str(out)})
    assert written["trajectories"] == 4 and written["ticks"] == 400
    return out


def test_dataset_records_schema_config_and_columns(dataset_dir):
    ds = open_dataset(dataset_dir)
    meta = ds.meta
    assert meta["schema_version"] == SCHEMA_VERSION
    assert meta["feature_names"] == list(FEATURE_NAMES)
    assert meta["shards"][0]["config"]["terrains"] == "flat,rough"
    assert meta["shards"][0]["complete"]
    assert ds.ticks.shape == (400,)
    assert ds.trajectory_terrains() == {0: "flat", 1: "flat", 2: "rough", 3: "rough"}
    # every trajectory recorded with its own seed (seed + 1000·terrain index + k), its policy
    # and the key of the settings that made it
    rough = 1000 * list(meta["terrains"]).index("rough")
    records = ds.trajectory_records()
    assert [r["seed"] for r in records.values()] == [SEED, SEED + 1, SEED + rough, SEED + rough + 1]
    assert {r["policy"] for r in records.values()} == {"optistate_kf"}
    (key,) = {r["settings_key"] for r in records.values()}
    assert meta["settings"][key]["seconds"] == 0.5 and meta["settings"][key]["depth"]
    # trajectories are contiguous and their steps count up from 0
    ids, counts = torch.unique_consecutive(ds.ticks["traj_id"], return_counts=True)
    assert ids.tolist() == [0, 1, 2, 3] and counts.tolist() == [100] * 4
    assert torch.equal(ds.ticks["step"][:100], torch.arange(100))


def test_windows_never_cross_a_trajectory_boundary(dataset_dir):
    for td in window_batches(dataset_dir, batch_size=32, window=10, split="all", num_batches=20):
        assert td.shape == (32, 10)
        tid = td["traj_id"]
        assert torch.all(tid == tid[:, :1])
        assert torch.all(td["step"][:, 1:] - td["step"][:, :-1] == 1)


def test_a_dataset_window_equals_the_envs_sensor_window(dataset_dir):
    """Trajectory 0 replayed in a fresh env reset with its recorded seed (SEED), the KF
    policy's action being the observed kf_state."""
    ds = open_dataset(dataset_dir)
    windows = WindowDataset(ds, window=10, split="all")
    env = gym.make("OptiState/Estimation-v0", terrain="flat", episode_seconds=0.5, depth=True)
    obs, _ = env.reset(seed=ds.trajectory_records()[0]["seed"])
    seen = {}
    for k in range(1, 60):
        obs, *_ = env.step(obs["kf_state"])
        seen[k] = (obs["sensor_window"].copy(), obs["depth"].copy())
    for k in (9, 33, 59):
        w = windows[k - 9]  # window starting at row k−9 of trajectory 0 ends at tick k
        assert int(w["step"][-1]) == k and int(w["traj_id"][0]) == 0
        np.testing.assert_array_equal(w["features"].numpy(), seen[k][0])
        frame = ds.frames[int(w["depth_frame"][-1])]
        mm = np.clip(np.rint(seen[k][1] * 1000), 0, 32767).astype(np.int16)
        np.testing.assert_array_equal(frame["depth_mm"].numpy(), mm)


def test_dataset_columns_equal_a_replay_in_a_fresh_env(dataset_dir):
    """Every stored per-tick column of trajectory 0 against the same episode stepped by hand:
    row k holds the observation and info before step k, its action, and step k's reward, done
    and fall."""
    ds = open_dataset(dataset_dir)
    rows = ds.ticks[ds.ticks["traj_id"] == 3]  # the second on rough: seed SEED + 1000·3 + 1
    env = gym.make(
        "OptiState/Estimation-v0", terrain="rough", episode_seconds=0.5, depth=True, baseline=True
    )
    obs, info = env.reset(seed=ds.trajectory_records()[3]["seed"])
    for k in range(rows.shape[0]):
        r = rows[k]
        np.testing.assert_array_equal(r["true_state"].numpy(), info["true_state"])
        np.testing.assert_array_equal(r["baseline_state"].numpy(), info["baseline_state"])
        np.testing.assert_array_equal(r["command"].numpy(), info["command"])
        np.testing.assert_array_equal(r["kf_cov"].numpy(), obs["kf_cov"])
        assert float(r["time"]) == info["time"]
        action = obs["kf_state"]
        np.testing.assert_array_equal(r["action"].numpy(), action)
        obs, reward, term, trunc, info = env.step(action)
        assert float(r["reward"]) == np.float32(reward)
        assert bool(r["fell"]) == term and bool(r["done"]) == (term or trunc)
    assert trunc  # the stored trajectory is the whole episode


def test_depth_frames_at_camera_rate(dataset_dir):
    ds = open_dataset(dataset_dir)
    # 0.5 s trajectories at 60 Hz: 30 frames each (the one at reset included)
    assert ds.frames.shape[0] == 4 * 30
    assert ds.frames["depth_mm"].dtype == torch.int16
    assert torch.equal(ds.frames["traj_id"][:30], torch.zeros(30, dtype=torch.int64))
    tick_of = ds.frames["tick"]
    assert torch.equal(ds.ticks["depth_frame"][tick_of], torch.arange(ds.frames.shape[0]))


def test_splits_are_by_trajectory(dataset_dir):
    ds = open_dataset(dataset_dir)
    train, test = split_trajectories(ds, test_per_terrain=1, seed=0)
    assert sorted(train + test) == [0, 1, 2, 3] and not set(train) & set(test)
    terrains = ds.trajectory_terrains()
    assert sorted(terrains[t] for t in test) == ["flat", "rough"]
    wd = WindowDataset(ds, split="test")
    assert set(wd.ticks["traj_id"].tolist()) == set(test)
    for td in window_batches(ds, batch_size=16, split="train", num_batches=5):
        assert set(td["traj_id"].unique().tolist()) <= set(train)


def test_torch_dataloader_adapter(dataset_dir):
    wd = WindowDataset(dataset_dir, window=10, split="all", keys=["features", "true_state"])
    assert len(wd) == 4 * (100 - 9)
    loader = torch.utils.data.DataLoader(wd, batch_size=8, shuffle=True, collate_fn=torch.stack)
    batch = next(iter(loader))
    assert batch["features"].shape == (8, 10, 58) and batch["true_state"].shape == (8, 10, 12)


def test_append_adds_a_shard_and_existing_data_is_not_overwritten(tmp_path):
    out = tmp_path / "d"
    cfg = {**SMALL, "terrains": "flat", "trajectories": 1, "depth": False, "out": str(out)}
    collect(cfg)
    with pytest.raises(ValueError, match="append=true"):
        collect(cfg)
    with pytest.raises(ValueError, match="would repeat"):
        collect({**cfg, "append": True})  # the same seed again: a bit-identical repeat
    collect({**cfg, "append": True, "seed": 8})
    ds = open_dataset(out)
    assert len(ds.meta["shards"]) == 2 and ds.ticks.shape == (200,)
    assert torch.unique_consecutive(ds.ticks["traj_id"]).tolist() == [0, 1]
    assert not torch.equal(ds.ticks["features"][:100], ds.ticks["features"][100:])


def test_a_killed_collection_leaves_what_was_written_readable(tmp_path):
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "optistate_env.cli", "collect", f"out={out}", "terrains=flat",
           "seconds=0.25", "trajectories=400", "workers=1", "depth=false", "frames_per_batch=50",
           "progress=false"]  # fmt: skip
    proc = subprocess.Popen(cmd, env={**os.environ, "MUJOCO_GL": "egl"},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            meta = out / "meta.json"
            if meta.exists() and json.loads(meta.read_text())["shards"][0]["n_traj"] >= 3:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the collection wrote nothing in 120 s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ds = open_dataset(out)
    assert not ds.meta["shards"][0]["complete"]
    n = ds.meta["shards"][0]["n_traj"]
    assert n >= 3 and ds.ticks.shape == (n * 50,)
    assert torch.all(ds.ticks["done"].view(n, 50)[:, -1])


def test_other_schemas_and_missing_columns_are_refused(dataset_dir, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(dataset_dir, bad)
    meta = json.loads((bad / "meta.json").read_text())
    (bad / "meta.json").write_text(json.dumps({**meta, "schema_version": 99}))
    with pytest.raises(ValueError, match="schema version 99"):
        open_dataset(bad)
    # a version-1 dataset (no per-trajectory seeds): the reason and the command that
    # re-collects it
    (bad / "meta.json").write_text(json.dumps({**meta, "schema_version": 1}))
    with pytest.raises(ValueError, match=r"schema version 1, this version reads 3 \(version 2 "
                       r"added a record of every trajectory's seed.*version 3 added every "
                       r"tick's raw estimator inputs.*optistate collect "
                       r"out=bad_v3 env=OptiState/Estimation-v0 terrains=flat,rough "
                       r"trajectories=2 seconds=0\.5"):  # fmt: skip
        open_dataset(bad)
    cols = dict(meta["tick_columns"])
    cols.pop("true_state")
    (bad / "meta.json").write_text(json.dumps({**meta, "tick_columns": cols}))
    with pytest.raises(ValueError, match=r"missing tick columns \['true_state'\]"):
        open_dataset(bad)
    with pytest.raises(ValueError, match="not a dataset"):
        open_dataset(tmp_path / "nothing")
    with pytest.raises(ValueError, match="schema version 99"):
        (bad / "meta.json").write_text(json.dumps({**meta, "schema_version": 99}))
        DatasetWriter(bad, {}, 10, 0)


def test_bad_collect_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown setting"):
        collect({"out": str(tmp_path / "x"), "trajectorys": 3})
    with pytest.raises(ValueError, match="terrain"):
        collect({"out": str(tmp_path / "x"), "terrains": "lava"})
    with pytest.raises(ValueError, match="policy"):
        collect({"out": str(tmp_path / "y"), "policy": "psychic", "terrains": "flat"})


def test_the_baseline_filter_estimate_is_stored_beside_the_kf(dataset_dir, tmp_path):
    ds = open_dataset(dataset_dir)
    base, truth = ds.ticks["baseline_state"], ds.ticks["true_state"]
    assert torch.all(base.abs().sum(1) > 0)  # every tick has the baseline's estimate
    assert (base[:, 6:9] - truth[:, 6:9]).abs().mean() < 0.02  # rad/s: ω = R ω_gyro
    assert (base[:, 9:12] - truth[:, 9:12]).abs().mean() < 0.1  # m/s
    out = tmp_path / "d"
    cfg = {**SMALL, "terrains": "flat", "trajectories": 1, "depth": False, "out": str(out)}
    collect(cfg)
    with pytest.raises(ValueError, match="tick columns"):
        collect({**cfg, "append": True, "baseline": False})
