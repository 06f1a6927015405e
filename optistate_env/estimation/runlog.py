"""A logged run: per-tick sensor readings, MPC forces, reference contact and ground truth.

The estimators' offline inputs (the paper computes its KF from logged data the same way): replay
a log through any :class:`~optistate_env.estimation.base.Estimator` with :func:`replay`, fit
noise from it, or compare estimators on identical inputs. Files are ``.npz`` with a schema tag.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optistate_env.conventions import IMUReading, SensorReading

__all__ = ["LOG_SCHEMA", "RunLog", "RunLogBuilder", "replay"]

LOG_SCHEMA = "optistate-runlog/1"
_COLUMNS = {
    "time": (),
    "euler": (3,),
    "quat_wxyz": (4,),
    "gyro_b": (3,),
    "accel_b": (3,),
    "imu_time": (),
    "q": (12,),
    "dq": (12,),
    "forces_w": (12,),  # applied over the tick that ends here (MPC output of the last tick)
    "contact": (4,),
    "truth": (12,),
    "command": (3,),
}


@dataclass
class RunLog:
    """Columns of ``_COLUMNS``, each (N, …); ``meta`` holds robot, terrain, seed, dt."""

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [k for k in _COLUMNS if k not in self.columns]
        if missing:
            raise ValueError(f"run log: missing columns {missing}")
        n = len(self.columns["time"])
        for k, shape in _COLUMNS.items():
            a = np.asarray(self.columns[k])
            if a.shape != (n, *shape):
                raise ValueError(f"run log column {k}: expected shape {(n, *shape)}, got {a.shape}")

    def __len__(self) -> int:
        return len(self.columns["time"])

    def __getitem__(self, key: str) -> np.ndarray:
        return self.columns[key]

    def reading(self, k: int) -> SensorReading:
        """The sensor reading of tick ``k``."""
        c = self.columns
        imu = IMUReading(
            float(c["imu_time"][k]), c["quat_wxyz"][k], c["euler"][k], c["gyro_b"][k],
            c["accel_b"][k],
        )  # fmt: skip
        return SensorReading(float(c["time"][k]), imu, c["q"][k], c["dq"][k])

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, schema=LOG_SCHEMA, meta=json.dumps(self.meta), **self.columns)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        path = Path(path)
        if not path.exists():
            raise ValueError(f"run log {path} does not exist")
        with np.load(path, allow_pickle=False) as f:
            schema = str(f["schema"]) if "schema" in f else None
            if schema != LOG_SCHEMA:
                raise ValueError(f"run log {path}: expected schema {LOG_SCHEMA!r}, got {schema!r}")
            cols = {k: np.array(f[k]) for k in _COLUMNS if k in f}
            meta = json.loads(str(f["meta"]))
        return cls(cols, meta)


class RunLogBuilder:
    """Appends one tick at a time; :meth:`build` makes the :class:`RunLog`."""

    def __init__(self, meta: dict | None = None) -> None:
        self.meta = meta or {}
        self._rows: dict[str, list] = {k: [] for k in _COLUMNS}

    def add(
        self,
        reading: SensorReading,
        forces_w: np.ndarray,
        contact: np.ndarray,
        truth: np.ndarray,
        command: np.ndarray,
    ) -> None:
        r, imu = self._rows, reading.imu
        r["time"].append(reading.time)
        r["euler"].append(np.array(imu.euler))
        r["quat_wxyz"].append(np.array(imu.quat_wxyz))
        r["gyro_b"].append(np.array(imu.gyro_b))
        r["accel_b"].append(np.array(imu.accel_b))
        r["imu_time"].append(imu.time)
        r["q"].append(np.array(reading.q))
        r["dq"].append(np.array(reading.dq))
        r["forces_w"].append(np.array(forces_w, dtype=float))
        r["contact"].append(np.array(contact, dtype=float))
        r["truth"].append(np.array(truth, dtype=float))
        r["command"].append(np.array(command, dtype=float))

    def build(self) -> RunLog:
        cols = {
            k: np.asarray(v, dtype=float).reshape(len(v), *_COLUMNS[k])
            for k, v in self._rows.items()
        }
        return RunLog(cols, dict(self.meta))


def replay(log: RunLog, estimator, x0_from_truth: bool = True) -> np.ndarray:
    """Run ``estimator`` over the log; returns its estimates (N, 12).

    With ``x0_from_truth`` the filter starts at the first true state (the motion-capture frame
    alignment of the paper's experiments); its later estimates use only the logged inputs.
    """
    estimator.reset(log["truth"][0] if x0_from_truth else None)
    out = np.empty((len(log), 12))
    f, c = log["forces_w"], log["contact"]
    for k in range(len(log)):
        out[k] = estimator.step(log.reading(k), f[k], c[k])
    return out
