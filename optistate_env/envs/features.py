"""The per-tick feature vector of the sensor window (the GRU's input besides the depth latent).

Columns (F = 58), in this order, all float32:

=========  ====  ====================================================  ======  =========
 slice      n     meaning                                               unit    frame
=========  ====  ====================================================  ======  =========
 0:12       12    KF estimate x̂ = [θ, r, ω, v] (DESIGN §3)              SI/rad  world
 12:24      12    foot positions p, legs FL, FR, RL, RR × (x, y, z)     m       body
 24:36      12    foot velocities ṗ = J(q) q̇, same order                m/s     body
 36:39      3     IMU linear acceleration (specific force)              m/s²    body
 39:42      3     IMU angular acceleration (finite difference of gyro)  rad/s²  body
 42:54      12    MPC ground-reaction forces f over the tick, per leg   N       world
 54:58      4     reference contact c (gait), FL, FR, RL, RR            0/1     -
=========  ====  ====================================================  ======  =========

:class:`FeatureWindow` keeps the last N rows; a new episode fills the window with its first row.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from optistate_env.estimation.noise import STATE_NAMES
from optistate_env.robots.robot import LEG_NAMES

__all__ = ["FEATURE_NAMES", "FEATURE_SLICES", "N_FEATURES", "FeatureWindow"]

_XYZ = ("x", "y", "z")
FEATURE_NAMES: tuple[str, ...] = (
    tuple(f"kf_{s}" for s in STATE_NAMES)
    + tuple(f"p_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ)
    + tuple(f"pdot_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ)
    + tuple(f"accel_{a}" for a in _XYZ)
    + tuple(f"alpha_{a}" for a in _XYZ)
    + tuple(f"f_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ)
    + tuple(f"c_{leg}" for leg in LEG_NAMES)
)
N_FEATURES = len(FEATURE_NAMES)
FEATURE_SLICES = {
    "kf_state": slice(0, 12),
    "foot_pos": slice(12, 24),
    "foot_vel": slice(24, 36),
    "imu_accel": slice(36, 39),
    "imu_ang_accel": slice(39, 42),
    "forces": slice(42, 54),
    "contact": slice(54, 58),
}
assert N_FEATURES == 58
_SIZES = [sl.stop - sl.start for sl in FEATURE_SLICES.values()]
assert [sl.start for sl in FEATURE_SLICES.values()] == list(np.cumsum([0, *_SIZES[:-1]]))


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
    """One row (F,) float32 from its parts (shapes as in the module table), each entry clipped
    to ±``bound`` (by default float32's largest, so the cast never overflows).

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
