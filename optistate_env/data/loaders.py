"""Windowed loaders and normalisation statistics over a dataset, for this project's trainers and
for any other learner.

- :func:`window_batches` — random windows as TensorDicts ``(batch, window)``, sampled by TorchRL's
  ``SliceSampler``; for training loops;
- :class:`WindowDataset` — every window of a split, a ``torch.utils.data.Dataset`` indexed by
  int, slice or index tensor (deterministic, for ``DataLoader`` and evaluation);
- :func:`column_stats` — per-column mean, std, min and max of tick columns over the given
  trajectories (the training split), as a JSON-able dict; :func:`normalise` applies them;
  :func:`shift_scale` is the formula (the GRU's normaliser uses the same one; it lives in
  :mod:`optistate_env.normalisation` and is re-exported here).

A window holds ``window`` = N consecutive ticks of one trajectory, oldest first, never across a
trajectory boundary; targets are read at its last tick. By default windows are full: a trajectory
of T ticks gives the T − N + 1 windows ending at ticks N − 1 … T − 1. With ``pad_start=True``
windows end at every tick, the first N − 1 included, padded as the env pads its ``sensor_window``
at reset (:class:`~optistate_env.features.FeatureWindow`): the missing older rows are
copies of the trajectory's first row (every column), and the bool column ``mask`` (N,) is True on
the real rows; a trajectory of T ticks then gives T windows.

Splits are by trajectory (:func:`split_trajectories`): a test trajectory never lends a tick to
training. Example (no other project code needed)::

    from optistate_env.data.loaders import window_batches
    for td in window_batches("runs/dataset", batch_size=64, split="train", num_batches=100):
        x = td["features"]          # (64, 10, 58)
        y = td["true_state"][:, -1] # (64, 12), the truth at each window's last tick
"""

from __future__ import annotations

import numbers
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from optistate_env.conventions import INPUT_COLUMNS
from optistate_env.data.dataset import Dataset, open_dataset
from optistate_env.data.split import split_trajectories
from optistate_env.normalisation import SCALE_FLOOR, SHIFT_SCALE_KINDS, shift_scale

__all__ = [
    "MASK_KEY",
    "SCALE_FLOOR",
    "SHIFT_SCALE_KINDS",
    "WindowDataset",
    "column_stats",
    "normalise",
    "shift_scale",
    "split_trajectories",
    "window_batches",
    "window_starts",
]

SPLITS = ("train", "test", "all")
MASK_KEY = "mask"  # (N,) bool in padded windows: True on real rows, False on the padding


def _positive_int(name: str, value: Any) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return int(value)


def _open(dataset: str | Path | Dataset) -> Dataset:
    return dataset if isinstance(dataset, Dataset) else open_dataset(dataset)


def _rows(ds: Dataset, ids: torch.Tensor) -> TensorDict:
    # Copied into memory: random indexing of memory-mapped tensors costs milliseconds per key.
    return ds.ticks[torch.isin(ds.ticks["traj_id"], ids)].to_tensordict()


def _select(ds: Dataset, split: str, test_per_terrain: int, seed: int) -> TensorDict:
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    if split == "all":
        return ds.ticks.to_tensordict()
    train, test = split_trajectories(ds, test_per_terrain, seed)
    return _rows(ds, torch.tensor(train if split == "train" else test, dtype=torch.int64))


def window_starts(traj_id: torch.Tensor, window: int) -> torch.Tensor:
    """Row indices where a full window of ``window`` rows of one trajectory starts."""
    n = traj_id.shape[0]
    if n < window:
        return torch.zeros(0, dtype=torch.int64)
    starts = torch.arange(n - window + 1)
    same = traj_id[starts] == traj_id[starts + window - 1]
    # rows of one trajectory are contiguous, so equal ends mean no boundary inside
    return starts[same]


