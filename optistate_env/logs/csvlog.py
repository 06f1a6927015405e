"""The proprioceptive benchmark's CSV layout: import and export.

``sensor_data.csv`` (one row per sample, timestamps in seconds, an optional header line)::

    timestamp, imu_wx, imu_wy, imu_wz, imu_ax, imu_ay, imu_az,
    12 joint positions (rad), 12 joint velocities (rad/s), 4 contact flags (> 0.5: contact)
    [, 12 joint torques (N m)]

35 columns, or 47 with the torques (an extension of the layout: the importer then computes the
forces from them, :mod:`optistate_env.logs.forces`). The gyro and accelerometer are in the log
IMU's frame: the trunk's IMU site unless ``imu_extrinsics=`` says otherwise
(:mod:`optistate_env.logs.extrinsics`). Joint columns follow the robot model's joint order (legs
FL, FR, RL, RR × hip, thigh, knee) unless a header names them ``q_<joint>``, ``dq_<joint>``,
``tau_<joint>`` (the exporter's header) or ``joints=`` gives the 12 model joint names in column
order. Legs follow FL, FR, RL, RR for the contact flags.

``groundtruth.csv``: ``timestamp, px, py, pz, qx, qy, qz, qw, vx, vy, vz`` (the base pose in
the world, quaternion (x, y, z, w), the base velocity world-frame unless
``gt_velocity_frame="body"``), optionally followed by ``wx, wy, wz`` (the world-frame angular
velocity, an extension the exporter writes; without them it is differentiated from the
orientation). Either file may have a header line (detected: a first line whose first field is
not a number).

Both are read in chunks of :data:`CSV_CHUNK` rows (pandas' C parser), so a log of any length
imports in bounded memory.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.conventions import LEG_NAMES
from optistate_env.logs.extrinsics import ImuExtrinsics, parse_imu_extrinsics
from optistate_env.logs.importer import DEFAULT_RATE, import_streams
from optistate_env.logs.resample import Chunk, LogImportError, Stream
from optistate_env.rotations import quat_wxyz_to_xyzw

__all__ = ["CSV_CHUNK", "SENSOR_FILE", "TRUTH_FILE", "export_csv", "import_csv"]

log = logging.getLogger(__name__)

SENSOR_FILE = "sensor_data.csv"
TRUTH_FILE = "groundtruth.csv"
CSV_CHUNK = 100_000
IMU_HEADER = ("timestamp", "imu_wx", "imu_wy", "imu_wz", "imu_ax", "imu_ay", "imu_az")
TRUTH_HEADER = ("timestamp", "px", "py", "pz", "qx", "qy", "qz", "qw", "vx", "vy", "vz")
OMEGA_HEADER = ("wx", "wy", "wz")


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _first_line(path: Path) -> list[str]:
    with open(path) as f:
        line = f.readline()
    if not line.strip():
        raise LogImportError(f"{path}: empty file")
    return [s.strip() for s in line.strip().split(",")]


def _chunks(path: Path, ncols: int, header: bool) -> Iterator[tuple[np.ndarray, int]]:
    """(rows (m, ncols) float64, line number of the first) of the file, chunk by chunk."""
    import pandas as pd

    line = 2 if header else 1
    try:
        reader = pd.read_csv(
            path, header=None, names=range(ncols), skiprows=1 if header else 0,
            chunksize=CSV_CHUNK, engine="c", skip_blank_lines=True,
        )  # fmt: skip
        for df in reader:
            if any(dt.kind not in "fiu" for dt in df.dtypes):
                df = df.apply(pd.to_numeric, errors="coerce")  # text → NaN, named by row below
            yield df.to_numpy(dtype=np.float64), line
            line += len(df)
    except pd.errors.ParserError as e:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(e))
        if m:
            raise LogImportError(
                f"{path}, row {m.group(2)}: {m.group(3)} columns, expected {ncols} "
                "(the columns of the file's first row)"
            ) from None
        raise LogImportError(f"{path}: {e}") from None


def _joint_order(robot: Any, names: Sequence[str] | None, where: str) -> np.ndarray:
    """Column index of each model joint (12,), from the columns' joint ``names``."""
    model = list(robot.joint_names)
    if names is None:
        return np.arange(12)
    names = list(names)
    unknown = [n for n in names if n not in model]
    if unknown:
        raise LogImportError(
            f"{where}: joint names {unknown} are not joints of the robot {robot.source} "
            f"(its joints: {model})"
        )
    if len(names) != 12 or len(set(names)) != 12:
        raise LogImportError(f"{where}: expected the 12 distinct joint names, got {names}")
    return np.array([names.index(n) for n in model])


def _sensor_stream(path: Path, robot: Any, joints: Sequence[str] | None) -> Stream:
    first = _first_line(path)
    header = not _is_number(first[0])
    ncols = len(first)
    if ncols not in (35, 47):
        raise LogImportError(
            f"{path}, row 1: {ncols} columns, expected 35 (timestamp, 6 IMU, 12 joint "
            "positions, 12 joint velocities, 4 contact flags, for the robot's "
            f"{len(robot.joint_names)} joints) or 47 (with 12 joint torques)"
        )
    if joints is None and header and all(n.startswith("q_") for n in first[7:19]):
        joints = [n[2:] for n in first[7:19]]
    order = _joint_order(robot, joints, str(path))

    def gen() -> Iterator[Chunk]:
        for a, line in _chunks(path, ncols, header):
            vals = {
                "gyro_b": a[:, 1:4],
                "accel_b": a[:, 4:7],
                "joint_pos": a[:, 7:19][:, order],
                "joint_vel": a[:, 19:31][:, order],
                "contact": a[:, 31:35],
            }
            if ncols == 47:
                vals["joint_torque"] = a[:, 35:47][:, order]
            yield Chunk(a[:, 0], vals, line)

    kinds = {"contact": "hold"}
    return Stream(str(path), "row", kinds, gen())


