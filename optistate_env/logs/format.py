"""The imported-log folder: a recording's columns on disk, written as a stream.

An imported log is one trajectory's per-tick estimator inputs and truth at the estimator rate:
exactly the columns of a :class:`~optistate_env.estimation.recording.Recording`
(:data:`~optistate_env.estimation.recording.RECORDING_COLUMNS`, the same names, shapes and
float64 dtype as a dataset's tick columns), plus ``joint_torque`` (12,) where the log had
torques. Layout::

    meta.json            schema "optistate-log", version, columns {name: {shape, dtype}},
                         n_ticks, dt, robot, source, what the log lacks, substitutions
    columns/NAME.f64     one file per column, little-endian float64, C order, (n_ticks, *shape)

Why not a dataset folder: a dataset's rows also hold what the env computed at each tick
(the KF's feature row, its covariance, the policy's action, the reward), which a robot's log
does not have; an imported log holds the part of the schema an estimator steps on.

:class:`LogWriter` appends chunks into a hidden folder beside ``out`` and renames it to ``out``
only when :meth:`LogWriter.close` is called; an error (or :meth:`LogWriter.abort`) removes it,
so nothing half-written is ever left in the output folder. :func:`open_log` maps the files
(nothing is read into memory until used) and gives the :class:`Recording`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.estimation.recording import RECORDING_COLUMNS, Recording

__all__ = [
    "LOG_COLUMNS",
    "LOG_SCHEMA",
    "LOG_SCHEMA_VERSION",
    "ImportedLog",
    "LogWriter",
    "is_log",
    "open_log",
]

LOG_SCHEMA = "optistate-log"
LOG_SCHEMA_VERSION = 1
# the recording's columns, then the optional ones (name -> per-tick shape), all float64
LOG_COLUMNS: dict[str, tuple[int, ...]] = dict(RECORDING_COLUMNS)
OPTIONAL_LOG_COLUMNS: dict[str, tuple[int, ...]] = {"joint_torque": (12,)}


def _prepare_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"output folder {out} exists and is not empty: give a new or empty one")


class LogWriter:
    """Streams chunks of columns into an imported-log folder ``out`` (new or empty).

    Args:
        out: the folder to create.
        optional: names of :data:`OPTIONAL_LOG_COLUMNS` this log has.
    """

    def __init__(self, out: str | Path, optional: tuple[str, ...] = ()) -> None:
        self.out = Path(out)
        _prepare_out(self.out)
        bad = [k for k in optional if k not in OPTIONAL_LOG_COLUMNS]
        if bad:
            raise ValueError(
                f"optional columns {bad}: expected some of {list(OPTIONAL_LOG_COLUMNS)}"
            )
        self.columns = LOG_COLUMNS | {k: OPTIONAL_LOG_COLUMNS[k] for k in optional}
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.partial-", dir=self.out.parent))
        (self.tmp / "columns").mkdir()
        self._files = {k: open(self.tmp / "columns" / f"{k}.f64", "wb") for k in self.columns}
        self.n = 0
        self.closed = False

    def write(self, chunk: dict[str, np.ndarray]) -> None:
        """Append ``chunk``: every column, each (m, *shape)."""
        m = len(chunk["time"])
        for k, shape in self.columns.items():
            a = np.ascontiguousarray(chunk[k], dtype="<f8")
            if a.shape != (m, *shape):
                raise ValueError(f"log column {k}: expected shape {(m, *shape)}, got {a.shape}")
            self._files[k].write(a.tobytes())
        self.n += m

    def close(self, meta: dict[str, Any]) -> Path:
        """Write ``meta.json`` and move the folder into place; returns ``out``."""
        if self.n < 2:
            self.abort()
            raise ValueError(f"log for {self.out}: {self.n} ticks imported, expected at least 2")
        for f in self._files.values():
            f.close()
        doc = {
            "schema": LOG_SCHEMA,
            "schema_version": LOG_SCHEMA_VERSION,
            "n_ticks": self.n,
            "columns": {k: {"shape": list(s), "dtype": "float64"} for k, s in self.columns.items()},
            **meta,
        }
        (self.tmp / "meta.json").write_text(json.dumps(doc, indent=1, default=_json_default))
        if self.out.exists():  # an empty folder (checked at the start)
            self.out.rmdir()
        os.replace(self.tmp, self.out)
        self.closed = True
        return self.out

    def abort(self) -> None:
        """Remove everything written so far."""
        for f in self._files.values():
            f.close()
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.closed = True

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.closed:
            self.abort()


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def is_log(path: str | Path) -> bool:
    """Whether ``path`` is an imported-log folder (its ``meta.json`` says so)."""
    meta = Path(path) / "meta.json"
    if not meta.is_file():
        return False
    try:
        return json.loads(meta.read_text()).get("schema") == LOG_SCHEMA
    except (json.JSONDecodeError, AttributeError):
        return False


class ImportedLog:
    """An opened imported log: ``meta`` and memory-mapped ``columns`` (n_ticks, *shape)."""

    def __init__(self, root: Path, meta: dict[str, Any], columns: dict[str, np.ndarray]) -> None:
        self.root = root
        self.meta = meta
        self.columns = columns

    def __len__(self) -> int:
        return int(self.meta["n_ticks"])

    @property
    def has_truth(self) -> bool:
        return "ground_truth" not in self.meta.get("lacks", {})

    @property
    def has_depth(self) -> bool:
        return "depth" not in self.meta.get("lacks", {})

    def recording(self, seconds: float | None = None) -> Recording:
        """The log as a :class:`Recording` (``meta``: the log's, plus ``dt``, ``log``); with
        ``seconds``, only its ticks at ``time ≤ seconds``."""
        n = len(self)
        if seconds is not None:
            n = int(np.searchsorted(self.columns["time"], seconds + 1e-9, side="right"))
        cols = {k: self.columns[k][:n] for k in RECORDING_COLUMNS}
        meta = {**self.meta, "log": str(self.root), "fell": False, "terrain": self.name}
        return Recording(cols, meta)

    @property
    def name(self) -> str:
        return str(self.meta.get("name") or self.root.name)


def open_log(root: str | Path) -> ImportedLog:
    """Open an imported-log folder.

    Raises:
        ValueError: not an imported log, another schema version, a column file missing or of
            the wrong size.
    """
    root = Path(root)
    path = root / "meta.json"
    if not path.is_file():
        raise ValueError(f"{root} is not an imported log: no meta.json")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"imported log {root}: meta.json is not valid JSON ({e})") from None
    if meta.get("schema") != LOG_SCHEMA:
        raise ValueError(f"{root}: expected schema {LOG_SCHEMA!r}, got {meta.get('schema')!r}")
    if meta.get("schema_version") != LOG_SCHEMA_VERSION:
        raise ValueError(
            f"imported log {root} has schema version {meta.get('schema_version')}, this version "
            f"reads {LOG_SCHEMA_VERSION}: import it again (optistate import ...)"
        )
    n = int(meta["n_ticks"])
    missing = [k for k in LOG_COLUMNS if k not in meta.get("columns", {})]
    if missing:
        raise ValueError(f"imported log {root}: missing columns {missing}")
    cols: dict[str, np.ndarray] = {}
    for k, doc in meta["columns"].items():
        shape = (n, *doc["shape"])
        f = root / "columns" / f"{k}.f64"
        size = int(np.prod(shape)) * 8
        if not f.is_file() or f.stat().st_size != size:
            got = f.stat().st_size if f.is_file() else "no file"
            raise ValueError(
                f"imported log {root}: column {k} expected {size} bytes ({shape}), got {got}"
            )
        cols[k] = np.memmap(f, dtype="<f8", mode="r", shape=shape)
    return ImportedLog(root, meta, cols)
