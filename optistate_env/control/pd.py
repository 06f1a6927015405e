"""Joint-space PD control (standing, swing legs)."""

from __future__ import annotations

import numpy as np

__all__ = ["JointPD"]


class JointPD:
    """``τ = kp (q_des − q) + kd (q̇_des − q̇)`` per joint, clipped to the torque limits.

    Args:
        kp, kd: gains, scalars or (12,), N m/rad and N m s/rad; must be finite and >= 0.
        torque_limit: (12,) N m.
    """

    def __init__(
        self, kp: float | np.ndarray, kd: float | np.ndarray, torque_limit: np.ndarray
    ) -> None:
        self.kp = np.broadcast_to(np.asarray(kp, dtype=float), (12,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=float), (12,)).copy()
        for name, g in (("kp", self.kp), ("kd", self.kd)):
            if not np.all(np.isfinite(g)) or np.any(g < 0) or np.any(g > 1e4):
                raise ValueError(f"JointPD {name}: expected finite gains in [0, 1e4], got {g}")
        self.torque_limit = np.asarray(torque_limit, dtype=float)

    def __call__(
        self, q_des: np.ndarray, q: np.ndarray, dq: np.ndarray, dq_des: np.ndarray | None = None
    ) -> np.ndarray:
        err_v = -dq if dq_des is None else dq_des - dq
        tau = self.kp * (q_des - q) + self.kd * err_v
        return np.clip(tau, -self.torque_limit, self.torque_limit)
