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

import numpy as np

from optistate_env.robots.robot import Robot
from optistate_env.rotations import cross3

__all__ = ["HEIGHT_FRAMES", "LegOdometry", "OdometryReading"]

HEIGHT_FRAMES = ("body", "world")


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

    def __init__(self, robot: Robot, height_frame: str = "body") -> None:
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
        stance = contact > 0.5
        n_c = int(stance.sum())
        if n_c == 0:
            return OdometryReading(np.full(3, np.nan), float("nan"), p_b, pdot_b, 0)
        rel_b = pdot_b[stance] + cross3(np.asarray(gyro_b, dtype=float), p_b[stance])
        v_w = -(w_R_b @ rel_b.mean(axis=0))
        if self.height_frame == "body":
            r_z = -float(p_b[stance, 2].mean())
        else:
            r_z = -float((p_b[stance] @ w_R_b[2]).mean())
        return OdometryReading(v_w, r_z, p_b, pdot_b, n_c)
