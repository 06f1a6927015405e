"""The attitude filter against an independent NumPy rendering, the static split, and the
torque-based forces against forces put through the statics they invert."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from optistate_env.logs.attitude import AttitudeFilter, AttitudeFilterConfig, tilt_quaternion
from optistate_env.logs.forces import TorqueForces, static_split
from optistate_env.rotations import euler_from_matrix, quat_wxyz_to_xyzw


def _numpy_mahony(gyro, accel, dt, q0, kp, ki, gate, g=9.81):
    """Mahony's filter with scipy's rotations: the independent rendering of the kernel."""
    r = Rotation.from_quat(quat_wxyz_to_xyzw(q0))
    bias = np.zeros(3)
    quats, eulers = [], []
    for w_b, a_b in zip(gyro, accel, strict=True):
        omega = w_b - bias
        an = np.linalg.norm(a_b)
        if an > 0 and abs(an - g) < gate * g:
            up_b = r.inv().apply([0.0, 0.0, 1.0])
            e = np.cross(a_b / an, up_b)
            omega = omega + kp * e
            bias = bias - ki * e * dt
        r = r * Rotation.from_rotvec(omega * dt)
        x, y, z, w = r.as_quat()
        q = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
        quats.append(q)
        eulers.append(euler_from_matrix(r.as_matrix()))
    return np.array(quats), np.array(eulers)


def test_attitude_kernel_matches_numpy():
    rng = np.random.default_rng(0)
    n, dt = 600, 0.005
    gyro = 0.4 * rng.standard_normal((n, 3))
    accel = np.array([0.3, -0.2, 9.81]) + 0.8 * rng.standard_normal((n, 3))
    accel[100:110] *= 2.0  # an impact: outside the gate, the gyro alone
    q0 = tilt_quaternion(np.array([0.5, 0.3, 9.7]))
    cfg = AttitudeFilterConfig(kp=2.0, ki=0.05, accel_gate=0.15)
    f = AttitudeFilter(dt, q0, cfg)
    q1, e1 = f.run(gyro[:250], accel[:250])  # in two chunks: the state carries over
    q2, e2 = f.run(gyro[250:], accel[250:])
    quat, euler = np.concatenate((q1, q2)), np.concatenate((e1, e2))
    ref_q, ref_e = _numpy_mahony(gyro, accel, dt, q0, cfg.kp, cfg.ki, cfg.accel_gate)
    sign = np.where(quat[:, :1] < 0, -1.0, 1.0)
    np.testing.assert_allclose(quat * sign, ref_q, atol=1e-10)
    np.testing.assert_allclose(euler, ref_e, atol=1e-10)


def test_attitude_filter_levels_a_tilted_start():
    """Standing still with the filter started 0.2 rad off in roll: the accelerometer brings it
    back; yaw, which gravity does not see, stays put."""
    dt, n = 0.005, 4000
    q0 = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])
    f = AttitudeFilter(dt, q0)
    _, euler = f.run(np.zeros((n, 3)), np.tile([0.0, 0.0, 9.81], (n, 1)))
    assert abs(euler[0, 0] - 0.2) < 0.01
    assert np.abs(euler[-1, :2]).max() < 5e-3  # from 0.2 rad, 20 s later
    assert np.abs(euler[:, 2]).max() < 1e-12


def test_tilt_quaternion_puts_gravity_on_z():
    a = np.array([1.2, -0.7, 9.6])
    q = tilt_quaternion(a)
    R = Rotation.from_quat(quat_wxyz_to_xyzw(q)).as_matrix()
    np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), [0, 0, 1], atol=1e-12)


def test_static_split_carries_the_weight():
    contact = np.array([[1, 0, 0, 1], [1, 1, 1, 1], [0, 0, 0, 0], [0.7, 0.2, 0.9, 0.6]])
    f = static_split(contact, 12.0).reshape(-1, 4, 3)
    np.testing.assert_allclose(f[:, :, :2], 0.0)
    np.testing.assert_allclose(f[:, :, 2].sum(axis=1), [117.72, 117.72, 0.0, 117.72])
    np.testing.assert_allclose(f[0, :, 2], [58.86, 0, 0, 58.86])


def test_torque_forces_invert_the_statics(robot_model):
    """τ = τ_g(q, base) − Jᵀ w_R_bᵀ f for chosen forces f: the forces come back."""
    rng = np.random.default_rng(1)
    kin = robot_model.kinematics
    tf = TorqueForces(robot_model)
    n = 5
    q = robot_model.stand_pose + 0.1 * rng.standard_normal((n, 12))
    quat = np.array([Rotation.from_euler("ZYX", e).as_quat(scalar_first=True)
                     for e in 0.2 * rng.standard_normal((n, 3))])  # fmt: skip
    contact = np.array([[1, 0, 0, 1], [0, 1, 1, 0], [1, 1, 1, 1], [1, 1, 0, 1], [0, 0, 0, 0]])
    f_w = rng.uniform(-10, 10, (n, 12)) + np.tile([0, 0, 40.0], 4)
    f_w *= np.repeat(contact, 3, axis=1)
    tau = np.empty((n, 12))
    model, data = kin.model, kin.model.createData()
    for k in range(n):
        _, _, J = kin.foot_state(q[k], np.zeros(12))
        R = Rotation.from_quat(quat_wxyz_to_xyzw(quat[k])).as_matrix()
        cfg = pin.neutral(model)
        cfg[kin._idx_q] = q[k]
        cfg[3:7] = quat_wxyz_to_xyzw(quat[k])
        g = pin.computeGeneralizedGravity(model, data, cfg)[kin._idx_v]
        for leg in range(4):
            sl = slice(3 * leg, 3 * leg + 3)
            tau[k, sl] = g[sl] - J[leg].T @ (R.T @ f_w[k, sl])
    got = tf.forces(q, tau, contact.astype(float), quat)
    np.testing.assert_allclose(got, f_w, atol=1e-8)
    assert tf.singular == 0


def test_vectorised_truth_conversions():
    """Euler angles of many quaternions as the rotations module gives them one at a time; the
    backward-difference ω of a constant-rate rotation is that rate."""
    from optistate_env.logs.importer import _euler_many, truth_omega
    from optistate_env.rotations import matrix_from_quat_wxyz

    rng = np.random.default_rng(2)
    q = rng.standard_normal((200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = np.array([euler_from_matrix(matrix_from_quat_wxyz(x)) for x in q])
    np.testing.assert_allclose(_euler_many(q), ref, atol=1e-12)
    t = np.arange(100) * 0.005
    omega_w = np.array([0.3, -0.5, 1.1])
    quats = Rotation.from_rotvec(t[:, None] * omega_w).as_quat(scalar_first=True)
    first, carry = truth_omega(t[:50], quats[:50], None)
    second, _ = truth_omega(t[50:], quats[50:], carry)  # chunks carry the previous sample
    np.testing.assert_allclose(np.concatenate((first, second)), np.tile(omega_w, (100, 1)),
                               atol=1e-9)  # fmt: skip


def test_the_conditioning_test_equals_numpys():
    """The torque forces' singular-leg test (a bound, then the SVD where it does not settle it)
    decides as ``np.linalg.cond(J) > 1e6`` does, on conditions spanning 1e3 to 1e9 and zeros."""
    from optistate_env.logs.forces import _ill_conditioned

    rng = np.random.default_rng(5)
    J = rng.standard_normal((20_000, 3, 3))
    u, s, vt = np.linalg.svd(J[:10_000])
    s[:, 2] = s[:, 0] / np.logspace(3, 9, 10_000)
    J[:10_000] = u @ (s[..., None] * vt)
    J[10_000:10_010] = 0.0
    ref = np.linalg.cond(J) > 1e6
    assert 4_000 < ref.sum() < 6_000
    np.testing.assert_array_equal(_ill_conditioned(J, 1e6), ref)
    np.testing.assert_array_equal(_ill_conditioned(J.reshape(5_000, 4, 3, 3), 1e6),
                                  ref.reshape(5_000, 4))  # fmt: skip
