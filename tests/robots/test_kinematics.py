"""pinocchio kinematics against MuJoCo's own, at random configurations and velocities."""

from __future__ import annotations

import mujoco
import numpy as np

from optistate_env.rotations import matrix_from_quat_wxyz


def _random_state(robot, model, data, idx, rng):
    lo = np.where(np.isfinite(robot.joint_range[:, 0]), robot.joint_range[:, 0], -np.pi)
    hi = np.where(np.isfinite(robot.joint_range[:, 1]), robot.joint_range[:, 1], np.pi)
    q = rng.uniform(lo, hi)
    dq = rng.normal(0.0, 3.0, 12)
    quat = rng.normal(size=4)
    data.qpos[idx.free_qpos : idx.free_qpos + 3] = rng.normal(0.0, 1.0, 3)
    data.qpos[idx.free_qpos + 3 : idx.free_qpos + 7] = quat / np.linalg.norm(quat)
    data.qpos[idx.joint_qpos] = q
    data.qvel[idx.free_dof : idx.free_dof + 6] = rng.normal(0.0, 1.0, 6)
    data.qvel[idx.joint_dof] = dq
    mujoco.mj_forward(model, data)
    return q, dq


def test_pinocchio_matches_mujoco(any_robot):
    robot = any_robot
    kin = robot.kinematics
    model = robot.compile()
    data = mujoco.MjData(model)
    idx = robot.index(model)
    rng = np.random.default_rng(42)
    jacp = np.zeros((3, model.nv))
    for _ in range(50):
        q, dq = _random_state(robot, model, data, idx, rng)
        r_w = data.xpos[idx.base_body]
        R = matrix_from_quat_wxyz(data.xquat[idx.base_body])
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, idx.base_body, vel, 0)
        w_w, v_w = vel[:3], vel[3:]
        p, pdot, J = kin.foot_state(q, dq)
        for i, g in enumerate(idx.foot_geoms):
            x_f = data.geom_xpos[g]
            # position of the foot relative to the base, body frame
            np.testing.assert_allclose(p[i], R.T @ (x_f - r_w), atol=1e-8)
            # velocity relative to the base, body frame: remove base translation and rotation
            mujoco.mj_jac(model, data, jacp, None, x_f, int(model.geom_bodyid[g]))
            v_f = jacp @ data.qvel
            expected_pdot = R.T @ (v_f - v_w - np.cross(w_w, x_f - r_w))
            np.testing.assert_allclose(pdot[i], expected_pdot, atol=1e-8)
            # leg Jacobian: the leg's columns of MuJoCo's world Jacobian, in the body frame
            np.testing.assert_allclose(
                J[i], R.T @ jacp[:, idx.joint_dof[3 * i : 3 * i + 3]], atol=1e-8
            )
        np.testing.assert_allclose(kin.foot_positions(q), p, atol=1e-12)
        np.testing.assert_allclose(kin.foot_velocities(q, dq), pdot, atol=1e-12)


def test_centroidal_matches_mujoco(any_robot):
    robot = any_robot
    model = robot.compile()
    data = mujoco.MjData(model)
    idx = robot.index(model)
    data.qpos[idx.joint_qpos] = robot.stand_pose
    mujoco.mj_forward(model, data)
    mass, com_b, _ = robot.kinematics.centroidal(robot.stand_pose)
    assert mass == np.sum(model.body_mass) or abs(mass - np.sum(model.body_mass)) < 1e-9
    R = data.xmat[idx.base_body].reshape(3, 3)
    np.testing.assert_allclose(
        com_b, R.T @ (data.subtree_com[idx.base_body] - data.xpos[idx.base_body]), atol=1e-9
    )


def test_stand_pose_ik_for_robot_without_keyframe(second_robot):
    p = second_robot.kinematics.foot_positions(second_robot.stand_pose)
    # feet under the hips, level
    assert np.ptp(p[:, 2]) < 1e-4
    assert np.all(p[:, 2] < -0.3)


def test_compiled_foot_state_matches_pinocchio(any_robot):
    """The compiled per-tick kernel against pinocchio's own frames and Jacobians."""
    kin = any_robot.kinematics
    assert kin._chains is not None  # both test robots are plain 3-joint legs
    rng = np.random.default_rng(7)
    for _ in range(100):
        q, dq = rng.uniform(-np.pi, np.pi, 12), rng.normal(0.0, 5.0, 12)
        p, pdot, J = kin.foot_state(q, dq)
        J_ref = kin.jacobians(q)
        np.testing.assert_allclose(p, kin.foot_positions(q), atol=1e-12)
        np.testing.assert_allclose(J, J_ref, atol=1e-12)
        np.testing.assert_allclose(
            pdot, np.einsum("lij,lj->li", J_ref, dq.reshape(4, 3)), atol=1e-12
        )


def test_foot_state_falls_back_to_pinocchio(any_robot):
    """Without the compiled chains (another leg structure) the same numbers come from pinocchio."""
    kin = any_robot.kinematics
    q, dq = any_robot.stand_pose + 0.1, np.linspace(-1.0, 1.0, 12)
    fast = [a.copy() for a in kin.foot_state(q, dq)]
    chains, kin._chains, kin._cache_key = kin._chains, None, None
    try:
        slow = kin.foot_state(q, dq)
    finally:
        kin._chains, kin._cache_key = chains, None
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
