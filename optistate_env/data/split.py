"""Train/test splits of a dataset by trajectory, keeping paired trajectories together.

A trajectory is the episode of an env reset with its seed on its terrain (the record in the
dataset's ``meta.json``). Trajectories that share a (seed, terrain) share their randomness
(terrain draw, commands, sensor noise) even under another policy or other settings, so they are
one *group*: a group is held out or trained on whole. Paired data (e.g. two policies on the same
seeds) is valid; an exact repeat (same seed, terrain, policy and settings: bit-identical data)
is refused.
"""

from __future__ import annotations

import logging

import torch

from optistate_env import estimators
from optistate_env.data.dataset import Dataset

__all__ = ["split_trajectories"]

log = logging.getLogger(__name__)


def split_trajectories(
    ds: Dataset, test_per_terrain: int = 1, seed: int = 0
) -> tuple[list[int], list[int]]:
    """(train ids, test ids): ``test_per_terrain`` (seed, terrain) groups of each terrain held
    out (the paper holds out one trajectory per terrain), chosen by ``seed`` over the groups in
    seed order, so the split depends on the trajectories' seeds, not on the order they were
    written in. A terrain with a single group stays in training.

    Raises:
        ValueError: ``test_per_terrain`` negative, or not below the number of groups of a
            terrain that has several (one must stay in training); two trajectories of the same
            seed, terrain, policy and settings.
    """
    if int(test_per_terrain) != test_per_terrain or test_per_terrain < 0:
        raise ValueError(f"test_per_terrain: expected an integer ≥ 0, got {test_per_terrain!r}")
    seen: dict[tuple, int] = {}
    groups: dict[str, dict[int, list[int]]] = {}
    for tid, r in ds.trajectory_records().items():
        key = (r["seed"], r["terrain"], estimators.canonical(r["policy"]), r["settings_key"])
        if key in seen:
            raise ValueError(
                f"dataset {ds.root}: trajectories {seen[key]} and {tid} repeat each other (seed "
                f"{r['seed']} on {r['terrain']}, policy {r['policy']}, settings "
                f"{r['settings_key']}): the same data twice would land in both splits; "
                "re-collect without the repeat"
            )
        seen[key] = tid
        groups.setdefault(r["terrain"], {}).setdefault(int(r["seed"]), []).append(tid)
    g = torch.Generator().manual_seed(seed)
    train: list[int] = []
    test: list[int] = []
    for terrain in ds.meta["terrains"]:
        by_seed = groups.get(terrain)
        if not by_seed:
            continue
        seeds = sorted(by_seed)
        n = len(seeds)
        if n == 1:
            if test_per_terrain:
                log.info("split: terrain %s has a single seed; it stays in training", terrain)
            train += by_seed[seeds[0]]
            continue
        if test_per_terrain >= n:
            n_traj = sum(len(v) for v in by_seed.values())
            raise ValueError(
                f"split: test_per_terrain={test_per_terrain}, but terrain {terrain!r} has "
                f"{n} seeds ({n_traj} trajectories): at most {n - 1} can be held out, one must "
                "stay in training"
            )
        order = [seeds[i] for i in torch.randperm(n, generator=g).tolist()]
        for s in order[:test_per_terrain]:
            test += by_seed[s]
        for s in order[test_per_terrain:]:
            train += by_seed[s]
    return sorted(train), sorted(test)
