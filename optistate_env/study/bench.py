"""The whole online pipeline's real-time factor on one core (``optistate bench only=online``):
the world with depth at 60 Hz, the ViT encoder, the OptiState KF, the GRU policy (full variant,
with latents) and the MPC, in ``OptiState/ClosedLoop-v0`` with the GRU's estimate fed to the MPC.
Untrained weights: the timing does not depend on them (the robot's gait might, so the trial is
short and falls are reported, not hidden)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["bench_online", "untrained_checkpoints"]


def untrained_checkpoints(folder: str | Path) -> tuple[str, str]:
    """(ViT checkpoint, full-variant GRU checkpoint) with untrained weights and an identity
    normaliser (shift 0, scale 1), for timing."""
    from optistate_env.learning.checkpoint import save_checkpoint as save_gru
    from optistate_env.learning.gru import GRUConfig, GRUEstimator, Normaliser, input_layout
    from optistate_env.perception.encoder import save_checkpoint as save_vit
    from optistate_env.perception.vit import ViTAutoencoder, ViTConfig

    folder = Path(folder)
    torch.manual_seed(0)
    vit = save_vit(folder / "vit.pt", ViTAutoencoder(ViTConfig()))
    cfg = GRUConfig(variant="full", normaliser="standard")
    n_in = len(input_layout(cfg)[0])
    norm = Normaliser(
        "standard",
        torch.zeros(n_in),
        torch.ones(n_in),
        torch.zeros(12),
        torch.ones(12),
        {"dataset": "untrained (bench)"},
    )
    gru = save_gru(folder / "gru.pt", GRUEstimator(cfg, norm))
    return str(vit), str(gru)


def bench_online(seconds: float = 2.0) -> dict[str, Any]:
    """Simulated seconds per wall second of the full online loop, one torch thread."""
    import gymnasium as gym
    from tensordict import TensorDict

    import optistate_env  # noqa: F401
    from optistate_env.data.policies import learned_policy

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            vit, gru = untrained_checkpoints(tmp)
            policy = learned_policy(gru)
            env = gym.make(
                "OptiState/ClosedLoop-v0",
                terrain="flat",
                encoder=vit,
                episode_seconds=seconds + 1.0,
            )
            obs, info = env.reset(seed=0)
            # the first 0.2 s fed by the truth (the robot settles), then the GRU
            for _ in range(40):
                obs, _, _, _, info = env.step(info["true_state"])
            t0 = time.perf_counter()
            n, fell = 0, False
            while n * 0.005 < seconds:
                td = TensorDict(
                    {
                        "sensor_window": torch.from_numpy(obs["sensor_window"]),
                        "depth_latent": torch.from_numpy(obs["depth_latent"]),
                    },
                    [],
                )
                with torch.no_grad():
                    action = policy(td)["action"].numpy()
                obs, _, term, _, info = env.step(np.nan_to_num(action))
                n += 1
                if term:
                    fell = True
                    obs, info = env.reset(seed=1)
            wall = time.perf_counter() - t0
            env.close()
    finally:
        torch.set_num_threads(threads)
    return {
        "real_time_factor": n * 0.005 / wall,
        "ticks": n,
        "wall_seconds": wall,
        "untrained_gru_made_it_fall": fell,
        "target_real_time_factor": 1.0,
    }
