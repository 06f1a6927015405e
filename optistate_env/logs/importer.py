"""From streams of a log to an imported log: resample, substitute what the log lacks, write.

The tick grid starts at the latest first timestamp of the streams (the sensors' and, where the
log has it, the ground truth's) and steps by ``dt`` (the estimator rate, 200 Hz by default) until
one stream ends; each stream is resampled onto it (:mod:`optistate_env.logs.resample`). The
imported log's ``time`` is the time since that start (``meta["time_origin"]`` is the start on
the log's clock). Then, tick by tick, in chunks:

- **IMU extrinsics**, where given: the gyro and accelerometer (and the log's IMU orientation)
  moved from the log's IMU to the trunk's IMU site (:mod:`optistate_env.logs.extrinsics`,
  ``meta["imu_extrinsics"]``), before anything reads them;
- **orientation**: the log's IMU orientation where it has one, else the attitude filter's
  (:mod:`optistate_env.logs.attitude`, ``meta["substitutions"]["orientation"]``);
- **forces**: from the joint torques where the log has them, else the static split
  (:mod:`optistate_env.logs.forces`, ``meta["forces"]``);
- **truth**: position, the orientation as ZYX Euler (yaw unwrapped), the world-frame angular
  velocity (the log's, else the backward difference of the true orientation between samples)
  and world-frame velocity (a body-frame one rotated by the true orientation); NaN with
  ``meta["lacks"]["ground_truth"]`` where the log has none;
- **command**: NaN (a log has no velocity command; declared in ``meta["lacks"]``).
"""

from __future__ import annotations

import logging
import math
import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from optistate_env.estimation.recording import Recording
from optistate_env.logs.attitude import AttitudeFilter, AttitudeFilterConfig, tilt_quaternion
from optistate_env.logs.extrinsics import ImuExtrinsics, parse_imu_extrinsics
from optistate_env.logs.forces import TorqueForces, static_split
from optistate_env.logs.format import LogWriter
from optistate_env.logs.resample import Cursor, LogImportError, Stream
from optistate_env.rotations import (
    quat_wxyz_from_euler,
)

__all__ = ["DEFAULT_RATE", "import_streams", "truth_omega", "with_substitutions"]

log = logging.getLogger(__name__)

DEFAULT_RATE = 200.0  # Hz, the estimator rate (DESIGN §3)
GRID_CHUNK = 20_000  # ticks resampled at a time


def _euler_many(quat_wxyz: np.ndarray) -> np.ndarray:
    """(n, 3) ZYX Euler (roll, pitch, yaw; yaw wrapped) of unit quaternions (n, 4) (w, x, y, z),
    the formulas of :func:`optistate_env.rotations.euler_from_matrix` on the quaternion's
    matrix, vectorised (checked equal in ``tests/logs``)."""
    w, x, y, z = quat_wxyz.T
    out = np.empty((len(quat_wxyz), 3))
    out[:, 0] = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[:, 1] = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    out[:, 2] = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return out


def _unwrap_yaw(yaw: np.ndarray, prev: float | None) -> np.ndarray:
    """``yaw`` (n,) made continuous, starting within π of ``prev`` (the last tick before)."""
    if prev is None:
        return np.unwrap(yaw)
    return np.unwrap(np.concatenate(([prev], yaw)))[1:]