def _pad_starts(ticks: TensorDict, window: int) -> TensorDict:
    """Each trajectory of ``ticks`` (n,) preceded by ``window − 1`` copies of its first row, with
    the bool column ``mask`` (False on the copies): (n + n_traj · (window − 1),). A full window
    of the result that starts on a copy is the env's ``sensor_window`` at an early tick."""
    _, counts = torch.unique_consecutive(ticks["traj_id"], return_counts=True)
    first = torch.cumsum(counts, 0) - counts
    padded = counts + (window - 1)
    traj = torch.repeat_interleave(torch.arange(counts.shape[0]), padded)
    pos = torch.arange(int(padded.sum())) - (torch.cumsum(padded, 0) - padded)[traj]
    out = ticks[first[traj] + torch.clamp(pos - (window - 1), min=0)]
    out[MASK_KEY] = pos >= window - 1
    return out


def _window_table(
    ds: Dataset,
    window: int,
    split: str,
    test_per_terrain: int,
    seed: int,
    keys: Sequence[str] | None,
    pad_start: bool,
) -> TensorDict:
    """The rows windows are cut from: the split, its ``keys`` (+ ``traj_id``), padded if asked.

    Raises:
        ValueError: unknown keys, an empty split, or (without padding) a window longer than
            every trajectory of the split.
    """
    ticks = _select(ds, split, test_per_terrain, seed)
    if keys is None:
        # a learner's default: every column but the raw estimator inputs (those are read as a
        # trajectory's Recording for replay; name them in keys to window them too)
        ticks = ticks.exclude(*INPUT_COLUMNS)
    else:
        if isinstance(keys, str):
            raise ValueError(f"keys: expected a list of tick column names, got the str {keys!r}")
        wanted = [k for k in keys if not (pad_start and k == MASK_KEY)]
        unknown = [k for k in wanted if k not in ticks.keys()]
        if unknown:
            raise ValueError(
                f"keys: expected tick columns of dataset {ds.root} ({sorted(ticks.keys())}), "
                f"got unknown {unknown}"
            )
        ticks = ticks.select(*dict.fromkeys([*wanted, "traj_id"]))
    if ticks.shape[0] == 0:
        raise ValueError(
            f"split={split!r}: expected at least one trajectory in dataset {ds.root}, got none "
            f"(split='test' is empty with test_per_terrain=0, here {test_per_terrain}, or when "
            "every terrain has a single trajectory seed)"
        )
    if pad_start:
        return _pad_starts(ticks, window)
    longest = int(torch.unique_consecutive(ticks["traj_id"], return_counts=True)[1].max())
    if window > longest:
        raise ValueError(
            f"window: expected at most {longest} ticks (the longest trajectory of split "
            f"{split!r}), got {window}; pad_start=True pads windows at trajectory starts"
        )
    return ticks


def window_batches(
    dataset: str | Path | Dataset,
    batch_size: int = 64,
    window: int = 10,
    split: str = "train",
    test_per_terrain: int = 1,
    seed: int = 0,
    num_batches: int | None = None,
    keys: Sequence[str] | None = None,
    pad_start: bool = False,
) -> Iterator[TensorDict]:
    """Random windows as TensorDicts ``(batch_size, window)`` of the tick columns (``keys``: a
    subset, ``traj_id`` always kept; default: every column but the raw estimator inputs of
    :data:`~optistate_env.conventions.INPUT_COLUMNS`), sampled by TorchRL's ``SliceSampler``
    (``traj_key="traj_id"``, ``strict_length=True``: windows never cross a trajectory boundary).

    Args:
        dataset: a dataset folder or an opened :class:`~optistate_env.data.dataset.Dataset`.
        batch_size / window: B windows of N ticks each, oldest first.
        split: ``train``, ``test`` (by :func:`split_trajectories` with ``test_per_terrain`` and
            ``seed``) or ``all``.
        num_batches: how many batches to yield; None iterates forever.
        pad_start: also windows ending at the first N − 1 ticks of a trajectory, padded as the
            env pads (module docstring), with the bool column ``mask`` (B, N).

    Raises:
        ValueError: (at the call, not at the first batch) a ``batch_size``, ``window`` or
            ``num_batches`` that is not a positive int (``num_batches``: ≥ 0), an unknown split
            or key, an empty split, or a window longer than every trajectory without padding.
    """
    # torchrl is slow to import; only this sampler needs it (WindowDataset does not)
    from torchrl.data import ReplayBuffer, TensorStorage
    from torchrl.data.replay_buffers.samplers import SliceSampler

    batch_size = _positive_int("batch_size", batch_size)
    window = _positive_int("window", window)
    if num_batches is not None and (
        not isinstance(num_batches, numbers.Integral)
        or isinstance(num_batches, bool)
        or num_batches < 0
    ):
        raise ValueError(f"num_batches: expected None or an int >= 0, got {num_batches!r}")
    ds = _open(dataset)
    ticks = _window_table(ds, window, split, test_per_terrain, seed, keys, bool(pad_start))
    rb = ReplayBuffer(
        storage=TensorStorage(ticks),
        sampler=SliceSampler(
            slice_len=window, traj_key="traj_id", strict_length=True, cache_values=True
        ),
        batch_size=batch_size * window,
    )
    return _batches(rb, batch_size, window, num_batches)


