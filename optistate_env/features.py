"""The per-tick feature row and the sensor window (the GRU's input besides the depth latent).

The columns (names, slices, F = 58) are a convention of the whole project and live in
:mod:`optistate_env.conventions` (its table); :func:`feature_row` builds one row in that layout and
:class:`FeatureWindow` keeps the last N rows; a new episode fills the window with its first row.
:class:`FeatureRows` derives each tick's row from the inputs an estimator steps on (the one rule
for the env's ``sensor_window`` and the ``gru`` estimator's own window). It sits below the env
(:mod:`optistate_env.envs`) and the estimator registry (:mod:`optistate_env.estimators`), which
both build rows.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from optistate_env.conventions import FEATURE_SLICES, N_FEATURES
from optistate_env.numerics import all_finite

__all__ = ["FeatureRows", "FeatureWindow", "feature_row"]

_SIZES = [sl.stop - sl.start for sl in FEATURE_SLICES.values()]


_F32_MAX = float(np.finfo(np.float32).max)


@nb.njit(cache=True)
def _put(a, row, at, bound):  # pragma: no cover - compiled
    """``a``'s entries (any shape, row-major) clipped to ±bound into ``row[at:]``; returns the
    count written so far (past ``row``'s end nothing is written, only counted). NaN stays NaN
    (the inputs are finite by their producers' contracts)."""
    for v in a.flat:
        if at < row.size:
            row[at] = min(max(v, -bound), bound)
        at += 1
    return at


@nb.njit(cache=True)
def _row_kernel(kf, p, pdot, accel, alpha, forces, contact, bound, row):  # pragma: no cover
    """The parts, in the table's order, into ``row``; returns how many entries they had."""
    at = _put(kf, row, 0, bound)
    at = _put(p, row, at, bound)
    at = _put(pdot, row, at, bound)
    at = _put(accel, row, at, bound)
    at = _put(alpha, row, at, bound)
    at = _put(forces, row, at, bound)
    return _put(contact, row, at, bound)


def feature_row(
    kf_state: np.ndarray,
    p_b: np.ndarray,
    pdot_b: np.ndarray,
    accel_b: np.ndarray,
    alpha_b: np.ndarray,
    forces_w: np.ndarray,
    contact: np.ndarray,
    bound: float = _F32_MAX,
) -> np.ndarray:
    """One row (F,) float32 from its parts (shapes as in the table of
    :mod:`optistate_env.conventions`), each entry clipped to ±``bound`` (by default float32's
    largest, so the cast never overflows).

    Raises:
        ValueError: the parts do not add up to the table's F entries.
    """
    parts = [np.asarray(a, dtype=np.float64) for a in
             (kf_state, p_b, pdot_b, accel_b, alpha_b, forces_w, contact)]  # fmt: skip
    row = np.empty(N_FEATURES, dtype=np.float32)
    if _row_kernel(*parts, float(bound), row) != N_FEATURES:
        raise ValueError(
            f"feature row: expected parts of sizes {_SIZES}, got {[a.size for a in parts]}"
        )
    return row


class FeatureRows:
    """Each tick's feature row from the tick's inputs and a filter's estimate.

    The foot positions and velocities come from the encoders through ``kinematics`` (an object
    with ``foot_positions(q)`` and ``foot_state(q, dq) -> (p, pdot, ...)``, e.g. a robot's
    :class:`~optistate_env.robots.kinematics.Kinematics`); a tick with a non-finite encoder
    reading keeps the last feet. The angular acceleration is the gyro's finite difference over
    ``dt`` (zero on the first tick and wherever it is not finite); a non-finite accelerometer
    entry is taken as 0.

    Args:
        kinematics: the robot's kinematics (see above).
        stand_pose: (12,) joint angles whose feet stand in before the first finite reading.
        dt: the estimator tick, s.
        bound: each entry's clip (the observation bound).
    """

    def __init__(self, kinematics, stand_pose: np.ndarray, dt: float, bound: float) -> None:
        self.kinematics, self.dt, self.bound = kinematics, float(dt), float(bound)
        self._stand = np.asarray(stand_pose, dtype=float)
        self.reset()

    def reset(self) -> None:
        self._prev_gyro: np.ndarray | None = None
        self.p = self.kinematics.foot_positions(self._stand)
        self.pdot = np.zeros((4, 3))

    def row(self, state: np.ndarray, reading, forces_w: np.ndarray, contact: np.ndarray):
        """The row (F,) float32 of this tick (``state``: the filter's estimate of it)."""
        q, dq = np.asarray(reading.q, dtype=float), np.asarray(reading.dq, dtype=float)
        if all_finite(q) and all_finite(dq):  # else: keep the last feet
            self.p, self.pdot, _ = self.kinematics.foot_state(q, dq)
        gyro = np.asarray(reading.imu.gyro_b, dtype=float)
        prev = self._prev_gyro
        alpha = np.zeros(3) if prev is None else (gyro - prev) / self.dt
        if not all_finite(alpha):
            alpha = np.zeros(3)
        self._prev_gyro = gyro if all_finite(gyro) else prev
        accel = np.asarray(reading.imu.accel_b, dtype=float)
        if not all_finite(accel):
            accel = np.nan_to_num(accel)
        return feature_row(state, self.p, self.pdot, accel, alpha, forces_w, contact, self.bound)


class FeatureWindow:
    """A ring of the last ``n`` feature rows, returned oldest first as (n, F) float32."""

    def __init__(self, n: int, width: int = N_FEATURES) -> None:
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"window length: expected a positive int, got {n!r}")
        self.n, self.width = n, width
        self._buf = np.zeros((n, width), dtype=np.float32)
        self._filled = False

    def reset(self) -> None:
        self._filled = False

    def push(self, row: np.ndarray) -> None:
        if not self._filled:
            self._buf[:] = row
            self._filled = True
        else:
            self._buf[:-1] = self._buf[1:]
            self._buf[-1] = row

    def array(self) -> np.ndarray:
        return self._buf.copy()
