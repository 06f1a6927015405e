"""The world: truth in the DESIGN §3 convention, standing under PD on every terrain, faults."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optistate_env.control.pd import JointPD
from optistate_env.sim import TERRAINS, World, WorldConfig


def test_known_pose_and_twist_give_expected_state(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    roll, pitch, yaw = 0.1, -0.2, 2.5
    q_xyzw = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # independent of ours
    a, b = w.index.free_qpos, w.index.free_dof
    w.data.qpos[a : a + 3] = [1.0, -2.0, 0.35]
    w.data.qpos[a + 3 : a + 7] = [q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]]
    omega_w = np.array([0.3, -0.4, 0.5])
    v_w = np.array([0.8, 0.1, -0.05])
    R = Rotation.from_quat(q_xyzw).as_matrix()
    w.data.qvel[b : b + 3] = v_w
    w.data.qvel[b + 3 : b + 6] = R.T @ omega_w  # MuJoCo: free-joint angular velocity, body frame
    x = w.true_state()
    np.testing.assert_allclose(x[:3], [roll, pitch, yaw], atol=1e-12)
    np.testing.assert_allclose(x[3:6], [1.0, -2.0, 0.35])
    np.testing.assert_allclose(x[6:9], omega_w, atol=1e-12)
    np.testing.assert_allclose(x[9:12], v_w)


def test_truth_velocity_matches_finite_differences(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    b = w.index.free_dof
    w.data.qvel[b : b + 6] = [0.3, -0.2, 0.1, 0.5, -0.7, 0.9]
    x0 = w.true_state()
    qpos = w.data.qpos.copy()
    dt = 1e-7
    mujoco.mj_integratePos(w.model, w.data.qpos, w.data.qvel, dt)
    x1 = w.true_state()
    w.data.qpos[:] = qpos
    np.testing.assert_allclose((x1[3:6] - x0[3:6]) / dt, x0[9:12], atol=1e-6)
    # small-angle: Euler rates ≈ ω_w at this attitude (identity) to first order
    np.testing.assert_allclose((x1[:3] - x0[:3]) / dt, x0[6:9], atol=1e-5)


def test_yaw_is_unwrapped(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    a = w.index.free_qpos
    yaws = []
    for k in range(80):
        yaw = 0.1 * k
        w.data.qpos[a + 3 : a + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        yaws.append(w.true_state()[2])
    np.testing.assert_allclose(yaws, 0.1 * np.arange(80), atol=1e-9)


@pytest.mark.parametrize("terrain", TERRAINS)
@pytest.mark.parametrize("robot_name", ["builtin", "anymal_like"])
def test_stands_for_5_seconds_under_joint_pd(terrain, robot_name, builtin_robot, second_robot):
    robot = builtin_robot if robot_name == "builtin" else second_robot
    w = World(robot=robot, terrain=terrain, seed=11)
    pd = JointPD(kp=60.0, kd=2.0, torque_limit=robot.torque_limit)
    x0 = w.true_state()
    for _ in range(5000):
        q, dq = w.joint_state()
        w.step(pd(robot.stand_pose, q, dq))
        assert not w.fallen()
    x = w.true_state()
    assert w.time == pytest.approx(5.0)
    assert x[5] - w.terrain.height(x[3], x[4]) > 0.85 * robot.stand_height
    assert np.all(np.abs(x[:2]) < 0.1)  # level
    assert np.linalg.norm(x[3:5] - x0[3:5]) < 0.05  # did not wander
    assert np.all(np.abs(x[6:]) < 0.05)  # at rest


def test_fall_is_detected(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    a = w.index.free_qpos
    w.data.qpos[a + 3 : a + 7] = [np.cos(0.7), np.sin(0.7), 0, 0]  # rolled 1.4 rad
    assert w.fallen()


def test_bad_torques_and_config(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        w.step(np.zeros(11))
    with pytest.raises(ValueError, match="finite"):
        w.step(np.full(12, np.nan))
    w.step(np.full(12, 1e6))  # clipped to the limits, not an error
    np.testing.assert_allclose(w.data.ctrl[w.index.actuators], builtin_robot.torque_limit)
    with pytest.raises(ValueError, match="physics_dt"):
        WorldConfig(physics_dt=0.5)


@pytest.mark.parametrize("terrain", ["flat", "rough"])
def test_motor_steps_reusing_the_sensor_forward_match_plain_mj_step(builtin_robot, terrain):
    """step_motors skips the first mj_step's position/velocity stages when read_sensors has just
    computed them; the trajectory is bit-identical to plain mj_step calls."""
    worlds = [World(builtin_robot, terrain, seed=4) for _ in range(2)]
    worlds[1].reuse_forward = False
    rng = np.random.default_rng(0)
    kp, kd = np.full(12, 30.0), np.full(12, 1.0)
    for _ in range(100):
        q_des = builtin_robot.stand_pose + rng.normal(0.0, 0.1, 12)
        tau = rng.normal(0.0, 2.0, 12)
        for w in worlds:
            w.read_sensors()
            w.step_motors(q_des, np.zeros(12), kp, kd, tau, n=5)
    np.testing.assert_array_equal(worlds[0].data.qpos, worlds[1].data.qpos)
    np.testing.assert_array_equal(worlds[0].data.qvel, worlds[1].data.qvel)
    f0, f1 = (w.fallen(w.true_state()) for w in worlds)
    assert f0 == f1 == worlds[0].fallen()


def _box_speed_after_push(cone: str, angle_deg: float, ratio: float) -> float:
    """A 1 kg box on μ = 0.2 ground pushed horizontally at ``ratio`` × its weight for 1 s."""
    from optistate_env.sim.world import FRICTION_CONES

    m = mujoco.MjModel.from_xml_string(
        """<mujoco><option timestep="0.001"/><worldbody>
        <geom type="plane" size="5 5 0.1" friction="0.2 0.005 0.0001" priority="1"/>
        <body pos="0 0 0.03"><freejoint/><geom type="box" size="0.03 0.03 0.03" mass="1"/></body>
        </worldbody></mujoco>"""
    )
    m.opt.cone = FRICTION_CONES[cone]
    d = mujoco.MjData(m)
    a = np.radians(angle_deg)
    for _ in range(1000):
        d.xfrc_applied[1, :3] = ratio * 9.81 * np.array([np.cos(a), np.sin(a), 0.0])
        mujoco.mj_step(m, d)
    return float(np.linalg.norm(d.qvel[:2]))


def test_the_elliptic_cone_holds_the_same_friction_in_every_direction():
    # the pyramidal cone's diamond slides at mu/sqrt(2) along its diagonal (docs/world.md)
    assert _box_speed_after_push("pyramidal", 0.0, 0.17) < 0.01
    assert _box_speed_after_push("pyramidal", 45.0, 0.17) > 0.1
    for angle in (0.0, 45.0):
        assert _box_speed_after_push("elliptic", angle, 0.17) < 0.01
        assert _box_speed_after_push("elliptic", angle, 0.25) > 0.1


def test_the_world_uses_the_configured_friction_cone(builtin_robot):
    assert World(builtin_robot, terrain="flat").model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    old = World(builtin_robot, terrain="flat", config=WorldConfig(friction_cone="pyramidal"))
    assert old.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    with pytest.raises(
        ValueError, match=r"friction_cone: expected one of \['elliptic', 'pyramidal'\]"
    ):
        WorldConfig(friction_cone="square")
