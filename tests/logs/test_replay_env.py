"""``OptiState/Replay-v0``: the observation keys of Estimation-v0, the estimator stepped through
env.step equal to the replay, the env checker, and the refusals (depth, a vision GRU, the truth
on a log without one)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import optistate_env  # noqa: F401  (registers the envs)
from optistate_env import estimators
from optistate_env.envs import REPLAY_ID
from optistate_env.estimation.recording import replay
from optistate_env.logs import open_log
from optistate_env.logs.csvlog import TRUTH_FILE, export_csv, import_csv


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory, sim_recording, robot_model):
    root = tmp_path_factory.mktemp("replay")
    export_csv(sim_recording, robot_model, root / "csv")
    import_csv(root / "csv", robot_model, root / "log", progress=False)
    return root / "log"


@pytest.mark.parametrize("name", ["optistate_kf", "inekf"])
def test_replay_env_steps_the_estimator_as_the_replay(log_dir, robot_model, name):
    env = gym.make(REPLAY_ID, log=str(log_dir), estimator=name)
    sim = gym.make("OptiState/Estimation-v0")
    assert set(env.observation_space.spaces) == set(sim.observation_space.spaces)
    sim.close()
    obs, info = env.reset(seed=0)
    rec = open_log(log_dir).recording()
    expected = replay(rec, estimators.make(name, robot_model))
    got, rewards = [info["kf_state"]], []
    truncated = False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(obs["kf_state"])
        assert not terminated and env.observation_space.contains(obs)
        got.append(info["kf_state"])
        rewards.append(reward)
    np.testing.assert_array_equal(np.array(got), expected)
    assert len(got) == len(rec) and info["has_truth"] and max(rewards) <= 0
    # the truth as the action scores 0
    env.reset()
    _, reward, *_ = env.step(rec["true_state"][0])
    assert reward == 0.0
    env.close()


def test_replay_env_passes_the_checker(log_dir):
    env = gym.make(REPLAY_ID, log=str(log_dir)).unwrapped
    check_env(env, skip_render_check=True)


def test_replay_env_refusals(tmp_path, log_dir, sim_recording, robot_model):
    with pytest.raises(ValueError, match="needs depth frames, and this log has none"):
        gym.make(REPLAY_ID, log=str(log_dir), depth=True)
    with pytest.raises(ValueError, match="not an imported log"):
        gym.make(REPLAY_ID, log=str(tmp_path))
    export_csv(sim_recording, robot_model, tmp_path / "csv")
    (tmp_path / "csv" / TRUTH_FILE).unlink()
    import_csv(tmp_path / "csv", robot_model, tmp_path / "log", progress=False)
    with pytest.raises(ValueError, match="reads the ground truth, and this log has none"):
        gym.make(REPLAY_ID, log=str(tmp_path / "log"), estimator="truth")
    env = gym.make(REPLAY_ID, log=str(tmp_path / "log"), estimator="inekf")
    obs, info = env.reset()
    obs, reward, *_ = env.step(obs["kf_state"])
    assert reward == 0.0 and not info["has_truth"] and np.isfinite(obs["kf_state"]).all()
    env.close()


def test_a_vision_gru_is_refused_on_a_log_without_depth(tmp_path, log_dir):
    import torch

    from optistate_env.learning.checkpoint import save_checkpoint
    from optistate_env.learning.gru import GRUConfig, GRUEstimator, fit_normaliser

    cfg = GRUConfig(hidden=4, layers=1, latent_dim=8, variant="full")
    assert cfg.uses_vision
    g = torch.Generator().manual_seed(0)
    f, t = torch.randn(50, 58, generator=g), torch.randn(50, 12, generator=g)
    lat = torch.randn(50, 8, generator=g)
    norm = fit_normaliser(cfg, f, t, lat, traj_id=torch.zeros(50, dtype=torch.int64),
                          fitted_on={"split": "train"})  # fmt: skip
    path = tmp_path / "vision.pt"
    save_checkpoint(path, GRUEstimator(cfg, norm))
    with pytest.raises(ValueError, match=r"vision variant .* this log has no depth"):
        gym.make(REPLAY_ID, log=str(log_dir), estimator=f"gru:checkpoint={path}")
