"""The GRU as a TensorDict policy in both envs, and the NumPy helper."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from optistate_env.conventions import N_FEATURES
from optistate_env.data.policies import learned_policy
from optistate_env.envs.torchrl import make_torchrl_env
from optistate_env.learning import GRUConfig, GRUEstimator, fit_normaliser, save_checkpoint
from optistate_env.learning.policy import LearnedEstimator, load_policy


def _checkpoint(tmp_path, variant: str = "no_vision") -> str:
    cfg = GRUConfig(variant=variant, hidden=8, layers=1)
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(100, N_FEATURES, generator=g)
    truth = feats[:, :12].double()
    lat = torch.randn(100, 128, generator=g) if cfg.uses_vision else None
    norm = fit_normaliser(cfg, feats, truth, lat, fitted_on={"split": "train"})
    return str(save_checkpoint(tmp_path / f"{variant}.pt", GRUEstimator(cfg, norm)))


@pytest.mark.parametrize("env_id", ["OptiState/Estimation-v0", "OptiState/ClosedLoop-v0"])
def test_policy_runs_in_the_envs(tmp_path, env_id):
    policy = load_policy(_checkpoint(tmp_path))
    env = make_torchrl_env(env_id, terrain="flat", episode_seconds=1.0)
    env.set_seed(0)
    td = env.rollout(4, policy)
    assert td["action"].shape == (4, 12) and td["action"].dtype == torch.float32
    assert td["mu"].shape == (4, 12) and torch.all(td["mu"] >= 0)
    assert torch.all(torch.isfinite(td["action"]))
    # the data layer's learned policy is this one
    assert learned_policy(_checkpoint(tmp_path)).out_keys == ["action", "mu"]


def test_vision_policy_reads_depth_latent_and_estimate_helper(tmp_path):
    path = _checkpoint(tmp_path, "full")
    policy = load_policy(path)
    assert policy.in_keys == ["sensor_window", "depth_latent"]
    td = TensorDict(
        {"sensor_window": torch.randn(3, 10, N_FEATURES), "depth_latent": torch.randn(3, 10, 128)},
        [3],
    )
    policy(td)
    assert td["action"].shape == (3, 12) and td["action"].dtype == torch.float32
    est = LearnedEstimator.load(path)
    w, lat = td["sensor_window"][0].numpy(), td["depth_latent"][0].numpy()
    xbar, mu = est.estimate(w, lat)
    assert xbar.shape == (12,) and mu.shape == (12,)
    np.testing.assert_allclose(xbar, td["action"][0].numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="depth latents"):
        est.estimate(w)
    with pytest.raises(ValueError, match=r"\(\.\.\., 10, 58\)"):
        est.estimate(np.zeros((5, N_FEATURES), np.float32), np.zeros((5, 128), np.float32))