def _batches(
    rb: Any, batch_size: int, window: int, num_batches: int | None
) -> Iterator[TensorDict]:
    n = 0
    while num_batches is None or n < num_batches:
        yield rb.sample().reshape(batch_size, window)
        n += 1


class WindowDataset(torch.utils.data.Dataset):
    """Every window of a split (full ones, or with ``pad_start`` one ending at every tick).

    ``ds[i]`` (an int, negative counts from the end) is a TensorDict ``(window,)`` of the tick
    columns; ``ds[a:b]``, a sequence of ints, or an int or bool tensor gives the windows stacked,
    ``(k, window)``. Windows are ordered by trajectory, then by last tick: with ``pad_start``,
    window ``i`` of a dataset whose first trajectory has T ticks ends at its tick ``i`` for
    ``i < T``. Use ``torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True,
    collate_fn=torch.stack)`` for batches ``(64, window)``.

    Args are those of :func:`window_batches`. Attributes: ``ticks`` (the split's rows, padded
    with ``pad_start``), ``starts`` (row of ``ticks`` where each window starts), ``window``.

    Raises:
        ValueError: as :func:`window_batches` (a window longer than every trajectory of the
            split, without padding, leaves no window and is refused).
    """

    def __init__(
        self,
        dataset: str | Path | Dataset,
        window: int = 10,
        split: str = "train",
        test_per_terrain: int = 1,
        seed: int = 0,
        keys: Sequence[str] | None = None,
        pad_start: bool = False,
    ) -> None:
        window = _positive_int("window", window)
        ds = _open(dataset)
        self.ticks = _window_table(ds, window, split, test_per_terrain, seed, keys, bool(pad_start))
        self.window = window
        self.pad_start = bool(pad_start)
        self.starts = window_starts(self.ticks["traj_id"], window)

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def __getitem__(self, index: int | slice | Sequence[int] | torch.Tensor) -> TensorDict:
        if isinstance(index, numbers.Integral) and not isinstance(index, bool):
            s = int(self.starts[int(index)])  # IndexError past the end (ends plain iteration)
            return self.ticks[s : s + self.window]
        if isinstance(index, slice):
            starts = self.starts[index]
        else:
            idx = torch.as_tensor(index)
            if idx.numel() == 0:
                idx = idx.to(torch.int64)
            if idx.ndim == 0 and idx.dtype != torch.bool and not idx.is_floating_point():
                return self[int(idx)]
            if idx.ndim != 1 or not (idx.dtype == torch.bool or not idx.is_floating_point()):
                raise ValueError(
                    "index: expected an int, a slice, or a 1-D sequence or tensor of ints or "
                    f"bools, got {type(index).__name__} of dtype {idx.dtype} and shape "
                    f"{tuple(idx.shape)}"
                )
            if idx.dtype == torch.bool and idx.shape[0] != len(self):
                raise ValueError(
                    f"index: expected a bool mask of length {len(self)} (the windows), got "
                    f"length {idx.shape[0]}"
                )
            starts = self.starts[idx]
        return self.ticks[starts[:, None] + torch.arange(self.window)]


