"""Leg kinematics with pinocchio, built from the same MJCF text the simulator compiles.

Everything here is in the **body (base) frame** and depends on joint angles only: foot positions
``p_b`` (4, 3), foot velocities relative to the base ``ṗ_b = J(q) q̇`` (4, 3) and the leg
Jacobians ``J`` (4, 3, 3) with ``J[i] = ∂p_b[i] / ∂q_leg_i``. Joint vectors are (12,), legs
FL, FR, RL, RR × (hip, thigh, knee), as :class:`~optistate_env.robots.robot.Robot` orders them.

The estimator side uses this module on encoder readings; the tests check it against MuJoCo's own
kinematics (``mj_kinematics`` / ``mj_jac``) to 1e-8.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from optistate_env.robots.robot import Robot

__all__ = ["Kinematics"]


class Kinematics:
    """Body-frame foot kinematics of one robot (pinocchio model with a free-flyer base).

    Args:
        robot: the loaded robot; its :meth:`~optistate_env.robots.robot.Robot.mjcf_xml` is parsed
            by ``pinocchio.buildModelFromMJCF``.
    """

    def __init__(self, robot: Robot) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "robot.xml"
            path.write_text(robot.mjcf_xml())
            try:
                self.model = pin.buildModelFromMJCF(str(path))
            except Exception as exc:  # pinocchio raises std::exception wrappers
                raise ValueError(f"pinocchio could not parse the robot MJCF: {exc}") from exc
        self.data = self.model.createData()
        self._q = pin.neutral(self.model)
        self._cache_key: bytes | None = None
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

        self._idx_q = np.empty(12, dtype=int)
        self._idx_v = np.empty(12, dtype=int)
        for i, name in enumerate(robot.joint_names):
            if not self.model.existJointName(name):
                raise ValueError(f"joint {name!r} missing from the pinocchio model")
            jm = self.model.joints[self.model.getJointId(name)]
            if jm.nq != 1 or jm.nv != 1:
                raise ValueError(f"expected joint {name!r} to have one dof in pinocchio")
            self._idx_q[i] = jm.idx_q
            self._idx_v[i] = jm.idx_v

        self.base_frame = self.model.getFrameId(robot.base_body, pin.BODY)
        self.foot_frames: list[int] = []
        for leg in robot.legs:
            body = self.model.frames[self.model.getFrameId(leg.foot_body, pin.BODY)]
            placement = body.placement * pin.SE3(np.eye(3), np.asarray(leg.foot_pos_body))
            frame = pin.Frame(
                f"optistate_foot_{leg.name}", body.parentJoint, placement, pin.FrameType.OP_FRAME
            )
            self.foot_frames.append(self.model.addFrame(frame))
        self.data = self.model.createData()

        # The base pose at the neutral configuration (identity free flyer): everything is
        # expressed relative to it.
        pin.framesForwardKinematics(self.model, self.data, self._q)
        base = self.data.oMf[self.base_frame]
        self._base_R_T = base.rotation.T.copy()
        self._base_p = base.translation.copy()
        self.joint_range = robot.joint_range
        self._legs = robot.legs

    # -- internals --------------------------------------------------------------------------
    def _config(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (12,):
            raise ValueError(f"expected joint angles of shape (12,), got {q.shape}")
        self._q[self._idx_q] = q
        return self._q

    # -- public -----------------------------------------------------------------------------
    def foot_positions(self, q: np.ndarray) -> np.ndarray:
        """(12,) joint angles -> (4, 3) foot centres in the base frame, m."""
        pin.framesForwardKinematics(self.model, self.data, self._config(q))
        out = np.empty((4, 3))
        for i, f in enumerate(self.foot_frames):
            out[i] = self._base_R_T @ (self.data.oMf[f].translation - self._base_p)
        return out

    def jacobians(self, q: np.ndarray) -> np.ndarray:
        """(12,) joint angles -> (4, 3, 3) leg Jacobians ``∂p_b[i] / ∂q_leg_i`` (base frame)."""
        pin.computeJointJacobians(self.model, self.data, self._config(q))
        pin.updateFramePlacements(self.model, self.data)
        out = np.empty((4, 3, 3))
        for i, f in enumerate(self.foot_frames):
            J = pin.getFrameJacobian(self.model, self.data, f, pin.LOCAL_WORLD_ALIGNED)
            out[i] = self._base_R_T @ J[:3, self._idx_v[3 * i : 3 * i + 3]]
        return out

    def foot_velocities(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Joint angles and rates (12,) -> (4, 3) foot velocities w.r.t. the base, base frame."""
        dq = np.asarray(dq, dtype=float)
        if dq.shape != (12,):
            raise ValueError(f"expected joint velocities of shape (12,), got {dq.shape}")
        J = self.jacobians(q)
        return np.einsum("lij,lj->li", J, dq.reshape(4, 3))

    def foot_state(
        self, q: np.ndarray, dq: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One pass for all three: (p_b (4, 3), ṗ_b (4, 3), J (4, 3, 3)), read-only arrays.

        The last result is cached: the controller and the estimator of one tick evaluate the
        same encoder reading, and pay for it once."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        key = q.tobytes() + dq.tobytes()
        if key == self._cache_key:
            return self._cache
        J = self.jacobians(q)  # also leaves frame placements up to date
        p = np.empty((4, 3))
        for i, f in enumerate(self.foot_frames):
            p[i] = self._base_R_T @ (self.data.oMf[f].translation - self._base_p)
        pdot = np.einsum("lij,lj->li", J, dq.reshape(4, 3))
        for a in (p, pdot, J):
            a.flags.writeable = False
        self._cache_key, self._cache = key, (p, pdot, J)
        return self._cache

    def centroidal(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Whole-robot mass (kg), CoM (3,) in the base frame and (3, 3) rotational inertia about
        the CoM in base axes, at joint angles ``q``: the single rigid body of the MPC and KF."""
        cfg = self._config(q)
        pin.ccrba(self.model, self.data, cfg, np.zeros(self.model.nv))
        Ig = self.data.Ig
        com_b = self._base_R_T @ (self.data.com[0] - self._base_p)
        inertia_b = self._base_R_T @ Ig.inertia @ self._base_R_T.T
        return float(Ig.mass), com_b, inertia_b

    def stand_pose_ik(self, height_fraction: float = 0.75, iters: int = 200) -> np.ndarray:
        """A nominal standing pose for robots without a ``home`` keyframe: each foot straight
        below its hip at ``height_fraction`` of the leg's reach, solved by damped least squares
        within the joint limits from several seeds. Returns (12,) joint angles."""
        lo = np.where(np.isfinite(self.joint_range[:, 0]), self.joint_range[:, 0], -np.pi)
        hi = np.where(np.isfinite(self.joint_range[:, 1]), self.joint_range[:, 1], np.pi)
        q0 = np.clip(np.zeros(12), lo, hi)
        p0 = self.foot_positions(q0)
        self._config(q0)
        pin.forwardKinematics(self.model, self.data, self._q)
        hips = np.array(
            [
                self._base_R_T
                @ (self.data.oMi[self.model.getJointId(leg.joints[0])].translation - self._base_p)
                for leg in self._legs
            ]
        )
        reach = np.linalg.norm(p0 - hips, axis=1)
        target = np.column_stack([hips[:, 0], p0[:, 1], hips[:, 2] - height_fraction * reach])
        best = None
        best_err = np.inf
        rng = np.random.default_rng(0)
        seeds = [(lo + hi) / 2] + [rng.uniform(lo, hi) for _ in range(15)]
        for seed in seeds:
            q = seed.copy()
            for _ in range(iters):
                err = target - self.foot_positions(q)
                if np.max(np.abs(err)) < 1e-6:
                    break
                J = self.jacobians(q)
                for i in range(4):
                    Ji = J[i]
                    dq = Ji.T @ np.linalg.solve(Ji @ Ji.T + 1e-4 * np.eye(3), err[i])
                    q[3 * i : 3 * i + 3] += dq
                q = np.clip(q, lo, hi)
            e = float(np.max(np.abs(target - self.foot_positions(q))))
            if e < best_err:
                best, best_err = q.copy(), e
        if best is None or best_err > 1e-3:
            raise ValueError(
                f"could not find a standing pose for this robot (foot error {best_err:.3g} m); "
                "add a keyframe named 'home' to the MJCF"
            )
        return best
