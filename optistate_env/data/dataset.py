"""On-disk datasets: per-tick inputs, truth and features, and raw depth frames, in TorchRL
``LazyMemmapStorage``: the one recording format (any estimator can be replayed on it).

Layout of a dataset folder::

    meta.json                 schema, version, column names/shapes/dtypes, shards (config, counts),
                              trajectories (one record each), settings (by key)
    shard_000/ticks/          one row per estimator tick (memory-mapped, LazyMemmapStorage)
    shard_000/frames/         one row per depth frame, at camera rate (int16 millimetres)
    shard_001/...             each collection run appends a shard

Per-tick rows are stored once, not as N-fold windows; windows are rebuilt by ``SliceSampler``
(:mod:`optistate_env.data.loaders`). Every trajectory is written contiguously once it ends, and
``meta.json`` is rewritten atomically after each one: a collection killed midway leaves every
finished trajectory readable, and nothing half-written is counted.

Tick columns (:data:`TICK_COLUMNS`): the estimator inputs of the tick, float64, exactly as the
env's filter stepped on them (:data:`~optistate_env.conventions.INPUT_COLUMNS`: ``imu_time``,
``imu_euler`` (3,), ``imu_quat_wxyz`` (4,), ``gyro_b`` (3,), ``accel_b`` (3,), ``joint_pos``
(12,), ``joint_vel`` (12,), ``forces_w`` (12,) the MPC's forces over the tick, ``contact`` (4,)
the reference contact; :meth:`Dataset.recording` gives a trajectory's as a
:class:`~optistate_env.estimation.recording.Recording`), ``features`` (58,) = the last row of
the env's ``sensor_window`` (names in ``meta.json``), ``kf_cov`` (12,), ``true_state`` (12,)
float64, ``action`` (12,) (the policy's estimate), ``command`` (3,) float64, ``reward``,
``time`` (s) float64, ``traj_id`` (unique in
the dataset), ``step`` (tick index within its trajectory), ``terrain`` (index into
``meta["terrains"]``), ``depth_frame`` (row in the frame storage of the latest frame, −1 without
depth), ``fell``, ``done`` (last tick of its trajectory). Frame columns
(:data:`FRAME_COLUMNS`): ``depth_mm`` (H, W) int16 millimetres (0 = missing), ``traj_id``,
``time``, ``tick`` (dataset row of the tick when it arrived).

Schema version 3 adds the float64 input columns and stores ``command`` as float64 (a replayed
filter equals the live one to 1e-12; tested). Older versions are refused with the reason and the
command that re-collects them. Version 2 added, in ``meta.json``:

- ``trajectories``: a list indexed by ``traj_id``, one record per trajectory:
  ``{"seed": int, "terrain": str, "policy": str, "settings_key": str}``. The trajectory is the
  episode of an env reset with ``reset(seed=seed)`` (collection's rule for the seeds:
  :func:`optistate_env.data.collect.trajectory_seed`). No two records share all four fields
  (:meth:`DatasetWriter.add_trajectory` refuses a repeat).
- ``settings``: ``{settings_key: settings}``, the settings that determine the data besides seed,
  terrain and policy (:func:`optistate_env.data.collect.collect_settings`); the key is
  :func:`settings_key` (16 hex digits of the SHA-256 of their canonical JSON).
- per shard, ``interrupted``: true when the collection writing it was stopped by a signal
  (``complete`` stays false); its complete trajectories are kept, the one in progress is not.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from optistate_env import estimators
from optistate_env.conventions import FEATURE_NAMES, INPUT_COLUMNS, N_FEATURES
from optistate_env.estimation.recording import Recording
from optistate_env.sim.terrain import TERRAINS

__all__ = [
    "DATASET_SCHEMA",
    "FRAME_COLUMNS",
    "OPTIONAL_TICK_COLUMNS",
    "SCHEMA_VERSION",
    "TICK_COLUMNS",
    "Dataset",
    "DatasetWriter",
    "open_dataset",
    "settings_key",
    "write_latents",
]

log = logging.getLogger(__name__)

DATASET_SCHEMA = "optistate-dataset"
SCHEMA_VERSION = 3
# What each version added, for the refusal of older datasets.
_VERSION_ADDED = {
    2: "a record of every trajectory's seed, terrain, policy and settings (resume, the repeat "
    "check and the splitter need them)",
    3: "every tick's raw estimator inputs as float64 (IMU, encoders, MPC forces, reference "
    "contact), so that any estimator can be replayed on the dataset",
}
TICK_COLUMNS: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
    **{k: (shape, torch.float64) for k, shape in INPUT_COLUMNS.items()},
    "features": ((N_FEATURES,), torch.float32),
    "kf_cov": ((12,), torch.float32),
    "true_state": ((12,), torch.float64),
    "action": ((12,), torch.float32),
    "command": ((3,), torch.float64),
    "reward": ((), torch.float32),
    "time": ((), torch.float64),
    "traj_id": ((), torch.int64),
    "step": ((), torch.int64),
    "terrain": ((), torch.int64),
    "depth_frame": ((), torch.int64),
    "fell": ((), torch.bool),
    "done": ((), torch.bool),
}
# Columns a collection may add (recorded in meta["tick_columns"] when present).
OPTIONAL_TICK_COLUMNS: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
    "baseline_state": ((12,), torch.float64),  # the baseline filter's estimate (baseline=true)
}
FRAME_COLUMNS: dict[str, tuple[tuple[int, ...], torch.dtype]] = {
    "depth_mm": ((224, 224), torch.int16),
    "traj_id": ((), torch.int64),
    "time": ((), torch.float64),
    "tick": ((), torch.int64),
}


def _columns_doc(cols: dict[str, tuple[tuple[int, ...], torch.dtype]]) -> dict[str, Any]:
    return {
        k: {"shape": list(s), "dtype": str(d).replace("torch.", "")} for k, (s, d) in cols.items()
    }


def _write_json_atomic(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def settings_key(settings: dict[str, Any]) -> str:
    """16 hex digits of the SHA-256 of ``settings`` as canonical JSON (sorted keys)."""
    doc = json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


def _empty(cols: dict[str, tuple[tuple[int, ...], torch.dtype]], n: int) -> TensorDict:
    return TensorDict({k: torch.zeros((n, *s), dtype=d) for k, (s, d) in cols.items()}, [n])


class _Table:
    """One LazyMemmapStorage of fixed capacity, written sequentially."""

    def __init__(self, path: Path, capacity: int) -> None:
        from torchrl.data import LazyMemmapStorage  # torchrl is slow to import; writers only

        self.storage = LazyMemmapStorage(max(capacity, 1), scratch_dir=str(path), existsok=True)
        self.capacity = max(capacity, 1)
        self.count = 0

    def append(self, rows: TensorDict) -> int:
        """Write ``rows``; returns the index of the first one."""
        n = rows.shape[0]
        if self.count + n > self.capacity:
            raise ValueError(
                f"dataset shard full: {self.count} + {n} rows > capacity {self.capacity}"
            )
        first = self.count
        self.storage.set(torch.arange(first, first + n), rows)
        self.count += n
        return first


class DatasetWriter:
    """Appends a new shard to the dataset at ``root`` (created if missing).

    Args:
        root: dataset folder.
        config: the collection's settings, recorded in the shard.
        tick_capacity / frame_capacity: rows reserved for this shard (memory-mapped files are
            sparse on disk until written).
        frame_shape: (H, W) of the depth frames.
    """

    def __init__(
        self,
        root: str | Path,
        config: dict[str, Any],
        tick_capacity: int,
        frame_capacity: int,
        frame_shape: tuple[int, int] = (224, 224),
        optional: tuple[str, ...] = (),
    ) -> None:
        self.root = Path(root)
        bad = [k for k in optional if k not in OPTIONAL_TICK_COLUMNS]
        if bad:
            raise ValueError(
                f"optional columns {bad}: expected some of {list(OPTIONAL_TICK_COLUMNS)}"
            )
        self.columns = TICK_COLUMNS | {k: OPTIONAL_TICK_COLUMNS[k] for k in optional}
        self.frame_columns = dict(FRAME_COLUMNS)
        self.frame_columns["depth_mm"] = (tuple(frame_shape), torch.int16)
        if (self.root / "meta.json").exists():
            self.meta = _read_meta(self.root)  # refuses other schemas and layouts
            if set(self.meta["tick_columns"]) != set(self.columns):
                raise ValueError(
                    f"dataset {self.root} has tick columns {sorted(self.meta['tick_columns'])}; "
                    f"this collection writes {sorted(self.columns)} (e.g. baseline= differs)"
                )
            if self.meta["frame_columns"]["depth_mm"]["shape"] != list(frame_shape):
                raise ValueError(
                    f"dataset {self.root}: frames are {self.meta['frame_columns']['depth_mm']}"
                    f" but this collection renders {list(frame_shape)}"
                )
        else:
            self.root.mkdir(parents=True, exist_ok=True)
            self.meta = {
                "schema": DATASET_SCHEMA,
                "schema_version": SCHEMA_VERSION,
                "tick_columns": _columns_doc(self.columns),
                "frame_columns": _columns_doc(self.frame_columns),
                "feature_names": list(FEATURE_NAMES),
                "terrains": list(TERRAINS),
                "shards": [],
                "trajectories": [],
                "settings": {},
            }
        self._keys = {_record_key(r): i for i, r in enumerate(self.meta["trajectories"])}
        self.traj_offset = sum(s["n_traj"] for s in self.meta["shards"])
        self.frame_offset = sum(s["n_frames"] for s in self.meta["shards"])
        self.tick_offset = sum(s["n_ticks"] for s in self.meta["shards"])
        name = f"shard_{len(self.meta['shards']):03d}"
        self.shard = {"name": name, "config": config, "n_ticks": 0, "n_frames": 0, "n_traj": 0,
                      "complete": False}  # fmt: skip
        self.meta["shards"].append(self.shard)
        self.ticks = _Table(self.root / name / "ticks", tick_capacity)
        self.frames = _Table(self.root / name / "frames", frame_capacity)
        self._save()

    def _save(self) -> None:
        self.shard["n_ticks"] = self.ticks.count
        self.shard["n_frames"] = self.frames.count
        _write_json_atomic(self.root / "meta.json", self.meta)

    def add_trajectory(
        self,
        ticks: TensorDict,
        frames: TensorDict | None,
        *,
        seed: int,
        policy: str,
        settings: dict[str, Any],
    ) -> int:
        """Write one trajectory: ``ticks`` (T,) with the tick columns except ``traj_id``,
        ``step`` and ``depth_frame``'s offset; ``frames`` (M,) with ``depth_mm``, ``time`` and
        ``local_tick`` (index into ``ticks``). ``ticks["depth_frame"]`` indexes ``frames``
        (−1: none yet). ``seed``, ``policy`` and ``settings`` are recorded with it (its terrain
        is ``ticks["terrain"]``). Returns the trajectory's id.

        Raises:
            ValueError: the dataset already holds a trajectory of the same seed, terrain,
                policy and settings (nothing written), or the shard is full.
        """
        T = ticks.shape[0]
        traj_id = self.traj_offset + self.shard["n_traj"]
        skey = settings_key(settings)
        record = {
            "seed": int(seed),
            "terrain": self.meta["terrains"][int(ticks["terrain"][0])],
            "policy": str(policy),
            "settings_key": skey,
        }
        if _record_key(record) in self._keys:
            raise ValueError(
                f"dataset {self.root}: a trajectory of seed {seed} on {record['terrain']}, policy "
                f"{policy}, settings {skey} is already there (trajectory "
                f"{self._keys[_record_key(record)]}); a repeat would be bit-identical"
            )
        rows = _empty(self.columns, T)
        for k, (_, dtype) in self.columns.items():
            if k in ticks.keys():
                rows[k] = ticks[k].to(dtype).reshape(rows[k].shape)
        rows["traj_id"] = torch.full((T,), traj_id, dtype=torch.int64)
        rows["step"] = torch.arange(T)
        first_tick = self.tick_offset + self.ticks.count
        first_frame = self.frame_offset + self.frames.count
        local = rows["depth_frame"]
        rows["depth_frame"] = torch.where(local >= 0, local + first_frame, local)
        counts = (self.ticks.count, self.frames.count)
        try:
            if frames is not None and frames.shape[0]:
                M = frames.shape[0]
                fr = _empty(self.frame_columns, M)
                fr["depth_mm"] = frames["depth_mm"].to(torch.int16)
                fr["time"] = frames["time"].to(torch.float64)
                fr["traj_id"] = torch.full((M,), traj_id, dtype=torch.int64)
                fr["tick"] = frames["local_tick"].to(torch.int64) + first_tick
                self.frames.append(fr)
            self.ticks.append(rows)
        except BaseException:
            # rows past the counts are not part of the dataset: the next trajectory overwrites
            self.ticks.count, self.frames.count = counts
            raise
        self.meta["settings"].setdefault(skey, settings)
        self.meta["trajectories"].append(record)
        self._keys[_record_key(record)] = traj_id
        self.shard["n_traj"] += 1
        self._save()
        return traj_id

    def close(self, interrupted: bool = False) -> None:
        """Mark the shard complete, or ``interrupted`` (stopped by a signal: incomplete, its
        finished trajectories readable)."""
        if interrupted:
            self.shard["interrupted"] = True
        else:
            self.shard["complete"] = True
        self._save()


def _record_key(record: dict[str, Any]) -> tuple[int, str, str, str]:
    # earlier versions named the policies kf / oracle / learned: the same policies
    policy = estimators.canonical(record["policy"])
    return (record["seed"], record["terrain"], policy, record["settings_key"])


def _recollect_command(root: Path, meta: dict[str, Any]) -> str:
    """``optistate collect`` lines that collect the settings of ``meta``'s shards again."""
    skip = {"out", "append", "resume", "progress", "workers", "frames_per_batch"}
    lines = []
    for i, shard in enumerate(meta.get("shards") or []):
        cfg = shard.get("config") or {}
        args = [f"out={root.name}_v{SCHEMA_VERSION}"]
        for k, v in cfg.items():
            if k in skip or k.startswith("_") or v is None:
                continue
            v = str(v).lower() if isinstance(v, bool) else v
            args.append(f"{k}={json.dumps(v) if isinstance(v, list) else v}")
        if i:
            args.append("append=true")
        lines.append("optistate collect " + " ".join(args))
    return "; ".join(lines) or "optistate collect out=... (its settings are not recorded)"


