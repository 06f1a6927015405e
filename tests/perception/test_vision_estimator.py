"""A vision GRU as the env's own estimator (``estimator=gru:...`` or ``gru_gated:...`` with
``encoder=``): the env hands it each tick's depth latent before its step, and its estimate is the
checkpoint's x̄ on the window and latents another env (the OptiState KF's) observes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from optistate_env.learning.policy import LearnedEstimator
from tests.test_estimators import _gru_checkpoint


def test_a_vision_gru_runs_as_the_envs_estimator_on_the_envs_latents(tmp_path, checkpoint):
    ckpt = _gru_checkpoint(tmp_path, "full")
    kw = {"terrain": "flat", "feedback": "truth", "episode_seconds": 0.1,
          "encoder": str(checkpoint)}  # fmt: skip
    learned = LearnedEstimator.load(ckpt)
    # the gate never passes at this threshold: gru_gated's output is the GRU's x̄ too
    for spec in (f"gru:checkpoint={ckpt}", f"gru_gated:checkpoint={ckpt}:threshold=1e9"):
        mine = gym.make("OptiState/Estimation-v0", estimator=spec, **kw)
        ref = gym.make("OptiState/Estimation-v0", **kw)
        (a, _), (b, _) = mine.reset(seed=3), ref.reset(seed=3)
        for _ in range(12):  # across a new frame (60 Hz: every 3–4 ticks)
            xbar, _ = learned.estimate(b["sensor_window"], b["depth_latent"])
            np.testing.assert_array_equal(a["kf_state"], xbar.astype(np.float32))
            np.testing.assert_array_equal(a["depth_latent"], b["depth_latent"])
            a, *_ = mine.step(np.zeros(12, np.float32))
            b, *_ = ref.step(np.zeros(12, np.float32))
        mine.close()
        ref.close()
