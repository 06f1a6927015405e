"""The whole online pipeline's real-time factor on one core (``optistate bench only=online``):
the world with depth at 60 Hz, the ViT encoder, the OptiState KF, the GRU (full variant, with
latents) and the MPC, in ``OptiState/ClosedLoop-v0`` with the GRU's estimate fed to the MPC.

How it is measured:

- **One core.** The process is pinned to one CPU for the run (``os.sched_setaffinity``, so the
  Mesa renderer's threads, created inside, share it too) and torch runs one thread.
- **The GRU policy** on each tick's observation: the windowed model (window 10) on the env's
  ``sensor_window`` and ``depth_latent`` through
  :meth:`~optistate_env.learning.policy.LearnedEstimator.estimate`, which at batch 1 runs the
  compiled recurrent core (``learning/fast_gru.py``). In this loop it measured about 0.8 ms a
  tick against 1.0-1.8 ms for the exact streaming mode (``GRUStreamer("window")``, ten lanes of
  ``nn.GRU``), whose output is the same.
- **Untrained weights, KF-like output.** Timing does not depend on the weights, but the gait
  does: a GRU that outputs noise makes the robot fall and the env reset inside the timed loop.
  The bench's GRU predicts every component as a residual on x̂ with a near-zero head, so the
  robot walks on (almost) the KF's estimate; falls are still counted and reported.
- Per-component wall times (render, encode, GRU, the rest of the env step) are reported beside
  the total.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from optistate_env.learning.checkpoint import save_checkpoint as save_gru
from optistate_env.learning.gru import GRUConfig, GRUEstimator, Normaliser, input_layout
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.perception.encoder import save_checkpoint as save_vit
from optistate_env.perception.vit import ViTAutoencoder, ViTConfig

__all__ = ["bench_online", "one_core", "untrained_checkpoints"]


def untrained_checkpoints(folder: str | Path) -> tuple[str, str]:
    """(ViT checkpoint, full-variant GRU checkpoint) with untrained weights and an identity
    normaliser (shift 0, scale 1), for timing. The GRU predicts residuals on x̂ for every
    component with a near-zero head, so its estimate stays close to the KF's."""
    folder = Path(folder)
    torch.manual_seed(0)
    vit = save_vit(folder / "vit.pt", ViTAutoencoder(ViTConfig()))
    cfg = GRUConfig(variant="full", normaliser="standard", residual="all")
    n_in = len(input_layout(cfg)[0])
    norm = Normaliser(
        "standard",
        torch.zeros(n_in),
        torch.ones(n_in),
        torch.zeros(12),
        torch.ones(12),
        {"dataset": "untrained (bench)"},
    )
    model = GRUEstimator(cfg, norm)
    with torch.no_grad():
        model.init_head(torch.zeros(12), gain=1e-3)
    gru = save_gru(folder / "gru.pt", model)
    return str(vit), str(gru)


@contextlib.contextmanager
def one_core() -> Iterator[int | None]:
    """Pin this process to one of its CPUs (the last) for the block; yields the CPU, or None
    where affinity cannot be set (then the figure is not a one-core one, and says so)."""
    if not hasattr(os, "sched_getaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    cpu = max(before)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError:
        yield None
        return
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, before)


def bench_online(seconds: float = 2.0) -> dict[str, Any]:
    """Simulated seconds per wall second of the full online loop on one core."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    times = dict.fromkeys(("render_encode_and_env", "gru"), 0.0)
    try:
        with tempfile.TemporaryDirectory() as tmp, one_core() as cpu:
            vit, gru = untrained_checkpoints(tmp)
            estimator = LearnedEstimator.load(gru)
            env = gym.make(
                "OptiState/ClosedLoop-v0",
                terrain="flat",
                encoder=vit,
                episode_seconds=seconds + 1.0,
            )
            base = env.unwrapped
            render, encode = _timed(base.world, "render_depth"), _timed(base.encoder, "encode")

            def gru_step(obs: dict[str, np.ndarray]) -> np.ndarray:
                xbar, _ = estimator.estimate(obs["sensor_window"], obs["depth_latent"])
                return xbar

            obs, info = env.reset(seed=0)
            # the first 0.2 s fed by the truth (the robot settles)
            for _ in range(40):
                gru_step(obs)
                obs, _, _, _, info = env.step(info["true_state"])
            render.reset(), encode.reset()
            n, falls = 0, 0
            t0 = time.perf_counter()
            while n * 0.005 < seconds:
                t1 = time.perf_counter()
                action = gru_step(obs)
                t2 = time.perf_counter()
                obs, _, term, _, info = env.step(action)
                times["gru"] += t2 - t1
                times["render_encode_and_env"] += time.perf_counter() - t2
                n += 1
                if term:
                    falls += 1
                    obs, info = env.reset(seed=falls)
            wall = time.perf_counter() - t0
            env.close()
    finally:
        torch.set_num_threads(threads)
    sim = n * 0.005
    env_s = times["render_encode_and_env"] - render.seconds - encode.seconds
    return {
        "real_time_factor": sim / wall,
        "ticks": n,
        "wall_seconds": wall,
        "one_core": cpu is not None,
        "falls": falls,
        "frames": render.calls,
        "render_ms_per_frame": 1e3 * render.seconds / max(render.calls, 1),
        "encode_ms_per_frame": 1e3 * encode.seconds / max(encode.calls, 1),
        "gru_us_per_tick": 1e6 * times["gru"] / max(n, 1),
        "env_us_per_tick_without_camera": 1e6 * env_s / max(n, 1),
        "wall_s_per_sim_s": {
            "render": render.seconds / sim,
            "encode": encode.seconds / sim,
            "gru": times["gru"] / sim,
            "env_without_camera": env_s / sim,
        },
        "target_real_time_factor": 1.0,
    }


class _timed:
    """Replaces ``obj.name`` by a wrapper that adds up its calls and wall time (left in place:
    the env is closed after the bench)."""

    def __init__(self, obj: Any, name: str) -> None:
        self.fn = getattr(obj, name)
        self.reset()
        setattr(obj, name, self)

    def reset(self) -> None:
        self.calls, self.seconds = 0, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t
            self.calls += 1
