"""Env and data-pipeline timings for ``optistate bench only=env,pipeline``: env steps per
second (with and without depth), collector frames per second with 1 and 2 workers against the
bare env, and the latency of sampling a batch of windows from a dataset on disk."""

from __future__ import annotations

import tempfile
import time
from typing import Any

import gymnasium as gym
import numpy as np

from optistate_env.data.collect import collect
from optistate_env.data.loaders import window_batches

__all__ = ["bench_env", "bench_pipeline"]


def _env_rate(steps: int, repeats: int = 1, **kwargs: Any) -> dict[str, float]:
    """Steps per second of one env (KF pass-through actions) over ``repeats`` consecutive runs
    of ``steps`` steps: the median and best wall-clock rates, and the median rate per second
    of this process's CPU time (a shared machine's other work moves the wall-clock ones)."""
    env = gym.make("OptiState/Estimation-v0", **kwargs)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(obs["kf_state"])
    rates, cpu_rates = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            obs, _, term, trunc, _ = env.step(obs["kf_state"])
            if term or trunc:
                obs, _ = env.reset()
        rates.append(steps / (time.perf_counter() - t0))
        cpu_rates.append(steps / (time.process_time() - c0))
    env.close()
    return {
        "median": float(np.median(rates)),
        "best": float(np.max(rates)),
        "cpu_median": float(np.median(cpu_rates)),
    }


def bench_env(steps: int = 1000, repeats: int = 5) -> dict[str, Any]:
    """Env steps per second on flat ground, one process, KF pass-through actions (median of
    ``repeats`` runs of ``steps`` steps; with depth: a quarter of the steps)."""
    plain = _env_rate(steps, repeats, terrain="flat", episode_seconds=60.0)
    depth = _env_rate(
        max(steps // 4, 50), repeats, terrain="flat", episode_seconds=60.0, depth=True
    )
    return {
        "steps_per_s": plain["median"],
        "steps_per_s_best": plain["best"],
        "steps_per_cpu_s": plain["cpu_median"],
        "steps_per_s_with_depth": depth["median"],
        "real_time_factor": plain["median"] * 0.005,
        "runs": repeats,
        "steps_per_run": steps,
        "target_steps_per_s": 2000.0,
    }


def bench_pipeline(seconds: float = 6.0, repeats: int = 3) -> dict[str, Any]:
    """Collector frames per second (1 and 2 workers, no depth, no baseline filter, KF policy;
    process start-up excluded by timing from the first batch) against the bare env in the same
    configuration, and window-sample latency. (``optistate collect`` runs the baseline filter
    too by default; it costs both sides the same, so it is left out of the ratio.)

    The machine's speed drifts by ±15 % within a minute, so each collector run is paired with
    a bare-env run just before it, ``repeats`` times, and the ratios are the medians of the
    pairs' ratios."""
    out: dict[str, Any] = {}
    bare_all: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            fps, ratios = [], []
            for r in range(repeats):
                bare = _env_rate(400, 3, terrain="flat", episode_seconds=60.0)["median"]
                timing: dict[str, float] = {}
                collect(
                    {"out": f"{tmp}/w{workers}_{r}", "terrains": "flat", "seconds": seconds,
                     "trajectories": workers, "workers": workers, "depth": False,
                     "baseline": False, "frames_per_batch": 200, "progress": False,
                     "_timing": timing}
                )  # fmt: skip
                bare_all.append(bare)
                fps.append(timing["frames_per_s"])
                ratios.append(timing["frames_per_s"] / bare)
            out[f"collector_{workers}w_frames_per_s"] = float(np.median(fps))
            out[f"collector_{workers}w_over_bare_env"] = float(np.median(ratios))
            out[f"collector_{workers}w_over_bare_env_runs"] = ratios
        out["bare_env_steps_per_s"] = float(np.median(bare_all))
        lat = []
        it = window_batches(f"{tmp}/w2_0", batch_size=64, window=10, split="all", num_batches=60)
        next(it)
        for _ in range(50):
            t0 = time.perf_counter()
            next(it)
            lat.append(time.perf_counter() - t0)
        out["window_batch64_sample_ms_median"] = float(np.median(lat) * 1e3)
    out["target_collector_over_bare_env"] = 0.9
    return out
