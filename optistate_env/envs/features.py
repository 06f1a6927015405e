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


def feature_row(
    kf_state: np.ndarray,
    p_b: np.ndarray,
    pdot_b: np.ndarray,
    accel_b: np.ndarray,
    alpha_b: np.ndarray,
    forces_w: np.ndarray,
    contact: np.ndarray,
) -> np.ndarray:
    """One row (F,) float32 from its parts (shapes as in the module table)."""
    row = np.empty(N_FEATURES, dtype=np.float32)
    for name, part in (
        ("kf_state", kf_state),
        ("foot_pos", p_b),
        ("foot_vel", pdot_b),
        ("imu_accel", accel_b),
        ("imu_ang_accel", alpha_b),
        ("forces", forces_w),
        ("contact", contact),
    ):
        row[FEATURE_SLICES[name]] = np.ravel(part)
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