def _truth_stream(path: Path, velocity_frame: str) -> Stream:
    first = _first_line(path)
    header = not _is_number(first[0])
    ncols = len(first)
    if ncols not in (11, 14):
        raise LogImportError(
            f"{path}, row 1: {ncols} columns, expected 11 ({', '.join(TRUTH_HEADER)}) or 14 "
            "(then wx, wy, wz)"
        )
    vel = "velocity" if velocity_frame == "world" else "velocity_b"

    def gen() -> Iterator[Chunk]:
        for a, line in _chunks(path, ncols, header):
            xyzw = a[:, 4:8]
            vals = {
                "position": a[:, 1:4],
                "quat_wxyz": np.concatenate((xyzw[:, 3:4], xyzw[:, 0:3]), axis=1),
                vel: a[:, 8:11],
            }
            if ncols == 14:
                vals["omega_w"] = a[:, 11:14]
            yield Chunk(a[:, 0], vals, line)

    return Stream(str(path), "row", {"quat_wxyz": "quat"}, gen())


def import_csv(
    path: str | Path,
    robot: Any,
    out: str | Path,
    *,
    rate: float = DEFAULT_RATE,
    gt_velocity_frame: str = "world",
    joints: Sequence[str] | None = None,
    progress: bool = True,
    attitude: Any = None,
    imu_extrinsics: ImuExtrinsics | dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Import a folder holding ``sensor_data.csv`` (and, optionally, ``groundtruth.csv``), or
    the sensor file itself, into the imported-log folder ``out``; returns its meta.
    ``imu_extrinsics``: the log IMU's pose in the trunk frame, ``{quat_xyzw: [x, y, z, w],
    translation: [x, y, z]}`` (:mod:`optistate_env.logs.extrinsics`; None: at the IMU site).

    Raises:
        LogImportError: bad input, naming the file and row; nothing is left in ``out``.
    """
    extrinsics = parse_imu_extrinsics(imu_extrinsics)
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    sensor = path / SENSOR_FILE if path.is_dir() else path
    if not sensor.is_file():
        raise LogImportError(f"{sensor}: no such file (expected the log's {SENSOR_FILE})")
    if gt_velocity_frame not in ("world", "body"):
        raise ValueError(
            f"gt_velocity_frame: expected 'world' or 'body', got {gt_velocity_frame!r}"
        )
    s = _sensor_stream(sensor, robot, joints)
    streams = {"imu": s, "joints": s, "contact": s}
    truth = folder / TRUTH_FILE
    meta: dict[str, Any] = {"source": {"format": "csv", "sensor": str(sensor)}, "name": folder.name}
    if truth.is_file():
        streams["truth"] = _truth_stream(truth, gt_velocity_frame)
        meta["source"] |= {"truth": str(truth), "gt_velocity_frame": gt_velocity_frame}
    else:
        meta["lacks"] = {"ground_truth": f"no ground truth: no {TRUTH_FILE} beside {sensor.name}"}
    size = sensor.stat().st_size
    return import_streams(
        streams, out, robot, rate=rate, meta=meta, progress=progress, attitude=attitude,
        imu_extrinsics=extrinsics, total_seconds=None,
    ) | {"bytes": size}  # fmt: skip


def export_csv(rec: Any, robot: Any, out: str | Path, torques: np.ndarray | None = None) -> Path:
    """Write a :class:`~optistate_env.estimation.recording.Recording` (a dataset trajectory, a
    trial, an imported log) as ``sensor_data.csv`` and ``groundtruth.csv`` in ``out`` (the
    header layout of the module docstring, every value written to round-trip exactly;
    ``groundtruth.csv`` also gets ``wx, wy, wz``; ``torques`` (N, 12) adds the torque columns).
    A recording without truth writes no ``groundtruth.csv``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(robot.joint_names)
    head = [*IMU_HEADER, *(f"q_{n}" for n in names), *(f"dq_{n}" for n in names)]
    head += [f"contact_{leg}" for leg in LEG_NAMES]
    cols = [rec["time"][:, None], rec["gyro_b"], rec["accel_b"], rec["joint_pos"],
            rec["joint_vel"], rec["contact"]]  # fmt: skip
    if torques is not None:
        head += [f"tau_{n}" for n in names]
        cols.append(np.asarray(torques, dtype=float))
    _write(out / SENSOR_FILE, head, np.concatenate(cols, axis=1))
    truth = rec["true_state"]
    if np.isfinite(truth).all():
        from optistate_env.rotations import quat_wxyz_from_euler

        xyzw = np.array([quat_wxyz_to_xyzw(quat_wxyz_from_euler(e)) for e in truth[:, :3]])
        rows = np.concatenate(
            (rec["time"][:, None], truth[:, 3:6], xyzw, truth[:, 9:12], truth[:, 6:9]), axis=1
        )
        _write(out / TRUTH_FILE, [*TRUTH_HEADER, *OMEGA_HEADER], rows)
    return out


def _write(path: Path, header: list[str], rows: np.ndarray) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w") as f:
        f.write(",".join(header) + "\n")
        for start in range(0, len(rows), CSV_CHUNK):
            block = rows[start : start + CSV_CHUNK]
            f.write("\n".join(",".join(map(repr, r)) for r in block.tolist()) + "\n")
    tmp.replace(path)
