"""Collection: TorchRL collectors run an env with an estimator policy into a dataset on disk.

One collector per terrain (``Collector`` with one worker, ``MultiSyncCollector`` with several),
each worker an env of that terrain seeded apart. Every batch is split by trajectory; a trajectory
is written (contiguously, with its depth frames) when it ends, and the rest when the run ends.
"""

from __future__ import annotations

import functools
import logging
import time
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from optistate_env.data.dataset import DatasetWriter
from optistate_env.data.policies import make_policy
from optistate_env.envs.base import ENV_KWARGS
from optistate_env.sim.commands import paper_command_mode
from optistate_env.sim.terrain import TERRAINS, terrain_list

__all__ = ["COLLECT_DEFAULTS", "collect"]

log = logging.getLogger(__name__)

COLLECT_DEFAULTS: dict[str, Any] = {
    "out": "runs/dataset",
    "env": "OptiState/Estimation-v0",
    "terrains": "all",  # comma-separated, or "all"
    "trajectories": 1,  # per terrain
    "seconds": 20.0,  # per trajectory (episode length)
    "policy": "kf",  # kf | oracle | learned
    "checkpoint": None,  # for policy=learned
    "feedback": None,  # None: the env's default
    # paper (straight on slippery/incline, random elsewhere) | random | straight
    "command": "paper",
    "depth": True,  # store depth frames (60 Hz)
    "baseline": True,  # also run the baseline filter and store its estimate (baseline_state)
    "workers": 2,
    "frames_per_batch": 400,  # per worker
    "seed": 0,
    "append": False,  # add a shard to an existing dataset
    "progress": True,
    "_timing": None,  # a dict to receive frames_per_s after the first batch (benchmarks)
}


def _env_fn(env_id: str, seed: int, info_keys: list[str] | None = None, **kwargs: Any):
    """A worker's env, seeded on creation: the collector's first reset then continues the
    seeded stream (``Collector.set_seed`` would come after that reset), so a collection is
    reproducible from its seed."""
    from optistate_env.envs.torchrl import OptiStateTorchEnv

    env = OptiStateTorchEnv(env_id, info_keys, **kwargs)  # GymEnv's keys and values, cheaper
    env.set_seed(seed)
    return env


class _TrajectoryBuffer:
    """Rows of one running trajectory, until it ends."""

    def __init__(self) -> None:
        self.ticks: list[TensorDict] = []
        self.frames: list[tuple[np.ndarray, float, int]] = []
        self.n = 0


# The info keys a dataset stores (the collector carries only these: each key costs per step).
_INFO_KEYS = ["true_state", "command", "time", "depth_frame", "depth_new"]


def _rows_of(batch: TensorDict, depth: bool, baseline: bool) -> TensorDict:
    """Per-tick columns of a (T,) collector batch (root = the observation and its info; the
    collector keeps only reward and done flags under "next": ``fell`` is the transition's
    ``terminated``, the env's only cause of termination)."""
    nxt = batch["next"]
    rows = TensorDict(
        {
            "features": batch["sensor_window"][:, -1],
            "kf_cov": batch["kf_cov"],
            "true_state": batch["true_state"],
            "action": batch["action"],
            "command": batch["command"],
            "reward": nxt["reward"].reshape(-1),
            "time": batch["time"],
            "fell": nxt["terminated"].reshape(-1),
            "done": nxt["done"].reshape(-1),
            "depth_frame": batch["depth_frame"]
            if depth
            else torch.full_like(batch["depth_frame"], -1),
        },
        batch.batch_size,
    )
    if baseline:
        rows["baseline_state"] = batch["baseline_state"]
    return rows


