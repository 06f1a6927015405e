"""The ``scale`` bench (opt-in): collection frames per second with ``engine=ray`` against
``engine=local``, 1 and 2 workers, in the same run (docs/scale.md)."""

from __future__ import annotations

import tempfile
import time
from typing import Any

import numpy as np

from optistate_env.data.collect import collect

__all__ = ["bench_scale"]


def bench_scale(
    seconds: float = 4.0, per_worker: int = 2, repeats: int = 2, frames_per_batch: int = 200
) -> dict[str, Any]:
    """Frames (ticks) per second of ``optistate collect`` on flat ground, no depth, no
    baseline filter, KF policy, ``per_worker`` trajectories of ``seconds`` per worker, with 1 and
    2 workers, for ``engine=local`` and ``engine=ray`` (a local Ray with 2 CPUs, started once and
    warmed up by one untimed collection, so its workers' imports are not timed).

    ``*_frames_per_s``: ticks written over the wall time of the whole ``collect`` call (the
    local collectors' process start-up included, as a user pays it; Ray's task dispatch, one
    env per trajectory and the staging and copying of each trajectory included).
    ``local_*_steady_frames_per_s``: the local collectors from their first batch on (start-up
    excluded, as ``bench only=pipeline`` times them). Medians of ``repeats`` runs, the engines
    alternating within each repeat. ``ray_over_local_steady_{1,2}w``: Ray's whole call against
    the local collectors' steady rate (Ray pays all of its overhead, local none of its
    start-up: 1 - this ratio bounds Ray's overhead from above); ``ray_over_local_wall_*``: the
    wall rates' ratio (the local start-up included)."""
    import ray

    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    base = {"terrains": "flat", "seconds": float(seconds), "depth": False, "baseline": False,
            "frames_per_batch": int(frames_per_batch), "progress": False}  # fmt: skip
    runs: dict[str, list[float]] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            collect({**base, "out": f"{tmp}/warm", "trajectories": 2, "workers": 2,
                     "engine": "ray", "seed": 900})  # fmt: skip
            for r in range(repeats):
                for workers in (1, 2):
                    for engine in ("local", "ray"):
                        timing: dict[str, float] = {}
                        t0 = time.perf_counter()
                        w = collect({**base, "out": f"{tmp}/{engine}_{workers}_{r}",
                                     "trajectories": per_worker * workers, "workers": workers,
                                     "engine": engine, "_timing": timing})  # fmt: skip
                        fps = w["ticks"] / (time.perf_counter() - t0)
                        runs.setdefault(f"{engine}_{workers}w_frames_per_s", []).append(fps)
                        if engine == "local":
                            runs.setdefault(f"local_{workers}w_steady_frames_per_s", []).append(
                                timing["frames_per_s"]
                            )
    finally:
        if started:
            ray.shutdown()
    out: dict[str, Any] = {k: float(np.median(v)) for k, v in runs.items()}
    out["runs"] = runs
    for w in (1, 2):
        ray_fps = out[f"ray_{w}w_frames_per_s"]
        out[f"ray_over_local_steady_{w}w"] = ray_fps / out[f"local_{w}w_steady_frames_per_s"]
        out[f"ray_over_local_wall_{w}w"] = ray_fps / out[f"local_{w}w_frames_per_s"]
    out["settings"] = {"seconds": seconds, "per_worker": per_worker, "repeats": repeats,
                       "frames_per_batch": frames_per_batch, "ray_cpus": 2}  # fmt: skip
    return out
