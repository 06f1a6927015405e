"""Sensors: seeded bit-identical streams, noise statistics, configuration errors."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.control.pd import JointPD
from optistate_env.sim import DepthConfig, EncoderConfig, IMUConfig, World


def _stream(robot, seed, steps=400, terrain="rough"):
    w = World(robot=robot, terrain=terrain, seed=seed)
    pd = JointPD(60.0, 2.0, robot.torque_limit)
    out = []
    for k in range(steps):
        q, dq = w.joint_state()
        w.step(pd(robot.stand_pose, q, dq))
        if k % 5 == 4:
            s = w.read_sensors()
            out.append(np.concatenate([s.imu.quat_wxyz, s.imu.gyro_b, s.imu.accel_b, s.q, s.dq]))
    depth = w.render_depth()
    return np.array(out), depth, w


def test_same_seed_bit_identical_different_seed_differs(builtin_robot):
    a, da, _ = _stream(builtin_robot, 5)
    b, db, _ = _stream(builtin_robot, 5)
    c, dc, _ = _stream(builtin_robot, 6)
    assert a.tobytes() == b.tobytes()
    assert da.tobytes() == db.tobytes()
    assert not np.array_equal(a, c)
    assert not np.array_equal(da, dc)


def test_imu_at_rest_statistics(builtin_robot):
    w = World(robot=builtin_robot, terrain="flat", seed=2)
    pd = JointPD(60.0, 2.0, builtin_robot.torque_limit)
    for _ in range(1000):  # settle
        q, dq = w.joint_state()
        w.step(pd(builtin_robot.stand_pose, q, dq))
    acc, gyro, yaw = [], [], []
    for _ in range(3000):
        q, dq = w.joint_state()
        w.step(pd(builtin_robot.stand_pose, q, dq))
        s = w.read_sensors()
        acc.append(s.imu.accel_b)
        gyro.append(s.imu.gyro_b)
        yaw.append(s.imu.euler[2])
    acc, gyro = np.array(acc), np.array(gyro)
    _, R = w.base_pose()
    specific_force = R.T @ np.array([0.0, 0.0, 9.81])  # at rest, gravity's reaction, body frame
    np.testing.assert_allclose(acc.mean(0), specific_force, atol=0.08)
    np.testing.assert_allclose(gyro.mean(0), 0, atol=0.01)
    c = IMUConfig()
    assert gyro.std(0) == pytest.approx(np.full(3, c.gyro_noise), rel=0.2)
    truth_yaw = w.true_state()[2]
    assert abs(yaw[-1] - truth_yaw) < 0.1  # AHRS yaw drifts slowly …
    assert abs(yaw[-1] - yaw[0]) > 1e-4  # … but does drift


def test_sample_and_hold_rates(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    w.imu = type(w.imu)(IMUConfig(rate_hz=100.0), w.rng)
    readings = []
    for _ in range(40):
        w.step(np.zeros(12))
        readings.append(w.read_sensors().imu.time)
    assert len(set(readings)) == 4  # 40 ms at 100 Hz


@pytest.mark.parametrize(
    ("factory", "kwargs", "match"),
    [
        (DepthConfig, {"width": 0}, "width: expected an integer"),
        (DepthConfig, {"height": 0}, "height: expected an integer"),
        (DepthConfig, {"min_range": 3.0, "max_range": 2.0}, "min_range < max_range"),
        (DepthConfig, {"backend": "vulkan"}, "depth backend"),
        (IMUConfig, {"gyro_noise": -1.0}, "gyro_noise"),
        (IMUConfig, {"rate_hz": 0.0}, "rate_hz"),
        (EncoderConfig, {"position_noise": float("inf")}, "position_noise"),
    ],
)
def test_bad_sensor_config(factory, kwargs, match):
    with pytest.raises(ValueError, match=match):
        factory(**kwargs)