def collect(cfg: dict[str, Any]) -> dict[str, Any]:
    """Run the collection described by ``cfg`` (keys of :data:`COLLECT_DEFAULTS`)."""
    from pathlib import Path

    from torchrl.collectors import Collector, MultiSyncCollector
    from tqdm import tqdm

    unknown = sorted(set(cfg) - set(COLLECT_DEFAULTS))
    if unknown:
        raise ValueError(
            f"collect: unknown setting(s) {unknown}: expected {sorted(COLLECT_DEFAULTS)}"
        )
    cfg = {**COLLECT_DEFAULTS, **cfg}
    out = Path(cfg["out"])
    if (out / "meta.json").exists() and not cfg["append"]:
        raise ValueError(f"{out} already holds a dataset: pass append=true to add to it")
    terrains = terrain_list(cfg["terrains"])
    workers = int(cfg["workers"])
    if workers < 1:
        raise ValueError(f"workers: expected at least 1, got {workers}")
    n_traj, seconds = int(cfg["trajectories"]), float(cfg["seconds"])
    if n_traj < 1 or seconds <= 0:
        raise ValueError("trajectories and seconds: expected positive values")
    dt = ENV_KWARGS["dt"]
    ticks_per_traj = round(seconds / dt)
    total_per_terrain = n_traj * ticks_per_traj
    fpb = int(cfg["frames_per_batch"]) * workers
    total_per_terrain = max(fpb, -(-total_per_terrain // fpb) * fpb)  # whole batches
    depth = bool(cfg["depth"])
    n_frames_cap = int(total_per_terrain * len(terrains) * dt * 60.0) + 16 * len(terrains) * workers
    writer = DatasetWriter(
        out,
        {k: v for k, v in cfg.items() if not k.startswith("_")},
        total_per_terrain * len(terrains),
        n_frames_cap if depth else 0,
        optional=("baseline_state",) if cfg["baseline"] else (),
    )
    policy = make_policy(cfg["policy"], cfg["checkpoint"])
    bar = tqdm(
        total=total_per_terrain * len(terrains),
        unit="tick",
        desc="collect",
        disable=not cfg["progress"],
    )
    written = {"trajectories": 0, "ticks": 0, "frames": 0, "falls": 0}
    for terrain in terrains:
        command = paper_command_mode(terrain) if cfg["command"] == "paper" else cfg["command"]
        kwargs = {
            "terrain": terrain,
            "episode_seconds": seconds,
            "depth": depth,
            "command": command,
            "baseline": bool(cfg["baseline"]),
        }
        if cfg["feedback"]:
            kwargs["feedback"] = cfg["feedback"]
        base_seed = int(cfg["seed"]) + 1000 * list(TERRAINS).index(terrain)
        info_keys = _INFO_KEYS + (["baseline_state"] if cfg["baseline"] else [])
        fns = [
            functools.partial(_env_fn, cfg["env"], base_seed + w, info_keys=info_keys, **kwargs)
            for w in range(workers)
        ]
        common = dict(
            frames_per_batch=fpb,
            total_frames=total_per_terrain,
            auto_register_policy_transforms=False,  # the policies are stateless
            trust_policy=True,  # ours write "action" only; skips the per-step output checks
            compact_obs=True,  # no ("next", obs) copies: the next root has them
        )
        if workers == 1:
            collector = Collector(fns[0], policy, **common)
        else:
            collector = MultiSyncCollector(fns, policy, **common)
        buffers: dict[int, _TrajectoryBuffer] = {}
        terrain_index = list(TERRAINS).index(terrain)

        def flush(tid: int, buffers=buffers, ti=terrain_index) -> None:
            buf = buffers.pop(tid)
            ticks = torch.cat(buf.ticks)
            ticks["terrain"] = torch.full((ticks.shape[0],), ti, dtype=torch.int64)
            frames = None
            if buf.frames:
                frames = TensorDict(
                    {
                        "depth_mm": torch.from_numpy(np.stack([f[0] for f in buf.frames])),
                        "time": torch.tensor([f[1] for f in buf.frames], dtype=torch.float64),
                        "local_tick": torch.tensor([f[2] for f in buf.frames]),
                    },
                    [len(buf.frames)],
                )
            writer.add_trajectory(ticks, frames)
            written["trajectories"] += 1
            written["ticks"] += ticks.shape[0]
            written["frames"] += 0 if frames is None else frames.shape[0]
            written["falls"] += int(ticks["fell"].any())

        t_first = None
        n_after_first = 0
        for batch in collector:
            if t_first is None:
                t_first = time.perf_counter()
            else:
                n_after_first += batch.numel()
            parts = [batch] if batch.ndim == 1 else list(batch.unbind(0))
            for part in parts:
                tids = part["collector", "traj_ids"]
                for tid in torch.unique_consecutive(tids).tolist():
                    sel = part[tids == tid]
                    buf = buffers.setdefault(int(tid), _TrajectoryBuffer())
                    rows = _rows_of(sel, depth, bool(cfg["baseline"]))
                    if depth:
                        # info["depth_frame"] counts frames from the episode's reset, which is
                        # the trajectory's start: it indexes this trajectory's frame list.
                        for i in torch.nonzero(sel["depth_new"].reshape(-1)).reshape(-1).tolist():
                            img = sel["depth"][i].numpy()
                            mm = np.clip(np.rint(img * 1000.0), 0, 32767).astype(np.int16)
                            buf.frames.append((mm, float(sel["time"][i]), buf.n + i))
                    buf.ticks.append(rows)
                    buf.n += rows.shape[0]
                    if bool(rows["done"][-1]):
                        flush(int(tid))
            bar.update(batch.numel())
        if cfg["_timing"] is not None and t_first is not None:
            cfg["_timing"]["frames_per_s"] = n_after_first / max(
                time.perf_counter() - t_first, 1e-9
            )
        collector.shutdown()
        for tid in list(buffers):
            flush(tid)
    bar.close()
    writer.close()
    log.info("wrote %s: %s", out, written)
    return written
