"""The loaders for users' own learners: normalisation statistics on the training split, windows
padded at trajectory starts as the env pads, indexing, and the refusals of bad arguments."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

import optistate_env  # noqa: F401
from optistate_env.data.collect import collect
from optistate_env.data.dataset import Dataset, open_dataset
from optistate_env.data.loaders import (
    MASK_KEY,
    WindowDataset,
    column_stats,
    normalise,
    shift_scale,
    split_trajectories,
    window_batches,
)

N = 10  # window
TINY = {"terrains": "flat", "seconds": 0.5, "trajectories": 3, "workers": 1, "depth": False,
        "frames_per_batch": 50, "progress": False, "seed": 3}  # fmt: skip


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> Dataset:
    out = tmp_path_factory.mktemp("loaders") / "d"
    collect({**TINY, "out": str(out)})
    return open_dataset(out)  # 3 flat trajectories of 100 ticks


def _rollout(episodes: int = 2, ticks: int = 12) -> tuple[Dataset, list[list[np.ndarray]]]:
    """An in-memory dataset from env episodes stepped by hand (row k = the observation at tick
    k, as a collection stores it), and each episode's ``sensor_window`` (N, 58) at every tick."""
    env = gym.make("OptiState/Estimation-v0", terrain="flat", depth=False, window=N)
    rows, windows = [], []
    for e in range(episodes):
        obs, info = env.reset(seed=11 + e)
        seen = []
        for k in range(ticks):
            seen.append(obs["sensor_window"].copy())
            rows.append((e, k, obs["sensor_window"][-1].copy(), info["true_state"].copy()))
            obs, _, _, _, info = env.step(obs["kf_state"])
        windows.append(seen)
    env.close()
    td = TensorDict(
        {
            "features": torch.from_numpy(np.stack([r[2] for r in rows])),
            "true_state": torch.from_numpy(np.stack([r[3] for r in rows])),
            "traj_id": torch.tensor([r[0] for r in rows]),
            "step": torch.tensor([r[1] for r in rows]),
            "terrain": torch.zeros(len(rows), dtype=torch.int64),
        },
        [len(rows)],
    )
    return Dataset(Path("rollout"), {"terrains": ["flat"]}, td, TensorDict({}, [0])), windows


# -- normalisation statistics -----------------------------------------------------------------