def _read_meta(root: Path) -> dict[str, Any]:
    path = root / "meta.json"
    if not path.exists():
        raise ValueError(f"{root} is not a dataset: no meta.json")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"dataset {root}: meta.json is not valid JSON ({e})") from None
    if meta.get("schema") != DATASET_SCHEMA:
        raise ValueError(f"{root}: expected schema {DATASET_SCHEMA!r}, got {meta.get('schema')!r}")
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        added = [
            f"version {v} added {what}"
            for v, what in _VERSION_ADDED.items()
            if isinstance(version, int) and version < v <= SCHEMA_VERSION
        ]
        why = f" ({'; '.join(added)})" if added else ""
        raise ValueError(
            f"dataset {root} has schema version {version}, this version reads "
            f"{SCHEMA_VERSION}{why}: re-collect it with this version: "
            f"{_recollect_command(root, meta)}"
        )
    expected = _columns_doc(TICK_COLUMNS)
    got = meta.get("tick_columns", {})
    missing = [k for k in expected if k not in got]
    if missing:
        raise ValueError(f"dataset {root}: missing tick columns {missing}")
    expected |= {k: v for k, v in _columns_doc(OPTIONAL_TICK_COLUMNS).items() if k in got}
    unknown = [k for k in got if k not in expected]
    if unknown:
        raise ValueError(f"dataset {root}: unknown tick columns {unknown}")
    wrong = [k for k in expected if got[k] != expected[k]]
    if wrong:
        raise ValueError(
            f"dataset {root}: tick columns {wrong} have another shape or dtype than expected "
            f"({[expected[k] for k in wrong]})"
        )
    if meta.get("feature_names") != list(FEATURE_NAMES):
        raise ValueError(f"dataset {root}: its feature columns differ from this version's")
    n_traj = sum(s["n_traj"] for s in meta.get("shards", []))
    records = meta.get("trajectories")
    if not isinstance(records, list) or len(records) != n_traj:
        got = "none" if not isinstance(records, list) else len(records)
        raise ValueError(
            f"dataset {root}: meta.json records {got} trajectories, its shards count {n_traj}"
        )
    missing = sorted({r["settings_key"] for r in records} - set(meta.get("settings", {})))
    if missing:
        raise ValueError(f"dataset {root}: meta.json lacks the settings {missing}")
    return meta


