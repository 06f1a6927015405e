"""Leg odometry (paper eq. 3–4): trunk velocity and height from the stance feet.

From encoder readings ``q, q̇`` the robot model gives foot positions ``p_i`` and velocities
``ṗ_i = J_i(q) q̇_i`` in the body frame. With the gyro's body-frame rate ``ω_b`` and the
body-to-world rotation ``w_R_b``, over the ``n_c`` legs in (reference) contact::

    v_odom = −(1/n_c) Σ w_R_b (ṗ_i + ω_b × p_i)          world frame
    r_z    = −(1/n_c) Σ p_z,i                             body frame (paper), or
    r_z    = −(1/n_c) Σ (w_R_b p_i)_z                     ``height_frame="world"``

The gyro is a body-frame sensor, so ``ω × p`` is evaluated in the body frame before rotating;
the paper writes ``ω_imu`` for exactly this reading. The height is the trunk's height above its
stance feet: on flat ground it equals the world ``r_z``; on an incline it does not (the filter
sees the height above the slope, as the paper's filter does).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

if TYPE_CHECKING:  # either loader's robot: the estimators read the same fields of both
    from optistate_env.robots import Robot, RobotModel

__all__ = ["HEIGHT_FRAMES", "LegOdometry", "OdometryReading", "odometry_kernel"]

HEIGHT_FRAMES = ("body", "world")


@nb.njit(cache=True)
def odometry_kernel(p_b, pdot_b, gyro_b, w_R_b, contact, world_height, v_w):  # pragma: no cover
    """The equations above, compiled: writes ``v_w`` (3,) and returns ``(r_z, n_c)``; NaN
    velocity and height when no leg is in contact. ``world_height``: the world-frame height
    instead of the paper's body-frame one."""
    n = 0
    s0, s1, s2, hz = 0.0, 0.0, 0.0, 0.0
    g0, g1, g2 = gyro_b[0], gyro_b[1], gyro_b[2]
    for i in range(4):
        if contact[i] <= 0.5:
            continue
        n += 1
        px, py, pz = p_b[i, 0], p_b[i, 1], p_b[i, 2]
        s0 += pdot_b[i, 0] + g1 * pz - g2 * py
        s1 += pdot_b[i, 1] + g2 * px - g0 * pz
        s2 += pdot_b[i, 2] + g0 * py - g1 * px
        hz += w_R_b[2, 0] * px + w_R_b[2, 1] * py + w_R_b[2, 2] * pz if world_height else pz
    if n == 0:
        v_w[:] = np.nan
        return np.nan, 0
    s0, s1, s2 = s0 / n, s1 / n, s2 / n
    for r in range(3):
        v_w[r] = -(w_R_b[r, 0] * s0 + w_R_b[r, 1] * s1 + w_R_b[r, 2] * s2)
    return -hz / n, n


@dataclass(frozen=True)
class OdometryReading:
    """Leg odometry at one tick. ``v_w``/``r_z`` are NaN when no leg is in contact."""

    v_w: np.ndarray  # (3,) trunk velocity, world frame, m/s
    r_z: float  # m, trunk height above the stance feet
    p_b: np.ndarray  # (4, 3) foot positions, body frame, m
    pdot_b: np.ndarray  # (4, 3) foot velocities relative to the trunk, body frame, m/s
    n_contact: int


class LegOdometry:
    """Leg odometry for one robot model (pinocchio kinematics, built from the robot's MJCF)."""

    def __init__(self, robot: Robot | RobotModel, height_frame: str = "body") -> None:
        if height_frame not in HEIGHT_FRAMES:
            raise ValueError(f"height_frame: expected one of {HEIGHT_FRAMES}, got {height_frame!r}")
        self.kin = robot.kinematics
        self.height_frame = height_frame

    def measure(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        gyro_b: np.ndarray,
        w_R_b: np.ndarray,
        contact: np.ndarray,
    ) -> OdometryReading:
        """Odometry from encoders ``q, dq`` (12,), gyro (3,), rotation (3, 3), contact (4,)."""
        q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        contact = np.asarray(contact, dtype=float)
        if q.shape != (12,) or dq.shape != (12,) or contact.shape != (4,):
            raise ValueError(
                f"expected q (12,), dq (12,), contact (4,), got {q.shape}, {dq.shape}, "
                f"{contact.shape}"
            )
        p_b, pdot_b, _ = self.kin.foot_state(q, dq)
        v_w = np.empty(3)
        gyro = np.ascontiguousarray(gyro_b, dtype=float)
        R = np.ascontiguousarray(w_R_b, dtype=float)
        r_z, n_c = odometry_kernel(p_b, pdot_b, gyro, R, contact, self.height_frame == "world", v_w)
        return OdometryReading(v_w, float(r_z), p_b, pdot_b, int(n_c))
