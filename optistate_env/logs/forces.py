"""Ground-reaction forces for estimators that need them, on a log without an MPC.

Two rules, and the imported log's ``meta["forces"]`` says which one made its ``forces_w``:

- ``"joint_torques"`` (the log has joint torques): each stance leg's force from its measured
  torques, ``f_b = −J⁻ᵀ (τ − τ_g)``, gravity-compensated (``τ_g`` the leg joints' gravity
  torques, pinocchio's generalised gravity at the joint angles and the base orientation), then
  ``f_w = w_R_b f_b``; swing legs 0. The sign is the controller's ``τ = Jᵀ(−w_R_bᵀ f)``
  (:mod:`optistate_env.control.locomotion`). A leg whose Jacobian is singular
  (``cond(J) > 1e6``, a straight knee) falls back to the static split for that tick (counted in
  ``meta["forces_singular_ticks"]``).
- ``"static_split"`` (no torques): the robot's weight shared equally by the feet in contact,
  ``f_w = (0, 0, m g / n_stance)`` on each, 0 on the others and on every foot when none is in
  contact.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from optistate_env.rotations import matrix_from_quat_wxyz, quat_wxyz_to_xyzw

__all__ = ["TorqueForces", "static_split"]

GRAVITY = 9.81


def static_split(contact: np.ndarray, mass: float) -> np.ndarray:
    """(n, 12) world forces of the static split for ``contact`` (n, 4) (> 0.5: in contact)."""
    stance = np.asarray(contact, dtype=float) > 0.5
    n_st = stance.sum(axis=1, keepdims=True)
    fz = np.where(stance, mass * GRAVITY / np.maximum(n_st, 1), 0.0)
    out = np.zeros((len(stance), 4, 3))
    out[:, :, 2] = fz
    return out.reshape(-1, 12)


def _ill_conditioned(J: np.ndarray, limit: float) -> np.ndarray:
    """``cond(J) > limit`` (2-norm) for 3 × 3 matrices (…, 3, 3), with the SVD only where the
    cheap bound ``cond(J) ≤ ‖J‖_F³ / |det J|`` (from ``σ_min ≥ |det J| / σ_max²``,
    ``σ_max ≤ ‖J‖_F``) does not already settle it."""
    det = np.abs(np.einsum("...i,...i->...", J[..., 0, :], np.cross(J[..., 1, :], J[..., 2, :])))
    bound = np.sqrt(np.einsum("...ij,...ij->...", J, J)) ** 3
    out = np.zeros(J.shape[:-2], dtype=bool)
    unsure = ~(bound < 0.5 * limit * det)  # NaN-safe: an undecided bound goes to the SVD
    if unsure.any():
        out[unsure] = np.linalg.cond(J[unsure]) > limit
    return out


class TorqueForces:
    """Stance forces from joint torques (module docstring) for one robot (a ``RobotModel``
    or ``Robot``: its ``kinematics``, ``mass``)."""

    def __init__(self, robot) -> None:
        self.kin = robot.kinematics
        self.mass = float(robot.mass)
        self.model = self.kin.model
        self.data = self.model.createData()
        self.singular = 0

    def _gravity(self, q: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
        cfg = self.kin._config(q).copy()
        cfg[3:7] = quat_wxyz_to_xyzw(quat_wxyz)
        g = pin.computeGeneralizedGravity(self.model, self.data, cfg)
        return np.asarray(g)[self.kin._idx_v]

    def forces(
        self,
        q: np.ndarray,
        tau: np.ndarray,
        contact: np.ndarray,
        quat_wxyz: np.ndarray,
    ) -> np.ndarray:
        """(n, 12) world forces for joint angles, torques (n, 12), contact (n, 4) and the base
        orientation (n, 4) (w, x, y, z) of each tick."""
        n = len(q)
        out = np.zeros((n, 4, 3))
        stance = np.asarray(contact) > 0.5
        ticks = np.flatnonzero(stance.any(axis=1))
        if not len(ticks):
            return out.reshape(n, 12)
        m = len(ticks)
        J, t, w_R_b = np.empty((m, 4, 3, 3)), np.empty((m, 12)), np.empty((m, 3, 3))
        zeros = np.zeros(12)
        for j, k in enumerate(ticks):  # the kinematics one tick at a time, the algebra batched
            J[j] = self.kin.foot_state(q[k], zeros)[2]
            t[j] = tau[k] - self._gravity(q[k], quat_wxyz[k])
            w_R_b[j] = matrix_from_quat_wxyz(quat_wxyz[k])
        legs = stance[ticks]  # (m, 4)
        singular = legs & _ill_conditioned(J, 1e6)
        ok = legs & ~singular
        J_T = np.where(ok[..., None, None], np.swapaxes(J, -1, -2), np.eye(3))
        f_b = -np.linalg.solve(J_T, t.reshape(m, 4, 3, 1))[..., 0]  # (m, 4, 3)
        f_w = np.einsum("mij,mlj->mli", w_R_b, f_b)
        fallback = static_split(contact[ticks], self.mass).reshape(m, 4, 3)
        out[ticks] = np.where(ok[..., None], f_w, np.where(singular[..., None], fallback, 0.0))
        self.singular += int(singular.sum())
        return out.reshape(n, 12)
