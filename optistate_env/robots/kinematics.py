"""Leg kinematics with pinocchio, built from the same MJCF text the simulator compiles (or, for
a model loaded from a URDF by the pinocchio-only loader, the prepared URDF text).

Everything here is in the **body (base) frame** and depends on joint angles only: foot positions
``p_b`` (4, 3), foot velocities relative to the base ``ṗ_b = J(q) q̇`` (4, 3) and the leg
Jacobians ``J`` (4, 3, 3) with ``J[i] = ∂p_b[i] / ∂q_leg_i``. Joint vectors are (12,), legs
FL, FR, RL, RR × (hip, thigh, knee), as :class:`~optistate_env.robots.robot.Robot` orders them.

The estimator side uses this module on encoder readings; the tests check it against MuJoCo's own
kinematics (``mj_kinematics`` / ``mj_jac``) to 1e-8.

The per-tick :meth:`Kinematics.foot_state` (the controller's and the filters' hot path) runs a
compiled kernel over each leg's chain of three revolute joints, whose placements, axes and foot
offsets are read from the pinocchio model once; pinocchio itself costs about 60 µs a call through
its Python bindings, the kernel about 2 µs. A leg that is not such a chain (another joint type,
a joint between base and hip) makes :meth:`foot_state` use pinocchio instead; the tests check the
kernel against pinocchio to 1e-12.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numba as nb
import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from optistate_env.robots.model import RobotModel
    from optistate_env.robots.robot import Robot

__all__ = ["Kinematics"]

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0)}
_AXES["JointModelRZ"] = (0.0, 0.0, 1.0)


@nb.njit(cache=True)
def _foot_state_kernel(
    q, dq, rot, trans, axis, foot, base_RT, base_p, p, pdot, J
):  # pragma: no cover - compiled
    """Feet (4, 3), their velocities (4, 3) and leg Jacobians (4, 3, 3), body frame, written
    into ``p``, ``pdot``, ``J``. Leg ``i``, joint ``k``: placement ``rot[i, k]``, ``trans[i, k]``
    relative to the previous joint's frame (the first: the base joint's), unit ``axis[i, k]``
    in its own frame; ``foot[i]`` the foot centre in the last joint's frame."""
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    o = np.empty((3, 3))  # joint origins, base-joint frame
    a = np.empty((3, 3))  # joint axes, base-joint frame
    for i in range(4):
        for r in range(3):
            for c in range(3):
                R[r, c] = 1.0 if r == c else 0.0
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        for k in range(3):
            # T <- T · M_k: origin and rotation of joint k
            n0 = t0 + R[0, 0] * trans[i, k, 0] + R[0, 1] * trans[i, k, 1] + R[0, 2] * trans[i, k, 2]
            n1 = t1 + R[1, 0] * trans[i, k, 0] + R[1, 1] * trans[i, k, 1] + R[1, 2] * trans[i, k, 2]
            n2 = t2 + R[2, 0] * trans[i, k, 0] + R[2, 1] * trans[i, k, 1] + R[2, 2] * trans[i, k, 2]
            t0, t1, t2 = n0, n1, n2
            for r in range(3):
                for c in range(3):
                    Rn[r, c] = (
                        R[r, 0] * rot[i, k, 0, c]
                        + R[r, 1] * rot[i, k, 1, c]
                        + R[r, 2] * rot[i, k, 2, c]
                    )
            o[k, 0], o[k, 1], o[k, 2] = t0, t1, t2
            ux, uy, uz = axis[i, k, 0], axis[i, k, 1], axis[i, k, 2]
            for r in range(3):
                a[k, r] = Rn[r, 0] * ux + Rn[r, 1] * uy + Rn[r, 2] * uz
            # T <- T · Rot(u, q_k) (Rodrigues)
            th = q[3 * i + k]
            cs, sn = np.cos(th), np.sin(th)
            vc = 1.0 - cs
            E00 = cs + ux * ux * vc
            E01 = ux * uy * vc - uz * sn
            E02 = ux * uz * vc + uy * sn
            E10 = uy * ux * vc + uz * sn
            E11 = cs + uy * uy * vc
            E12 = uy * uz * vc - ux * sn
            E20 = uz * ux * vc - uy * sn
            E21 = uz * uy * vc + ux * sn
            E22 = cs + uz * uz * vc
            for r in range(3):
                x0, x1, x2 = Rn[r, 0], Rn[r, 1], Rn[r, 2]
                R[r, 0] = x0 * E00 + x1 * E10 + x2 * E20
                R[r, 1] = x0 * E01 + x1 * E11 + x2 * E21
                R[r, 2] = x0 * E02 + x1 * E12 + x2 * E22
        f0 = t0 + R[0, 0] * foot[i, 0] + R[0, 1] * foot[i, 1] + R[0, 2] * foot[i, 2]
        f1 = t1 + R[1, 0] * foot[i, 0] + R[1, 1] * foot[i, 1] + R[1, 2] * foot[i, 2]
        f2 = t2 + R[2, 0] * foot[i, 0] + R[2, 1] * foot[i, 1] + R[2, 2] * foot[i, 2]
        d0, d1, d2 = f0 - base_p[0], f1 - base_p[1], f2 - base_p[2]
        for r in range(3):
            p[i, r] = base_RT[r, 0] * d0 + base_RT[r, 1] * d1 + base_RT[r, 2] * d2
        for k in range(3):
            e0, e1, e2 = f0 - o[k, 0], f1 - o[k, 1], f2 - o[k, 2]
            c0 = a[k, 1] * e2 - a[k, 2] * e1
            c1 = a[k, 2] * e0 - a[k, 0] * e2
            c2 = a[k, 0] * e1 - a[k, 1] * e0
            for r in range(3):
                J[i, r, k] = base_RT[r, 0] * c0 + base_RT[r, 1] * c1 + base_RT[r, 2] * c2
        for r in range(3):
            pdot[i, r] = (
                J[i, r, 0] * dq[3 * i] + J[i, r, 1] * dq[3 * i + 1] + J[i, r, 2] * dq[3 * i + 2]
            )


