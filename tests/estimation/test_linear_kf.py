"""The Cheetah-style linear KF baseline: a dense reference step, standing and trotting accuracy,
screening of bad readings, shapes and noise files. ``flat_log`` (conftest) is a 4 s truth-fed
trot on flat ground, seed 0."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from optistate_env.conventions import STATE_NAMES
from optistate_env.estimation.linear_kf import (
    LINEAR_KF_MEAS_NAMES,
    LINEAR_KF_STATE_NAMES,
    LinearKF,
    LinearKFConfig,
    default_linear_kf_noise,
)
from optistate_env.estimation.noise import (
    NoiseModel,
    default_noise_path,
    load_noise,
)
from optistate_env.estimation.recording import replay
from optistate_env.rotations import matrix_from_euler
from optistate_env.sim.world import World

DT = 0.005


def _rmse(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=0))


# -- the filter's equations, written out densely ----------------------------------------------
def test_step_matches_a_dense_reference_kf(builtin_robot, flat_log):
    """One tick against F, Q, H, R built as full matrices and the textbook Joseph update."""
    kf = LinearKF(builtin_robot, LinearKFConfig(touchdown_ramp=0.0))
    kf.reset(flat_log["true_state"][0])
    k0 = 150
    for k in range(k0):
        kf.step(flat_log.reading(k), flat_log["forces_w"][k], flat_log["contact"][k])
    s, P = kf.s.copy(), kf.P.copy()
    reading, c = flat_log.reading(k0), flat_log["contact"][k0]
    assert 0 < c.sum() < 4  # a tick with swing legs: the inflated noise matters
    x = kf.step(reading, flat_log["forces_w"][k0], c)

    imu = reading.imu
    w_R_b = matrix_from_euler(imu.euler)
    F = np.eye(18)
    F[0:3, 3:6] = DT * np.eye(3)
    u = np.zeros(18)
    u[3:6] = DT * (w_R_b @ imu.accel_b + np.array([0.0, 0.0, -9.81]))
    gq = np.ones(18)
    gq[6:] = np.repeat(np.where(c > 0.5, 1.0, 1e3), 3)
    Qe = np.diag(np.sqrt(gq)) @ kf.Q @ np.diag(np.sqrt(gq))
    s_pred = F @ s + u
    P_pred = F @ P @ F.T + Qe

    p_b, pdot_b, _ = builtin_robot.kinematics.foot_state(reading.q, reading.dq)
    z = np.concatenate(
        [
            (w_R_b @ p_b.T).T.ravel(),
            np.concatenate([-w_R_b @ (pdot_b[i] + np.cross(imu.gyro_b, p_b[i])) for i in range(4)]),
        ]
    )
    H = np.zeros((24, 18))
    for i in range(4):
        H[3 * i : 3 * i + 3, 0:3] = -np.eye(3)
        H[3 * i : 3 * i + 3, 6 + 3 * i : 9 + 3 * i] = np.eye(3)
        H[12 + 3 * i : 15 + 3 * i, 3:6] = np.eye(3)
    gr = np.tile(np.repeat(np.where(c > 0.5, 1.0, 1e3), 3), 2)
    Re = np.diag(np.sqrt(gr)) @ kf.R[:24, :24] @ np.diag(np.sqrt(gr))
    K = P_pred @ H.T @ np.linalg.inv(H @ P_pred @ H.T + Re)
    s_ref = s_pred + K @ (z - H @ s_pred)
    A = np.eye(18) - K @ H
    P_ref = A @ P_pred @ A.T + K @ Re @ K.T

    np.testing.assert_allclose(kf.s, s_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(kf.P, P_ref, rtol=1e-7, atol=1e-14)
    np.testing.assert_array_equal(kf.P, kf.P.T)
    np.testing.assert_allclose(x[6:9], w_R_b @ imu.gyro_b, atol=1e-12)
    np.testing.assert_allclose(x[[3, 4, 5, 9, 10, 11]], kf.s[:6])
    np.testing.assert_allclose(kf.cov[9:12, 9:12], kf.P[3:6, 3:6])


# -- accuracy -----------------------------------------------------------------------------------
@pytest.mark.parametrize("robot_fixture", ["builtin_robot", "second_robot"])
def test_standing_still_velocity_near_zero_height_tracks_truth(robot_fixture, request):
    robot = request.getfixturevalue(robot_fixture)
    world = World(robot=robot, terrain="flat", seed=0)
    kf = LinearKF(robot)
    kf.reset()  # no x0: height from the stance feet, at rest
    zeros, contact = np.zeros(12), np.ones(4)
    est, truth = [], []
    for _ in range(400):  # 2 s
        est.append(kf.step(world.read_sensors(), zeros, contact))
        truth.append(world.true_state())
        world.step_motors(robot.stand_pose, zeros, 60 * np.ones(12), 2 * np.ones(12), zeros, n=5)
    est, truth = np.array(est), np.array(truth)
    settled = slice(100, None)  # after the drop onto the ground (0.5 s)
    assert np.max(np.abs(est[settled, 9:12])) < 0.05
    assert np.max(np.abs(est[settled, 9:12] - truth[settled, 9:12])) < 0.03
    # The trunk sags by about 2 cm while settling; the estimate follows it to within 5 mm.
    assert np.ptp(truth[:, 5]) > 0.01
    assert np.max(np.abs(est[:, 5] - truth[:, 5])) < 0.005
    assert kf.rejected_total == 0


def test_trot_replay_velocity_and_height(builtin_robot, flat_log):
    truth = flat_log["true_state"]
    x = replay(flat_log, LinearKF(builtin_robot))
    v_err = np.linalg.norm(x[:, 9:12] - truth[:, 9:12], axis=1)
    v_rmse = float(np.sqrt(np.mean(v_err**2)))
    v_zero = float(np.sqrt(np.mean(np.sum(truth[:, 9:12] ** 2, axis=1))))  # "it stands still"
    # Measured 0.026 m/s (seed 0, default noise) against 0.15 m/s for a zero guess.
    assert v_rmse < 0.06
    assert v_rmse < 0.4 * v_zero
    # Without the foot-height rows r_z drifts with each touchdown: measured 0.013 m.
    assert float(_rmse(x[:, 5] - truth[:, 5])) < 0.03
    assert np.all(np.isfinite(x))

    # Cheetah's z_foot = 0 rows hold the height on flat ground (measured 0.002 m).
    x_fh = replay(flat_log, LinearKF(builtin_robot, LinearKFConfig(foot_height_measurement=True)))
    assert float(_rmse(x_fh[:, 5] - truth[:, 5])) < 0.005

    # Angles and rates come straight from the IMU.
    np.testing.assert_allclose(x[:, 0:2], flat_log["imu_euler"][:, 0:2])
    assert float(np.max(np.abs(x[:, 6:9] - truth[:, 6:9]))) < 0.1


def test_replay_is_deterministic_and_yaw_is_unwrapped(builtin_robot, flat_log):
    kf = LinearKF(builtin_robot)
    a = replay(flat_log, kf)
    b = replay(flat_log, kf)
    np.testing.assert_array_equal(a, b)

    kf.reset(flat_log["true_state"][0])
    base = flat_log.reading(0)
    yaws = [3.10, -3.10, -3.00, 3.05]  # AHRS yaw wraps at ±π
    out = []
    for k, yaw in enumerate(yaws):
        imu = dataclasses.replace(base.imu, euler=np.array([0.0, 0.0, yaw]))
        r = dataclasses.replace(base, time=k * DT, imu=imu)
        out.append(kf.step(r, np.zeros(12), np.ones(4))[2])
    np.testing.assert_allclose(out, [3.10, 2 * np.pi - 3.10, 2 * np.pi - 3.00, 3.05], atol=1e-12)


# -- bad input ----------------------------------------------------------------------------------
@pytest.mark.parametrize("field", ["gyro_b", "accel_b"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e6])
def test_bad_imu_readings_are_rejected_and_counted(builtin_robot, flat_log, field, bad):
    kf = LinearKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    n_bad = 0
    for k in range(200):
        r = flat_log.reading(k)
        if 50 <= k < 60:
            value = np.array(getattr(r.imu, field), dtype=float)
            value[1] = bad
            r = dataclasses.replace(r, imu=dataclasses.replace(r.imu, **{field: value}))
            n_bad += 1
        x = kf.step(r, flat_log["forces_w"][k], flat_log["contact"][k])
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(kf.cov))
    reason = "gyro" if field == "gyro_b" else "accel"
    assert kf.rejections[reason] == n_bad
    assert kf.rejected_total == n_bad
    # The estimate recovers: it stays close to the truth.
    assert np.max(np.abs(x[9:12] - flat_log["true_state"][199, 9:12])) < 0.2


def test_bad_orientation_and_encoders_are_rejected(builtin_robot, flat_log):
    kf = LinearKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(60):
        r = flat_log.reading(k)
        if k == 20:
            r = dataclasses.replace(r, imu=dataclasses.replace(r.imu, euler=np.full(3, np.nan)))
        if k == 30:
            q = np.array(r.q)
            q[4] = np.inf
            r = dataclasses.replace(r, q=q)
        if k == 40:
            dq = np.array(r.dq)
            dq[0] = np.nan
            r = dataclasses.replace(r, dq=dq)
        x = kf.step(r, np.full(12, np.nan), flat_log["contact"][k])  # forces are unused
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(kf.P))
    assert kf.rejections["orientation"] == 1
    assert kf.rejections["joints"] == 2
    assert kf.rejected_total == 3


def test_wrong_shapes_raise(builtin_robot, flat_log):
    kf = LinearKF(builtin_robot)
    r = flat_log.reading(0)
    with pytest.raises(ValueError, match="forces_w"):
        kf.step(r, np.zeros(11), np.ones(4))
    with pytest.raises(ValueError, match="contact"):
        kf.step(r, np.zeros(12), np.ones(3))
    with pytest.raises(ValueError, match="q and dq"):
        kf.step(dataclasses.replace(r, q=np.zeros(11)), np.zeros(12), np.ones(4))
    with pytest.raises(ValueError, match="gyro_b"):
        bad_imu = dataclasses.replace(r.imu, gyro_b=np.zeros(2))
        kf.step(dataclasses.replace(r, imu=bad_imu), np.zeros(12), np.ones(4))
    with pytest.raises(ValueError, match="SensorReading"):
        kf.step(r.imu, np.zeros(12), np.ones(4))
    with pytest.raises(ValueError, match="x0"):
        kf.reset(np.zeros(11))
    with pytest.raises(ValueError, match="touchdown_ramp"):
        LinearKFConfig(touchdown_ramp=-1.0)
    with pytest.raises(ValueError, match="swing_q_scale"):
        LinearKFConfig(swing_q_scale=0.5)


# -- noise files ----------------------------------------------------------------------------------
def test_shipped_noise_file_is_the_documented_default():
    shipped = load_noise(
        default_noise_path("linear_kf"), "linear_kf", LINEAR_KF_STATE_NAMES, LINEAR_KF_MEAS_NAMES
    )
    ref = default_linear_kf_noise()
    np.testing.assert_allclose(shipped.Q, ref.Q)
    np.testing.assert_allclose(shipped.R, ref.R)
    assert len(shipped.state_names) == 18 and len(shipped.meas_names) == 28


def test_noise_for_another_filter_or_size_is_refused(builtin_robot, tmp_path):
    other = default_noise_path("optistate_kf")
    with pytest.raises(ValueError, match="optistate_kf"):
        LinearKF(builtin_robot, LinearKFConfig(noise=str(other)))

    small = NoiseModel("linear_kf", STATE_NAMES, LINEAR_KF_MEAS_NAMES, np.eye(12), np.eye(28))
    path = small.save(tmp_path / "small.json")
    with pytest.raises(ValueError, match="state layout"):
        LinearKF(builtin_robot, LinearKFConfig(noise=str(path)))
    with pytest.raises(ValueError, match="state layout"):
        LinearKF(builtin_robot, noise=small)

    doc = json.loads(default_noise_path("linear_kf").read_text())
    doc["R"] = np.eye(24).tolist()  # names say 28 rows, the matrix has 24
    (tmp_path / "r24.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"\(28, 28\)"):
        LinearKF(builtin_robot, LinearKFConfig(noise=str(tmp_path / "r24.json")))
