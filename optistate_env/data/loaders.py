"""Windowed loaders over a dataset, for this project's trainers and for any other learner.

Two entry points, both yielding windows of ``window`` consecutive ticks of one trajectory (never
across a trajectory boundary), with the targets of the window's last tick:

- :func:`window_batches` — TorchRL ``SliceSampler`` batches as TensorDicts of shape
  ``(batch, window)``; random windows, for training loops;
- :class:`WindowDataset` — a ``torch.utils.data.Dataset`` of every valid window (deterministic
  indexing, for ``DataLoader`` and evaluation).

Splits are by trajectory (:func:`split_trajectories`): a test trajectory never lends a tick to
training. Example (no other project code needed)::

    from optistate_env.data.loaders import window_batches
    for td in window_batches("runs/dataset", batch_size=64, split="train", num_batches=100):
        x = td["features"]          # (64, 10, 58)
        y = td["true_state"][:, -1] # (64, 12), the truth at each window's last tick
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import torch
from tensordict import TensorDict

from optistate_env.data.dataset import Dataset, open_dataset

__all__ = ["WindowDataset", "split_trajectories", "window_batches", "window_starts"]

SPLITS = ("train", "test", "all")


def split_trajectories(
    ds: Dataset, test_per_terrain: int = 1, seed: int = 0
) -> tuple[list[int], list[int]]:
    """(train ids, test ids): ``test_per_terrain`` trajectories of each terrain held out (the
    paper holds out one per terrain), chosen by ``seed``; a terrain with a single trajectory
    stays in training."""
    g = torch.Generator().manual_seed(seed)
    by_terrain: dict[str, list[int]] = {}
    for tid, terrain in ds.trajectory_terrains().items():
        by_terrain.setdefault(terrain, []).append(tid)
    train, test = [], []
    for ids in by_terrain.values():
        order = [ids[i] for i in torch.randperm(len(ids), generator=g).tolist()]
        k = min(test_per_terrain, len(ids) - 1)
        test += order[:k]
        train += order[k:]
    return sorted(train), sorted(test)


def _select(ds: Dataset, split: str, test_per_terrain: int, seed: int) -> TensorDict:
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    # Copied into memory: random indexing of memory-mapped tensors costs milliseconds per key.
    if split == "all":
        return ds.ticks.to_tensordict()
    train, test = split_trajectories(ds, test_per_terrain, seed)
    ids = torch.tensor(train if split == "train" else test, dtype=torch.int64)
    mask = torch.isin(ds.ticks["traj_id"], ids)
    return ds.ticks[mask].to_tensordict()


def window_starts(traj_id: torch.Tensor, window: int) -> torch.Tensor:
    """Row indices where a full window of ``window`` rows of one trajectory starts."""
    n = traj_id.shape[0]
    if n < window:
        return torch.zeros(0, dtype=torch.int64)
    starts = torch.arange(n - window + 1)
    same = traj_id[starts] == traj_id[starts + window - 1]
    # rows of one trajectory are contiguous, so equal ends mean no boundary inside
    return starts[same]


def window_batches(
    dataset: str | Path | Dataset,
    batch_size: int = 64,
    window: int = 10,
    split: str = "train",
    test_per_terrain: int = 1,
    seed: int = 0,
    num_batches: int | None = None,
    keys: list[str] | None = None,
) -> Iterator[TensorDict]:
    """Random windows as TensorDicts ``(batch_size, window)`` with the tick columns (``keys``:
    a subset), sampled by TorchRL's ``SliceSampler`` (``traj_key="traj_id"``,
    ``strict_length=True``: windows never cross a trajectory boundary). ``num_batches=None``
    iterates forever."""
    from torchrl.data import ReplayBuffer, TensorStorage
    from torchrl.data.replay_buffers.samplers import SliceSampler

    ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
    ticks = _select(ds, split, test_per_terrain, seed)
    if keys is not None:
        ticks = ticks.select(*set(keys) | {"traj_id"})
    if len(window_starts(ticks["traj_id"], window)) == 0:
        raise ValueError(f"split {split!r} has no trajectory of at least {window} ticks")
    rb = ReplayBuffer(
        storage=TensorStorage(ticks),
        sampler=SliceSampler(
            slice_len=window, traj_key="traj_id", strict_length=True, cache_values=True
        ),
        batch_size=batch_size * window,
    )
    n = 0
    while num_batches is None or n < num_batches:
        yield rb.sample().reshape(batch_size, window)
        n += 1


class WindowDataset(torch.utils.data.Dataset):
    """Every full window of a split; item ``i`` is a TensorDict ``(window,)`` of tick columns.

    Use ``torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True,
    collate_fn=torch.stack)`` for batches ``(64, window)``.
    """

    def __init__(
        self,
        dataset: str | Path | Dataset,
        window: int = 10,
        split: str = "train",
        test_per_terrain: int = 1,
        seed: int = 0,
        keys: list[str] | None = None,
    ) -> None:
        ds = dataset if isinstance(dataset, Dataset) else open_dataset(dataset)
        ticks = _select(ds, split, test_per_terrain, seed)
        if keys is not None:
            ticks = ticks.select(*set(keys) | {"traj_id"})
        self.ticks = ticks
        self.window = window
        self.starts = window_starts(ticks["traj_id"], window)

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def __getitem__(self, i: int) -> TensorDict:
        s = int(self.starts[i])
        return self.ticks[s : s + self.window]