@dataclass
class Dataset:
    """An opened dataset: ``ticks`` (n,) and ``frames`` (m,) TensorDicts, and ``meta``;
    ``latents`` (m, D) float32 when an encoder has been run over the frames (else None)."""

    root: Path
    meta: dict[str, Any]
    ticks: TensorDict
    frames: TensorDict
    latents: torch.Tensor | None = None

    def tick_latents(self) -> torch.Tensor:
        """(n, D): each tick's latest frame latent (zeros before the first frame).

        Raises:
            ValueError: no latents attached (run ``optistate encode`` first).
        """
        if self.latents is None:
            raise ValueError(
                f"dataset {self.root} has no depth latents: encode it first "
                "(optistate encode dataset=... checkpoint=...)"
            )
        idx = self.ticks["depth_frame"]
        out = torch.zeros((idx.shape[0], self.latents.shape[1]), dtype=self.latents.dtype)
        ok = idx >= 0
        out[ok] = self.latents[idx[ok]]
        return out

    def recording(self, traj_id: int) -> Recording:
        """Trajectory ``traj_id``'s inputs, truth and command (float64) as a
        :class:`~optistate_env.estimation.recording.Recording`, for
        :func:`~optistate_env.estimation.recording.replay`; ``meta`` holds its record (seed,
        terrain, policy, settings key), ``fell``, the dataset and ``dt``.

        Raises:
            ValueError: no trajectory of that id.
        """
        rows = torch.nonzero(self.ticks["traj_id"] == int(traj_id)).reshape(-1)
        if not len(rows):
            raise ValueError(
                f"dataset {self.root}: no trajectory {traj_id} (it has {self.n_trajectories})"
            )
        td = self.ticks[rows]
        cols = {k: td[k].numpy().astype(np.float64) for k in (*INPUT_COLUMNS, "time")}
        cols["true_state"] = td["true_state"].numpy()
        cols["command"] = td["command"].numpy()
        rec = self.trajectory_records()[int(traj_id)]
        dt = (self.meta["settings"].get(rec["settings_key"]) or {}).get("dt", 0.005)
        meta = {**rec, "traj_id": int(traj_id), "dataset": str(self.root), "dt": dt,
                "fell": bool(td["fell"].any())}  # fmt: skip
        return Recording(cols, meta)

    @property
    def n_trajectories(self) -> int:
        return sum(s["n_traj"] for s in self.meta["shards"])

    def trajectory_ids(self) -> torch.Tensor:
        return torch.unique(self.ticks["traj_id"])

    def trajectory_records(self) -> dict[int, dict[str, Any]]:
        """traj_id → ``{"seed", "terrain", "policy", "settings_key"}`` (``meta["settings"]``
        holds the settings of each key)."""
        return dict(enumerate(self.meta["trajectories"]))

    def trajectory_terrains(self) -> dict[int, str]:
        """traj_id → terrain name."""
        ids, first = torch.unique_consecutive(self.ticks["traj_id"], return_counts=True)
        starts = torch.cumsum(first, 0) - first
        names = self.meta["terrains"]
        return {
            int(i): names[int(self.ticks["terrain"][s])] for i, s in zip(ids, starts, strict=True)
        }