def column_stats(
    dataset: str | Path | Dataset,
    traj_ids: Sequence[int] | torch.Tensor,
    columns: Sequence[str] = ("features", "true_state"),
) -> dict[str, Any]:
    """Normalisation statistics of tick ``columns`` over the rows of the trajectories
    ``traj_ids`` only (pass the training split's, from :func:`split_trajectories`: statistics
    fitted on all rows leak the test split into training).

    Returns a JSON-able dict (``json.dumps`` it beside your model; ``json.loads`` gives it back
    equal)::

        {"columns": {name: {"mean": [...], "std": [...], "min": [...], "max": [...]}, ...},
         "fitted_on": {"dataset": str, "traj_ids": [...], "n_rows": int}}

    Each statistic is a float64 nested list of the column's per-tick shape (``features``: 58
    floats, ``true_state``: 12, a scalar column: one float). ``std`` is the sample standard
    deviation, floored as :func:`shift_scale` does (a constant column gets 1); ``min`` and ``max``
    are raw. :func:`normalise` applies ``mean`` and ``std``.

    Raises:
        ValueError: no or unknown trajectory ids, fewer than 2 rows, an unknown column, or a
            statistic that is not finite.
    """
    ds = _open(dataset)
    if isinstance(columns, str):
        raise ValueError(f"columns: expected a list of tick column names, got the str {columns!r}")
    unknown = [c for c in columns if c not in ds.ticks.keys()]
    if unknown or not columns:
        raise ValueError(
            f"columns: expected some tick columns of dataset {ds.root} "
            f"({sorted(ds.ticks.keys())}), got {list(columns)}"
        )
    ids = torch.unique(torch.as_tensor(traj_ids, dtype=torch.int64).reshape(-1))
    if ids.numel() == 0:
        raise ValueError(
            "traj_ids: expected at least one trajectory id (the training split), got none"
        )
    present = ds.trajectory_ids()
    missing = ids[~torch.isin(ids, present)].tolist()
    if missing:
        raise ValueError(
            f"traj_ids: expected ids of dataset {ds.root} ({present.tolist()}), got unknown "
            f"{missing}"
        )
    rows = _rows(ds, ids)
    if rows.shape[0] < 2:
        raise ValueError(
            f"traj_ids {ids.tolist()}: expected at least 2 rows to fit statistics on, got "
            f"{rows.shape[0]}"
        )
    out: dict[str, dict[str, Any]] = {}
    for c in columns:
        x = rows[c]
        mean, std = shift_scale(x, "standard")
        lo, hi = x.to(torch.float64).min(0).values, x.to(torch.float64).max(0).values
        stats = {"mean": mean, "std": std, "min": lo, "max": hi}
        bad = [k for k, v in stats.items() if not bool(torch.isfinite(v).all())]
        if bad:
            raise ValueError(f"column {c!r}: expected finite statistics, got non-finite {bad}")
        out[c] = {k: v.tolist() for k, v in stats.items()}
    return {
        "columns": out,
        "fitted_on": {"dataset": str(ds.root), "traj_ids": ids.tolist(), "n_rows": rows.shape[0]},
    }


def normalise(x: torch.Tensor, stats: dict[str, Any], column: str) -> torch.Tensor:
    """``(x − mean) / std`` with the :func:`column_stats` of ``column``; ``x`` (..., *shape)
    where ``shape`` is the column's per-tick shape (e.g. windows ``(B, N, 58)`` of
    ``features``). Computed in float64; returned in ``x``'s floating dtype (float32 for others).
    """
    cols = stats.get("columns", {}) if isinstance(stats, dict) else {}
    if column not in cols:
        raise ValueError(
            f"column: expected one of the statistics' columns {sorted(cols)}, got {column!r}"
        )
    mean = torch.tensor(cols[column]["mean"], dtype=torch.float64)
    std = torch.tensor(cols[column]["std"], dtype=torch.float64)
    if mean.ndim and tuple(x.shape[x.ndim - mean.ndim :]) != tuple(mean.shape):
        raise ValueError(
            f"x: expected (..., {', '.join(map(str, mean.shape))}) for column {column!r}, got "
            f"{tuple(x.shape)}"
        )
    dtype = x.dtype if x.is_floating_point() else torch.float32
    return ((x.to(torch.float64) - mean) / std).to(dtype)