def test_stats_are_fitted_on_the_training_rows_only_and_round_trip_json(ds):
    train, test = split_trajectories(ds, test_per_terrain=1, seed=0)
    assert train and test
    cols = ("features", "true_state", "reward")
    stats = column_stats(ds, train, columns=cols)
    assert stats["fitted_on"]["traj_ids"] == train
    rows = np.isin(ds.ticks["traj_id"].numpy(), train)
    assert stats["fitted_on"]["n_rows"] == int(rows.sum()) == 100 * len(train)
    for c in cols:
        x = ds.ticks[c].numpy()[rows].astype(np.float64)
        std = x.std(0, ddof=1)
        std = np.where(std > 1e-8, std, 1.0)  # the documented floor: a constant column gets 1
        s = stats["columns"][c]
        np.testing.assert_allclose(s["mean"], x.mean(0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s["std"], std, rtol=1e-10)
        np.testing.assert_array_equal(s["min"], x.min(0))
        np.testing.assert_array_equal(s["max"], x.max(0))
    everything = column_stats(ds, ds.trajectory_ids(), columns=cols)
    assert everything["fitted_on"]["n_rows"] == 300
    for c in cols:
        assert not np.allclose(stats["columns"][c]["mean"], everything["columns"][c]["mean"])
    assert len(stats["columns"]["features"]["std"]) == 58
    assert isinstance(stats["columns"]["reward"]["mean"], float)
    back = json.loads(json.dumps(stats))
    assert back == stats
    z = normalise(ds.ticks["features"][torch.from_numpy(rows)], back, "features")
    assert z.dtype == torch.float32
    moving = torch.tensor(stats["columns"]["features"]["std"]) != 1.0
    torch.testing.assert_close(z.double().mean(0), torch.zeros(58, dtype=torch.float64),
                               atol=1e-5, rtol=0)  # fmt: skip
    torch.testing.assert_close(z.double().std(0)[moving], torch.ones(int(moving.sum()),
                               dtype=torch.float64), atol=1e-5, rtol=0)  # fmt: skip


def test_the_gru_normaliser_uses_the_same_formula(ds):
    from optistate_env.learning.gru import GRUConfig, fit_normaliser

    train, _ = split_trajectories(ds)
    stats = column_stats(ds, train, columns=("features",))["columns"]["features"]
    rows = ds.ticks[torch.isin(ds.ticks["traj_id"], torch.tensor(train))]
    cfg = GRUConfig(variant="no_vision", normaliser="standard", residual="none")
    norm = fit_normaliser(cfg, rows["features"], rows["true_state"])
    # no_vision inputs are feature columns 0:54 in order (x̂, p, ṗ, a, α, f)
    assert torch.equal(norm.in_shift, torch.tensor(stats["mean"][:54]).float())
    assert torch.equal(norm.in_scale, torch.tensor(stats["std"][:54]).float())
    shift, scale = shift_scale(torch.tensor([[1.0, 2.0], [1.0, 4.0], [1.0, 6.0]]), "minmax")
    assert shift.tolist() == [1.0, 2.0] and scale.tolist() == [1.0, 4.0]  # constant column: 1


def test_bad_stats_arguments_are_refused(ds):
    with pytest.raises(ValueError, match=r"columns: expected some tick columns .* got \['nope'\]"):
        column_stats(ds, [0], columns=["nope"])
    with pytest.raises(ValueError, match=r"columns: expected a list .* got the str"):
        column_stats(ds, [0], columns="features")
    with pytest.raises(ValueError, match="traj_ids: expected at least one"):
        column_stats(ds, [])
    with pytest.raises(ValueError, match=r"traj_ids: expected ids .* got unknown \[7\]"):
        column_stats(ds, [0, 7])
    stats = column_stats(ds, [0])
    with pytest.raises(ValueError, match=r"column: expected one of .*'features'.* got 'kf_cov'"):
        normalise(ds.ticks["kf_cov"], stats, "kf_cov")
    with pytest.raises(ValueError, match=r"x: expected \(\.\.\., 12\) .* got \(4, 58\)"):
        normalise(torch.zeros(4, 58), stats, "true_state")
    with pytest.raises(ValueError, match="kind: expected one of"):
        shift_scale(torch.zeros(3, 2), "zscore")


# -- windows padded at trajectory starts ------------------------------------------------------


def test_padded_windows_equal_the_envs_sensor_window_at_every_tick():
    rollout, windows = _rollout(episodes=2, ticks=12)
    wd = WindowDataset(rollout, window=N, split="all", pad_start=True)
    assert len(wd) == 2 * 12  # one window ending at every tick
    for e in range(2):
        for k in range(12):
            w = wd[e * 12 + k]
            assert int(w["traj_id"][-1]) == e and int(w["step"][-1]) == k
            np.testing.assert_array_equal(w["features"].numpy(), windows[e][k])
            assert w[MASK_KEY].tolist() == [i >= N - 1 - k for i in range(N)]
    # the full windows alone are the last 12 − N + 1 of each episode
    full = WindowDataset(rollout, window=N, split="all")
    assert len(full) == 2 * (12 - N + 1)
    torch.testing.assert_close(full[0]["features"], wd[N - 1]["features"], rtol=0, atol=0)
    # sampled padded windows: each one is the env's window at its last tick
    torch.manual_seed(0)
    padded_seen = 0
    for td in window_batches(rollout, batch_size=32, window=N, split="all", num_batches=3,
                             pad_start=True, keys=["features", "step"]):  # fmt: skip
        assert td.shape == (32, N) and set(td.keys()) == {"features", "step", "traj_id", MASK_KEY}
        for b in range(32):
            e, k = int(td["traj_id"][b, -1]), int(td["step"][b, -1])
            np.testing.assert_array_equal(td["features"][b].numpy(), windows[e][k])
            assert td[MASK_KEY][b].tolist() == [i >= N - 1 - k for i in range(N)]
            padded_seen += k < N - 1
    assert padded_seen > 0


def test_padded_windows_of_a_collected_dataset_repeat_its_first_row(ds):
    wd = WindowDataset(ds, window=N, split="all", pad_start=True, keys=["features", "step"])
    assert len(wd) == ds.ticks.shape[0]
    f = ds.ticks["features"]
    for k in (0, 4, N - 1, N, 57):
        w = wd[100 + k]  # trajectory 1 starts at row 100
        assert int(w["traj_id"][-1]) == 1 and int(w["step"][-1]) == k
        real = f[100 + max(0, k - N + 1) : 100 + k + 1]
        expect = torch.cat([f[100:101].expand(N - real.shape[0], -1), real])
        assert torch.equal(w["features"], expect)
        assert int(w[MASK_KEY].sum()) == min(k + 1, N)


# -- indexing and refusals --------------------------------------------------------------------


def test_window_dataset_takes_slices_and_index_tensors(ds):
    wd = WindowDataset(ds, window=N, split="all", keys=["features"])
    n = len(wd)
    assert n == 3 * (100 - N + 1)
    every = wd[:]
    assert every.shape == (n, N)
    assert torch.equal(every[5]["features"], wd[5]["features"])
    assert torch.equal(wd[-1]["features"], wd[n - 1]["features"])
    assert wd[2:7].shape == (5, N) and torch.equal(wd[2:7]["features"], every[2:7]["features"])
    pick = [0, 91, 200]
    for index in (pick, torch.tensor(pick), np.array(pick)):
        assert torch.equal(wd[index]["features"], every[pick]["features"])
    assert torch.equal(wd[torch.tensor(3)]["features"], wd[3]["features"])
    mask = torch.zeros(n, dtype=torch.bool)
    mask[[4, 9]] = True
    assert torch.equal(wd[mask]["features"], every[[4, 9]]["features"])
    assert wd[[]].shape == (0, N)
    with pytest.raises(IndexError):
        wd[n]
    with pytest.raises(ValueError, match="index: expected an int, a slice"):
        wd[1.5]
    with pytest.raises(ValueError, match=f"index: expected a bool mask of length {n}"):
        wd[torch.ones(3, dtype=torch.bool)]


def test_bad_window_arguments_are_refused(ds):
    # refused at the call, before any batch is asked for
    with pytest.raises(ValueError, match="window: expected a positive int, got 0"):
        window_batches(ds, window=0)
    with pytest.raises(ValueError, match="batch_size: expected a positive int, got 0"):
        window_batches(ds, batch_size=0)
    with pytest.raises(ValueError, match="num_batches: expected None or an int >= 0, got -1"):
        window_batches(ds, num_batches=-1)
    with pytest.raises(ValueError, match=r"keys: expected tick columns .* got unknown \['x'\]"):
        window_batches(ds, keys=["features", "x"])
    with pytest.raises(ValueError, match="window: expected a positive int, got 0"):
        WindowDataset(ds, window=0)
    with pytest.raises(
        ValueError, match=r"window: expected at most 100 ticks .* split 'all'.*, got 5000"
    ):
        WindowDataset(ds, window=5000, split="all")
    with pytest.raises(ValueError, match="window: expected at most 100 ticks"):
        window_batches(ds, window=5000)
    with pytest.raises(ValueError, match="split='test': expected at least one trajectory"):
        WindowDataset(ds, split="test", test_per_terrain=0)
    with pytest.raises(ValueError, match="split: expected one of"):
        WindowDataset(ds, split="validation")
    # padded, a window longer than every trajectory still has one window per tick
    assert len(WindowDataset(ds, window=150, split="all", pad_start=True)) == 300
