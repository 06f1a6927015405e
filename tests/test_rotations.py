"""Rotation conventions against scipy's independent implementation."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from optistate_env.rotations import (
    euler_from_matrix,
    euler_rate_matrix,
    matrix_from_euler,
    matrix_from_quat_wxyz,
    quat_wxyz_from_euler,
    quat_wxyz_from_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    skew,
    unwrap_angle,
    wrap_angle,
)

angles = st.tuples(
    st.floats(-np.pi + 1e-6, np.pi - 1e-6),
    st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3),
    st.floats(-np.pi + 1e-6, np.pi - 1e-6),
)


@given(angles)
def test_matrix_from_euler_matches_scipy_zyx(theta):
    expected = Rotation.from_euler("ZYX", [theta[2], theta[1], theta[0]]).as_matrix()
    np.testing.assert_allclose(matrix_from_euler(np.array(theta)), expected, atol=1e-12)


@given(angles)
def test_euler_round_trip(theta):
    theta = np.array(theta)
    np.testing.assert_allclose(euler_from_matrix(matrix_from_euler(theta)), theta, atol=1e-9)


@given(angles)
def test_quaternion_round_trip_and_scipy_order(theta):
    q = quat_wxyz_from_euler(np.array(theta))
    R = matrix_from_euler(np.array(theta))
    np.testing.assert_allclose(matrix_from_quat_wxyz(q), R, atol=1e-12)
    # scipy uses (x, y, z, w): the one conversion helper must agree with it
    np.testing.assert_allclose(Rotation.from_quat(quat_wxyz_to_xyzw(q)).as_matrix(), R, atol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_wxyz(quat_wxyz_to_xyzw(q)), q)
    q2 = quat_wxyz_from_matrix(R)
    assert abs(abs(q2 @ q) - 1.0) < 1e-12


@settings(max_examples=50)
@given(angles, st.tuples(*[st.floats(-3, 3)] * 3))
def test_euler_rate_matrix_matches_finite_difference(theta, omega):
    theta, omega = np.array(theta), np.array(omega)
    if abs(np.cos(theta[1])) < 0.1:
        return
    dt = 1e-7
    R1 = (np.eye(3) + skew(omega) * dt) @ matrix_from_euler(theta)  # ω in the world frame
    U, _, Vt = np.linalg.svd(R1)
    fd = wrap_angle(euler_from_matrix(U @ Vt) - theta) / dt  # wrapped: yaw may cross ±π
    np.testing.assert_allclose(
        euler_rate_matrix(theta) @ omega, fd, atol=2e-4 * (1 + abs(fd).max())
    )


def test_wrap_and_unwrap():
    assert wrap_angle(np.pi) == np.pi
    assert abs(wrap_angle(-np.pi) - np.pi) < 1e-12
    assert abs(wrap_angle(3 * np.pi / 2) + np.pi / 2) < 1e-12
    yaw = 0.0
    for k in range(1, 200):  # a robot spinning past ±π keeps a continuous yaw
        yaw = unwrap_angle(yaw, wrap_angle(0.1 * k))
    assert abs(yaw - 19.9) < 1e-9


def test_bad_quaternion_is_rejected():
    import pytest

    with pytest.raises(ValueError, match="quaternion"):
        matrix_from_quat_wxyz(np.zeros(4))


def test_wrap_angle_float_path_equals_array_path():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.normal(0.0, 30.0, 2000), [np.pi, -np.pi, 3 * np.pi, 0.0, 1e9]])
    scalar = np.array([wrap_angle(float(v)) for v in a])
    np.testing.assert_array_equal(scalar, wrap_angle(a))
    from optistate_env.rotations import wrap_angle_kernel  # the compiled kernels' copy

    np.testing.assert_array_equal([wrap_angle_kernel(float(v)) for v in a], scalar)
    assert np.all((scalar > -np.pi) & (scalar <= np.pi))