LATENTS_DIR = "latents"


def write_latents(root: str | Path, latents: torch.Tensor, encoder_meta: dict[str, Any]) -> None:
    """Attach per-frame latents (m, D) to the dataset at ``root`` (replacing earlier ones);
    ``encoder_meta`` (checkpoint path, config, hash) is recorded in ``meta.json``."""
    from torchrl.data import LazyMemmapStorage  # torchrl is slow to import; writers only

    root = Path(root)
    meta = _read_meta(root)
    n_frames = sum(s["n_frames"] for s in meta["shards"])
    latents = torch.as_tensor(latents, dtype=torch.float32)
    if latents.ndim != 2 or latents.shape[0] != n_frames:
        raise ValueError(
            f"latents: expected shape ({n_frames}, D) for the dataset's {n_frames} frames, "
            f"got {tuple(latents.shape)}"
        )
    path = root / LATENTS_DIR
    if path.exists():
        shutil.rmtree(path)
    if n_frames:
        st = LazyMemmapStorage(n_frames, scratch_dir=str(path), existsok=True)
        st.set(torch.arange(n_frames), TensorDict({"latent": latents}, [n_frames]))
    meta["latents"] = {"dim": int(latents.shape[1]), "n_frames": n_frames, "encoder": encoder_meta}
    _write_json_atomic(root / "meta.json", meta)