def _rotate(quat_wxyz: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    w, x, y, z = (quat_wxyz[:, i : i + 1] for i in range(4))
    u = np.concatenate((x, y, z), axis=1)
    t = 2.0 * np.cross(u, v_b)
    return v_b + w * t + np.cross(u, t)


def truth_omega(
    t: np.ndarray, quat_wxyz: np.ndarray, prev: tuple | None
) -> tuple[np.ndarray, tuple]:
    """World-frame angular velocity (n, 3) of orientation samples by the backward difference
    ``ω_w,i = vee(log(q_i ⊗ q_i−1⁻¹)) / (t_i − t_i−1)``; the first sample of a log takes the
    second's. ``prev``: (t, q) of the previous chunk's last sample (None at the start)."""
    if prev is not None:
        t = np.concatenate(([prev[0]], t))
        quat_wxyz = np.concatenate((prev[1][None], quat_wxyz))
    omega = np.zeros((len(t), 3))
    if len(t) > 1:
        qa, qb = quat_wxyz[:-1], quat_wxyz[1:]
        wa, va = qa[:, :1], -qa[:, 1:]  # qa⁻¹
        wb, vb = qb[:, :1], qb[:, 1:]
        w = wb * wa - np.sum(vb * va, axis=1, keepdims=True)
        v = wb * va + wa * vb + np.cross(vb, va)
        sign = np.where(w < 0, -1.0, 1.0)
        w, v = w * sign, v * sign
        s = np.linalg.norm(v, axis=1, keepdims=True)
        angle = 2.0 * np.arctan2(s, w)
        axis = np.divide(v, s, out=np.zeros_like(v), where=s > 1e-15)
        omega[1:] = axis * angle / np.diff(t)[:, None]
    last = (t[-1], quat_wxyz[-1])
    if prev is None:
        if len(t) > 1:
            omega[0] = omega[1]
        return omega, last
    return omega[1:], last


def import_streams(
    streams: dict[str, Stream],
    out: str | Path,
    robot: Any,
    *,
    rate: float = DEFAULT_RATE,
    meta: dict[str, Any] | None = None,
    attitude: AttitudeFilterConfig | None = None,
    imu_extrinsics: ImuExtrinsics | dict[str, Any] | None = None,
    progress: bool = True,
    total_seconds: float | None = None,
    on_chunk: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Resample ``streams`` onto the tick grid and write the imported log to ``out``.

    ``streams``: ``"imu"`` (``gyro_b``, ``accel_b``, optional ``imu_quat_wxyz``), ``"joints"``
    (``joint_pos``, ``joint_vel``, optional ``joint_torque``), ``"contact"`` (``contact``),
    optional ``"truth"`` (``position``, ``quat_wxyz``; ``velocity`` world-frame, or
    ``velocity_b`` body-frame, or neither: differentiated; ``omega_w`` world-frame, or
    ``omega_b`` body-frame, or neither: differentiated). One stream may carry several of
    these groups (a CSV row holds the IMU, the joints and the contact): pass it under each name.
    ``imu_extrinsics``: the log IMU's pose in the trunk frame (:func:`~optistate_env.logs.
    extrinsics.parse_imu_extrinsics`; None: the IMU is at the IMU site).
    Returns the log's ``meta`` (with ``n_ticks`` and ``import_seconds``).

    Raises:
        LogImportError: bad input (named by file or topic and row); nothing is left in ``out``.
        ValueError: a bad ``rate`` or ``imu_extrinsics``, before anything is read or written.
    """
    extrinsics = parse_imu_extrinsics(imu_extrinsics)
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate: expected a positive number (Hz), got {rate!r}")
    dt = 1.0 / float(rate)
    eps = 1e-6 * dt
    started = _time.perf_counter()
    cursors: dict[int, Cursor] = {}
    by_name: dict[str, Cursor] = {}
    for name, s in streams.items():
        by_name[name] = cursors.setdefault(id(s), Cursor(s, eps))
    for need in ("imu", "joints", "contact"):
        if need not in by_name:
            raise LogImportError(f"log: no {need} stream")
    has_truth = "truth" in by_name
    t_start = max(c.first_time() for c in cursors.values())
    peek = {k: c.v for k, c in by_name.items()}
    has_torque = "joint_torque" in peek["joints"]
    has_orientation = "imu_quat_wxyz" in peek["imu"]
    optional = ("joint_torque",) if has_torque else ()
    meta = dict(meta or {})
    substitutions: dict[str, str] = {}
    lacks: dict[str, str] = dict(meta.pop("lacks", {}))
    lacks.setdefault("mpc_forces", "no MPC ran: forces_w from " + (
        "the joint torques" if has_torque else "the static split"))  # fmt: skip
    lacks.setdefault("command", "a log has no velocity command: command is NaN")
    lacks.setdefault("depth", "no depth frames in the log")
    if not has_truth:
        lacks.setdefault("ground_truth", "the log has no ground truth: true_state is NaN")
    if not has_orientation:
        lacks.setdefault("ahrs", "no AHRS orientation in the log")
        substitutions["orientation"] = (
            "attitude filter on gyro and accelerometer (optistate_env.logs.attitude, Mahony)"
        )
    forces_rule = "joint_torques" if has_torque else "static_split"
    substitutions["forces"] = forces_rule
    torque = TorqueForces(robot) if has_torque else None
    att: AttitudeFilter | None = None
    yaw_prev: float | None = None
    omega_prev: tuple | None = None
    pos_prev: np.ndarray | None = None
    gyro_prev: np.ndarray | None = None
    n_total = 0
    total = int(total_seconds * rate) if total_seconds else None
    bar = tqdm(total=total, desc="import", unit="tick", disable=not progress, mininterval=1.0)
    with LogWriter(out, optional) as writer:
        k0 = 0
        while True:
            rel = (k0 + np.arange(GRID_CHUNK)) * dt
            times = t_start + rel
            n = min(c.covered(times) for c in cursors.values())
            if n == 0:
                break
            times, rel = times[:n], rel[:n]
            vals: dict[str, np.ndarray] = {}
            for c in cursors.values():
                vals |= c.sample(times)
            chunk: dict[str, np.ndarray] = {"time": rel, "imu_time": rel.copy()}
            chunk["gyro_b"], chunk["accel_b"] = vals["gyro_b"], vals["accel_b"]
            if extrinsics is not None:
                chunk["gyro_b"], chunk["accel_b"], gyro_prev = extrinsics.transform(
                    vals["gyro_b"], vals["accel_b"], dt, gyro_prev
                )
            chunk["joint_pos"], chunk["joint_vel"] = vals["joint_pos"], vals["joint_vel"]
            chunk["contact"] = (vals["contact"] > 0.5).astype(np.float64)
            truth = np.full((n, 12), np.nan)
            if has_truth:
                q_true = vals["quat_wxyz"]
                euler = _euler_many(q_true)
                euler[:, 2] = _unwrap_yaw(euler[:, 2], yaw_prev)  # continuous over the log
                yaw_prev = float(euler[-1, 2])
                truth[:, 0:3] = euler
                truth[:, 3:6] = vals["position"]
                if "omega_w" in vals:
                    truth[:, 6:9] = vals["omega_w"]
                elif "omega_b" in vals:
                    truth[:, 6:9] = _rotate(q_true, vals["omega_b"])
                else:
                    truth[:, 6:9], omega_prev = truth_omega(rel, q_true, omega_prev)
                if "velocity_b" in vals:
                    truth[:, 9:12] = _rotate(q_true, vals["velocity_b"])
                elif "velocity" in vals:
                    truth[:, 9:12] = vals["velocity"]
                else:  # a pose-only truth: the positions' backward difference
                    p_prev = vals["position"][0] if pos_prev is None else pos_prev
                    d = np.diff(np.concatenate((p_prev[None], vals["position"])), axis=0) / dt
                    if pos_prev is None and n > 1:
                        d[0] = d[1]
                    truth[:, 9:12] = d
                pos_prev = vals["position"][-1].copy()
            if has_orientation:
                quat = vals["imu_quat_wxyz"]
                if extrinsics is not None:
                    quat = extrinsics.trunk_orientation(quat)
                euler_imu = _euler_many(quat)
            else:
                if att is None:
                    q0 = vals["quat_wxyz"][0] if has_truth else tilt_quaternion(chunk["accel_b"][0])
                    att = AttitudeFilter(dt, q0, attitude)
                quat, euler_imu = att.run(chunk["gyro_b"], chunk["accel_b"])
            chunk["imu_quat_wxyz"], chunk["imu_euler"] = quat, euler_imu
            if torque is not None:
                chunk["joint_torque"] = vals["joint_torque"]
                chunk["forces_w"] = torque.forces(
                    chunk["joint_pos"], vals["joint_torque"], chunk["contact"], quat
                )
            else:
                chunk["forces_w"] = static_split(chunk["contact"], robot.mass)
            chunk["true_state"] = truth
            chunk["command"] = np.full((n, 3), np.nan)
            writer.write(chunk)
            k0 += n
            n_total += n
            bar.update(n)
            if on_chunk is not None:
                on_chunk(n_total)
            if n < GRID_CHUNK:
                break
        bar.close()
        if n_total < 2:
            raise LogImportError(
                f"log: the streams overlap for {n_total} tick(s) at {rate:g} Hz; expected at "
                "least 2 (do the sensor and ground-truth timestamps share a clock?)"
            )
        seconds = _time.perf_counter() - started
        doc = {
            **meta,
            "dt": dt,
            "rate_hz": float(rate),
            "time_origin": t_start,
            "duration_s": (n_total - 1) * dt,
            "robot": str(robot.source),
            "mass_kg": float(robot.mass),
            "joint_names": list(robot.joint_names),
            "lacks": lacks,
            "substitutions": substitutions,
            "forces": forces_rule,
            "resampling": {
                "rule": "IMU, joints, truth: linear interpolation (orientations normalised); "
                "contacts: latest sample at or before the tick (zero-order hold)",
                "tolerance_s": eps,
            },
            "imu_extrinsics": None if extrinsics is None else extrinsics.as_meta(),
            "import_seconds": seconds,
            "rows_read": int(sum(c.rows for c in cursors.values())),
        }
        if torque is not None:
            doc["forces_singular_ticks"] = torque.singular
        if not has_orientation:
            cfg = attitude or AttitudeFilterConfig()
            doc["attitude_filter"] = {
                "kp": cfg.kp, "ki": cfg.ki, "accel_gate": cfg.accel_gate,
                "start": "true orientation" if has_truth else "accelerometer tilt, yaw 0",
            }  # fmt: skip
        writer.close(doc)
    return doc | {"n_ticks": n_total}


def with_substitutions(
    rec: Recording,
    robot: Any,
    attitude: AttitudeFilterConfig | None = None,
    orientation: bool = True,
) -> Recording:
    """``rec`` with the importer's substitutions for a log without an AHRS (``orientation``:
    the attitude filter's, started at the first true orientation) and without torques (the
    static force split), contact flags thresholded at 0.5: what an export and re-import of
    ``rec`` at its own rate replays as (tested to 1e-9)."""
    cols = {k: np.array(v, dtype=np.float64) for k, v in rec.columns.items()}
    dt = float(rec.meta.get("dt", 1.0 / DEFAULT_RATE))
    if orientation:
        q0 = quat_wxyz_from_euler(cols["true_state"][0, :3])
        cols["imu_quat_wxyz"], cols["imu_euler"] = AttitudeFilter(dt, q0, attitude).run(
            cols["gyro_b"], cols["accel_b"]
        )
    cols["contact"] = (cols["contact"] > 0.5).astype(np.float64)
    cols["forces_w"] = static_split(cols["contact"], robot.mass)
    return Recording(cols, dict(rec.meta))
