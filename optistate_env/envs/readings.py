"""The raw sensor readings of the current tick, as observation keys, for users' own filters.

========================  =====  =========================================================
 key                       shape  meaning (unit, frame)
========================  =====  =========================================================
 imu_euler                 (3,)   AHRS orientation, ZYX Euler (roll, pitch, yaw), rad,
                                  body → world; yaw wrapped to (−π, π] and drifting slowly
 imu_quat_wxyz             (4,)   the same orientation as a unit quaternion (w, x, y, z)
 gyro_b                    (3,)   gyro angular rate, rad/s, body (IMU) frame, with bias
 accel_b                   (3,)   accelerometer specific force, m/s², body frame (≈ +9.81
                                  on z at rest), with bias
 joint_pos                 (12,)  encoder angles, rad, legs FL, FR, RL, RR × (hip, thigh,
                                  knee)
 joint_vel                 (12,)  encoder rates, rad/s, same order
 readings_valid            (5,)   1 where the group was finite this tick, else 0; groups:
                                  orientation, gyro, accel, joint_pos, joint_vel
========================  =====  =========================================================

These are the :class:`~optistate_env.conventions.SensorReading` the env's own filter steps on
(``imu.euler``, ``imu.quat_wxyz``, ``imu.gyro_b``, ``imu.accel_b``, ``q``, ``dq``), as float32.

**Faults.** A group with any non-finite entry (or of the wrong length) is not passed on: the
key holds the group's last valid value (zeros before the first one) and its
``readings_valid`` entry is 0 for that tick. Finite values are clipped to ±``bound`` (the
observation bound). So the observation is always finite and a filter can tell a fresh reading
from a held one; the orientation's two keys are one group.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["READING_GROUPS", "READING_KEYS", "READING_SIZE", "RawReadings"]

# key -> (offset, length) in the one float32 block the observation's keys are views of
READING_KEYS: dict[str, tuple[int, int]] = {
    "imu_euler": (0, 3),
    "imu_quat_wxyz": (3, 4),
    "gyro_b": (7, 3),
    "accel_b": (10, 3),
    "joint_pos": (13, 12),
    "joint_vel": (25, 12),
    "readings_valid": (37, 5),
}
READING_GROUPS = ("orientation", "gyro", "accel", "joint_pos", "joint_vel")
READING_SIZE = 42
_N_VALUES = 37


@nb.njit(cache=True)
def _finite(a, n):  # pragma: no cover - compiled
    """Whether ``a`` (any shape) has ``n`` entries, all finite."""
    if a.size != n:
        return False
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


@nb.njit(cache=True)
def _take(a, at, bound, held):  # pragma: no cover - compiled
    """``a``'s entries clipped to ±bound into ``held[at:]``."""
    for v in a.flat:
        held[at] = min(max(v, -bound), bound)
        at += 1


@nb.njit(cache=True)
def _readings_kernel(euler, quat, gyro, accel, q, dq, bound, held, out):  # pragma: no cover
    """The observation block (READING_SIZE,) float32 into ``out``: each group's fresh value, or
    its last valid one, and the five flags; ``held`` (37,) float64, the last valid value of
    every entry, is updated in place. The orientation's two keys are one group."""
    ok = (_finite(euler, 3) and _finite(quat, 4), _finite(gyro, 3), _finite(accel, 3),
          _finite(q, 12), _finite(dq, 12))  # fmt: skip
    if ok[0]:
        _take(euler, 0, bound, held)
        _take(quat, 3, bound, held)
    if ok[1]:
        _take(gyro, 7, bound, held)
    if ok[2]:
        _take(accel, 10, bound, held)
    if ok[3]:
        _take(q, 13, bound, held)
    if ok[4]:
        _take(dq, 25, bound, held)
    for i in range(37):
        out[i] = held[i]
    for g in range(5):
        out[37 + g] = 1.0 if ok[g] else 0.0


class RawReadings:
    """Builds the raw-reading keys from each tick's :class:`SensorReading` (module docstring).

    Args:
        bound: clip of finite values (the observation bound).
    """

    def __init__(self, bound: float) -> None:
        self.bound = float(bound)
        self._held = np.zeros(_N_VALUES)
        self._block = np.zeros(READING_SIZE, dtype=np.float32)

    def reset(self) -> None:
        self._held[:] = 0.0

    def update(self, reading) -> None:
        """Take this tick's reading (a fresh block: earlier observations keep theirs)."""
        imu = reading.imu
        f = np.float64
        block = np.empty(READING_SIZE, dtype=np.float32)
        _readings_kernel(
            np.asarray(imu.euler, dtype=f), np.asarray(imu.quat_wxyz, dtype=f),
            np.asarray(imu.gyro_b, dtype=f), np.asarray(imu.accel_b, dtype=f),
            np.asarray(reading.q, dtype=f), np.asarray(reading.dq, dtype=f),
            self.bound, self._held, block,
        )  # fmt: skip
        self._block = block

    def observation(self) -> dict[str, np.ndarray]:
        """The keys of the table, views of this tick's block."""
        b = self._block
        return {k: b[at : at + n] for k, (at, n) in READING_KEYS.items()}

    @property
    def valid(self) -> np.ndarray:
        """(5,) float32, the ``readings_valid`` flags of this tick."""
        return self._block[37:42]
