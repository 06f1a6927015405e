"""OptiState over any base filter: replayed feature rows, the base in the checkpoint, refusals."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

import optistate_env  # noqa: F401  (registers the envs)
from optistate_env import estimators
from optistate_env.data.dataset import open_dataset
from optistate_env.data.metrics import split_rows, split_windows
from optistate_env.data.policies import make_policy
from optistate_env.data.rebase import base_features, check_base, stored_base, with_base
from optistate_env.estimation.recording import replay
from optistate_env.learning.checkpoint import load_checkpoint, validate_checkpoint
from optistate_env.learning.gru import GRUConfig
from optistate_env.learning.policy import LearnedEstimator, load_policy
from tests.learning.configs import tiny_config
from trainers.train_gru import make_splits, train


def test_a_replayed_optistate_kf_rebuilds_the_stored_rows_bit_for_bit(small_dataset):
    ds = open_dataset(small_dataset)
    rebuilt = base_features(ds, "optistate_kf")
    assert sorted(rebuilt) == ds.trajectory_ids().tolist()
    for tid, (feats, cov) in rebuilt.items():
        assert stored_base(ds, tid) == "optistate_kf"
        rows = ds.ticks[ds.ticks["traj_id"] == tid]
        assert feats.dtype == torch.float32 and torch.equal(feats, rows["features"])
        assert torch.equal(cov, rows["kf_cov"])
    assert with_base(ds, "optistate_kf") is ds  # the stored rows are that filter's: no replay


def test_another_base_changes_only_the_estimate_columns(small_dataset):
    ds = open_dataset(small_dataset)
    other = with_base(ds, "linear_kf")
    assert other.meta["base"] == "linear_kf" and "base" not in ds.meta
    f, stored = other.ticks["features"], ds.ticks["features"]
    assert torch.equal(f[:, 12:], stored[:, 12:])  # inputs only: the same for every base
    assert not torch.equal(f[:, :12], stored[:, :12])
    # the env's baseline filter is the linear KF on the same inputs: the same estimate
    assert torch.equal(f[:, :12], ds.ticks["baseline_state"].to(torch.float32))
    assert not torch.equal(other.ticks["kf_cov"], ds.ticks["kf_cov"])
    inekf = with_base(ds, "inekf").ticks["features"]
    assert torch.isfinite(inekf).all() and torch.equal(inekf[:, 12:], stored[:, 12:])


def test_a_base_that_cannot_be_one_is_refused(small_dataset, tmp_path):
    assert check_base("inekf") == "inekf"
    with pytest.raises(ValueError, match="unknown estimator 'nope'"):
        check_base("nope")
    with pytest.raises(ValueError, match="'truth' cannot be a base filter: it reads the ground"):
        check_base("truth")
    for name in estimators.NEEDS_CHECKPOINT:
        with pytest.raises(ValueError, match=f"{name!r} cannot be a base filter: it is a learned"):
            check_base(name)
    cfg = tiny_config(small_dataset, tmp_path / "out", **{"model.base": "truth"})
    with pytest.raises(ValueError, match=r"model.base: 'truth' cannot be a base"):
        train(cfg)
    assert not (tmp_path / "out").exists()  # refused before any work


def test_a_checkpoint_before_the_base_key_is_over_the_optistate_kf(small_dataset, tmp_path):
    out = tmp_path / "old"
    train(tiny_config(small_dataset, out, **{"optim.steps": 2, "checkpoint.eval_every": 2}))
    doc = load_checkpoint(out / "last.pt")
    assert doc["model_config"]["base"] == "optistate_kf"
    del doc["model_config"]["base"]  # as written by earlier versions
    assert validate_checkpoint(doc).base == "optistate_kf"
    assert LearnedEstimator.load(doc).base == "optistate_kf"


@pytest.fixture(scope="module")
def linear_kf_run(small_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("base") / "linear"
    over = {"model.base": "linear_kf", "optim.steps": 20, "checkpoint.eval_every": 10}
    result = train(tiny_config(small_dataset, out, **over))
    return out / "last.pt", result


def test_training_over_another_base_scores_it_and_records_it(small_dataset, linear_kf_run):
    ckpt, result = linear_kf_run
    doc = load_checkpoint(ckpt)
    assert doc["model_config"]["base"] == "linear_kf" and result["base"] == "linear_kf"
    # the held-out reference is the base: the linear KF's RMSE on the held-out windows
    ds = open_dataset(small_dataset)
    cfg = tiny_config(small_dataset, "unused")
    _, test_ids = make_splits(cfg, ds)
    w = split_windows(split_rows(ds, test_ids), 10)
    truth = w["truth"].numpy()
    base = split_windows(split_rows(with_base(ds, "linear_kf"), test_ids), 10)["features"]
    err = base[:, -1, :12].double().numpy() - truth
    err[:, :3] = (err[:, :3] + np.pi) % (2 * np.pi) - np.pi
    want = np.sqrt(np.mean(err**2, axis=0)).mean()
    assert result["heldout_last"]["rmse_kf"]["mean"] == pytest.approx(want, rel=1e-6)


def test_windows_of_another_base_are_refused_with_the_reason(linear_kf_run, builtin_robot):
    ckpt, _ = linear_kf_run
    reason = "trained over the base filter 'linear_kf'.*come from 'optistate_kf'"
    with pytest.raises(ValueError, match=reason):
        LearnedEstimator.load(ckpt)  # the default windows: the env's OptiState KF
    with pytest.raises(ValueError, match=reason):
        load_policy(ckpt)
    with pytest.raises(ValueError, match=reason):
        make_policy("gru", str(ckpt))  # what a collection's env (the OptiState KF) would feed
    with pytest.raises(ValueError, match=reason):
        estimators.make("gru", builtin_robot, checkpoint=str(ckpt), base="optistate_kf")
    with pytest.raises(ValueError, match="features_from= was renamed base="):
        estimators.make("gru", builtin_robot, checkpoint=str(ckpt), features_from="linear_kf")
    assert LearnedEstimator.load(ckpt, base="linear_kf").base == "linear_kf"
    env = gym.make("OptiState/Estimation-v0", estimator="linear_kf", episode_seconds=0.05)
    name = env.unwrapped.estimator_name
    assert name == "linear_kf"
    obs, _ = env.reset(seed=0)
    td = load_policy(ckpt, base=name)(
        TensorDict({k: torch.from_numpy(obs[k]) for k in ("sensor_window", "kf_cov")})
    )
    assert td["action"].shape == (12,)
    env.close()


def test_the_wrapper_runs_its_base_and_equals_the_windows_of_the_replayed_dataset(
    small_dataset, linear_kf_run, builtin_robot
):
    ckpt, _ = linear_kf_run
    est = estimators.make("gru", builtin_robot, checkpoint=str(ckpt))
    assert est.base == "linear_kf" and type(est.filter).__name__ == "LinearKF"
    ds = open_dataset(small_dataset)
    rec = ds.recording(1)
    xbar = replay(rec, est)
    rows = with_base(ds, "linear_kf").ticks
    feats = rows["features"][rows["traj_id"] == 1].numpy()
    windows = np.ascontiguousarray(
        np.lib.stride_tricks.sliding_window_view(feats, 10, axis=0).transpose(0, 2, 1)
    )
    want, _ = LearnedEstimator.load(ckpt, base="linear_kf").estimate(windows)
    np.testing.assert_allclose(xbar[9:], want, rtol=1e-5, atol=1e-5)


def test_the_wrappers_position_low_pass_equals_the_evaluations(
    small_dataset, linear_kf_run, builtin_robot
):
    from optistate_env.learning.smoothing import smooth_positions

    ckpt, _ = linear_kf_run
    tau = 0.01  # s: 2 ticks, so the start (partial windows online) is forgotten by tick 60
    est = estimators.make("gru", builtin_robot, checkpoint=str(ckpt), position_tau=tau)
    ds = open_dataset(small_dataset)
    online = replay(ds.recording(1), est)
    rows = with_base(ds, "linear_kf").ticks
    feats = rows["features"][rows["traj_id"] == 1].numpy()
    windows = np.ascontiguousarray(
        np.lib.stride_tricks.sliding_window_view(feats, 10, axis=0).transpose(0, 2, 1)
    )
    xbar, _ = LearnedEstimator.load(ckpt, base="linear_kf").estimate(windows)
    offline = smooth_positions(xbar, feats[9:, :12], tau)
    assert len(offline) > 100
    np.testing.assert_allclose(online[60:], offline[51:], rtol=1e-5, atol=1e-5)
    assert not np.allclose(offline[:, 3:6], xbar[:, 3:6], atol=1e-5)  # it does smooth
    with pytest.raises(ValueError, match="position_tau: expected a number of seconds"):
        estimators.make("gru", builtin_robot, checkpoint=str(ckpt), position_tau=-1)


def test_a_no_kf_model_takes_windows_of_any_base():
    cfg = GRUConfig(variant="no_kf", base="linear_kf", residual="none")
    assert not cfg.uses_kf
    with pytest.raises(ValueError, match=r"model.base: expected an estimator name"):
        GRUConfig(base="")