def open_dataset(root: str | Path) -> Dataset:
    """Open a dataset folder (all shards, only the rows their ``meta.json`` counts)."""
    root = Path(root)
    meta = _read_meta(root)
    ticks, frames = [], []
    for shard in meta["shards"]:
        for name, dest, n in (
            ("ticks", ticks, shard["n_ticks"]),
            ("frames", frames, shard["n_frames"]),
        ):
            if n == 0:
                continue
            path = root / shard["name"] / name
            if not (path / "meta.json").exists():
                raise ValueError(f"dataset {root}: shard {shard['name']} has no {name} storage")
            dest.append(TensorDict.load_memmap(path)[:n])
    frame_cols = {
        k: (tuple(v["shape"]), getattr(torch, v["dtype"])) for k, v in meta["frame_columns"].items()
    }
    tick_td = (
        torch.cat(ticks) if len(ticks) > 1 else (ticks[0] if ticks else _empty(TICK_COLUMNS, 0))
    )
    frame_td = (
        torch.cat(frames) if len(frames) > 1 else (frames[0] if frames else _empty(frame_cols, 0))
    )
    latents = None
    lat = meta.get("latents")
    if lat is not None:
        if lat["n_frames"] != frame_td.shape[0]:
            log.warning(
                "dataset %s: latents cover %d frames but the dataset has %d (frames were "
                "appended after encoding); ignoring them: encode it again",
                root, lat["n_frames"], frame_td.shape[0],
            )  # fmt: skip
        elif lat["n_frames"]:
            latents = TensorDict.load_memmap(root / LATENTS_DIR)["latent"][: lat["n_frames"]]
            latents = latents.clone()
        else:
            latents = torch.zeros((0, lat["dim"]))
    return Dataset(root, meta, tick_td, frame_td, latents)