class Kinematics:
    """Body-frame foot kinematics of one robot (pinocchio model with a free-flyer base).

    Args:
        robot: the loaded robot (a :class:`~optistate_env.robots.robot.Robot` or a
            :class:`~optistate_env.robots.model.RobotModel`); its ``mjcf_xml()`` is parsed by
            ``pinocchio.buildModelFromMJCF``, or, for a model loaded from a URDF, its
            ``urdf_xml()`` by ``pinocchio.buildModelFromXML`` with a free-flyer root joint.
    """

    def __init__(self, robot: Robot | RobotModel) -> None:
        urdf = robot.urdf_xml() if hasattr(robot, "urdf_xml") else None
        if urdf is not None:
            try:
                self.model = pin.buildModelFromXML(urdf, pin.JointModelFreeFlyer())
            except Exception as exc:  # pinocchio raises std::exception wrappers
                raise ValueError(f"pinocchio could not parse the robot URDF: {exc}") from exc
        else:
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
        self.legs = robot.legs  # (4,) LegSpec, FL, FR, RL, RR
        self._geometry: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._chains = self._leg_chains(robot)

    def _leg_chains(self, robot: Robot | RobotModel) -> tuple[np.ndarray, ...] | None:
        """(rot (4, 3, 3, 3), trans (4, 3, 3), axis (4, 3, 3), foot (4, 3)) of the compiled
        :meth:`foot_state`, in the world frame of the neutral configuration (as pinocchio's
        ``oMf``); None when a leg is not a plain chain of three revolute joints."""
        m = self.model
        pin.forwardKinematics(m, self.data, self._q)
        root = m.frames[self.base_frame].parentJoint
        rot, trans = np.zeros((4, 3, 3, 3)), np.zeros((4, 3, 3))
        axis, foot = np.zeros((4, 3, 3)), np.zeros((4, 3))
        for i, leg in enumerate(robot.legs):
            if list(leg.joints) != list(robot.joint_names[3 * i : 3 * i + 3]):
                return None
            ids = [m.getJointId(name) for name in leg.joints]
            parents = [root, ids[0], ids[1]]
            if [m.parents[j] for j in ids] != parents:
                return None
            if m.frames[self.foot_frames[i]].parentJoint != ids[2]:
                return None
            for k, j in enumerate(ids):
                kind = m.joints[j].shortname()
                if kind not in _AXES:
                    return None
                place = m.jointPlacements[j]
                if k == 0:
                    place = self.data.oMi[root] * place
                rot[i, k], trans[i, k], axis[i, k] = place.rotation, place.translation, _AXES[kind]
            foot[i] = m.frames[self.foot_frames[i]].placement.translation
        return rot, trans, axis, foot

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
        if q.shape != (12,) or dq.shape != (12,):
            raise ValueError(f"expected q and dq of shape (12,), got {q.shape}, {dq.shape}")
        if self._chains is not None:
            p, pdot, J = np.empty((4, 3)), np.empty((4, 3)), np.empty((4, 3, 3))
            _foot_state_kernel(q, dq, *self._chains, self._base_R_T, self._base_p, p, pdot, J)
        else:
            J = self.jacobians(q)  # also leaves frame placements up to date
            p = np.empty((4, 3))
            for i, f in enumerate(self.foot_frames):
                p[i] = self._base_R_T @ (self.data.oMf[f].translation - self._base_p)
            pdot = np.einsum("lij,lj->li", J, dq.reshape(4, 3))
        for a in (p, pdot, J):
            a.flags.writeable = False
        self._cache_key, self._cache = key, (p, pdot, J)
        return self._cache

    def joint_axes(self, q: np.ndarray) -> np.ndarray:
        """(12, 3) each leg joint's rotation axis in the base frame at joint angles ``q`` (unit
        vectors; their signs show the model's joint conventions)."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, self._config(q))
        out = np.empty((12, 3))
        for i, leg in enumerate(self._legs):
            for k, name in enumerate(leg.joints):
                j = m.getJointId(name)
                a = self._base_R_T @ pin.getJointJacobian(m, d, j, pin.WORLD)[3:, m.joints[j].idx_v]
                out[3 * i + k] = a / np.linalg.norm(a)
        return out

    def joint_inertia(self, q: np.ndarray) -> np.ndarray:
        """(12,) the diagonal of the joint-space inertia matrix (pinocchio's CRBA) at the leg
        joints, kg m², trunk fixed, at joint angles ``q``: what a joint's PD gain moves."""
        M = pin.crba(self.model, self.data, self._config(q))
        return np.array(np.diag(M)[self._idx_v])

    def centroidal(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Whole-robot mass (kg), CoM (3,) in the base frame and (3, 3) rotational inertia about
        the CoM in base axes, at joint angles ``q``: the single rigid body of the MPC and KF."""
        cfg = self._config(q)
        pin.ccrba(self.model, self.data, cfg, np.zeros(self.model.nv))
        Ig = self.data.Ig
        com_b = self._base_R_T @ (self.data.com[0] - self._base_p)
        inertia_b = self._base_R_T @ Ig.inertia @ self._base_R_T.T
        return float(Ig.mass), com_b, inertia_b

    def leg_geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the standing pose is measured against, from the joint placements alone (no
        assumption on the joints' zero angles or signs):

        - ``hips_b`` (4, 3): the hip (first leg joint) origins, base frame;
        - ``reach`` (4,): the hip-to-foot distance with thigh and calf in line,
          ``sqrt(|d|² + (l_thigh + l_calf)²)``, ``d`` the hip-to-thigh-joint offset and the
          lengths measured square to the thigh and knee axes;
        - ``plane_y`` (4,): the foot's lateral position with the hip abduction at zero (the leg's
          plane), base frame.
        """
        if self._geometry is not None:
            return self._geometry
        m, d = self.model, self.data
        q = self._config(np.zeros(12)).copy()
        pin.computeJointJacobians(m, d, q)
        pin.framesForwardKinematics(m, d, q)
        hips, reach = np.empty((4, 3)), np.empty(4)
        for i, leg in enumerate(self._legs):
            ids = [m.getJointId(n) for n in leg.joints]
            o = [self._base_R_T @ (d.oMi[j].translation - self._base_p) for j in ids]
            foot = self._base_R_T @ (d.oMf[self.foot_frames[i]].translation - self._base_p)
            lengths = []
            for j, a, b in ((ids[1], o[1], o[2]), (ids[2], o[2], foot)):
                jac = pin.getJointJacobian(m, d, j, pin.WORLD)
                axis = self._base_R_T @ jac[3:, m.joints[j].idx_v]
                axis /= np.linalg.norm(axis)
                seg = b - a
                lengths.append(float(np.linalg.norm(seg - axis * (axis @ seg))))
            hips[i] = o[0]
            reach[i] = float(np.sqrt(np.sum((o[1] - o[0]) ** 2) + sum(lengths) ** 2))
        plane_y = self.foot_positions(np.zeros(12))[:, 1]
        for a in (hips, reach, plane_y):
            a.flags.writeable = False
        self._geometry = (hips, reach, plane_y)
        return self._geometry

    def stand_pose_ik(
        self,
        height_fraction: float = 0.75,
        iters: int = 200,
        seed_pose: np.ndarray | None = None,
    ) -> np.ndarray:
        """A standing pose: each foot straight below its hip (in the leg's plane) at
        ``height_fraction`` of the leg's reach (:meth:`leg_geometry`), solved leg by leg by damped
        least squares within the joint limits from several seeds. The knee bends the way its
        limits allow; where they allow both ways, the first solution from ``seed_pose`` (e.g. a
        rejected keyframe, whose knees bend the intended way), else from the middle of the
        ranges. Returns (12,) joint angles.

        Raises:
            ValueError: a leg cannot reach its target within its joint limits (names the legs).
        """
        lo = np.where(np.isfinite(self.joint_range[:, 0]), self.joint_range[:, 0], -np.pi)
        hi = np.where(np.isfinite(self.joint_range[:, 1]), self.joint_range[:, 1], np.pi)
        hips, reach, plane_y = self.leg_geometry()
        target = np.column_stack([hips[:, 0], plane_y, hips[:, 2] - height_fraction * reach])
        rng = np.random.default_rng(0)
        seeds = [(lo + hi) / 2] + [rng.uniform(lo, hi) for _ in range(15)]
        if seed_pose is not None:
            seeds.insert(0, np.clip(np.asarray(seed_pose, dtype=float), lo, hi))
        best = np.zeros(12)
        best_err = np.full(4, np.inf)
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
            e = np.max(np.abs(target - self.foot_positions(q)), axis=1)
            for i in range(4):
                # the first seed that reaches the target keeps its leg (its knee branch)
                if e[i] < best_err[i] and best_err[i] > 1e-6:
                    best[3 * i : 3 * i + 3], best_err[i] = q[3 * i : 3 * i + 3], e[i]
            if np.max(best_err) <= 1e-6:
                break
        if np.max(best_err) > 1e-3:
            bad = [
                f"{leg.name} (foot {1e3 * best_err[i]:.0f} mm off)"
                for i, leg in enumerate(self._legs)
                if best_err[i] > 1e-3
            ]
            raise ValueError(
                f"no standing pose within the joint limits: legs {', '.join(bad)} cannot put the "
                f"foot under the hip at {height_fraction:.2f} of the leg's reach"
            )
        return best
