"""The compiled leg kernels of the controller against a plain numpy rendering of the same
equations (the controller's earlier Python implementation), on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.control.locomotion import (
    LocomotionController,
    _leg_kernel,
    _tick_kernel,
    swing_lift,
    swing_target_kernel,
)
from optistate_env.rotations import matrix_from_euler, rot_z


def _swing_target_ref(ctrl, i, s, x, v_cmd, ground_z, liftoff_w):
    c, g = ctrl.config, ctrl.gait
    Ts, Tsw = g.stance_time, g.swing_time
    r, v = x[3:6], x[9:12]
    yaw_rate = v_cmd[2]
    v_des_w = rot_z(x[2]) @ np.array([v_cmd[0], v_cmd[1], 0.0])
    t_left = (1.0 - s) * Tsw
    R_td = rot_z(yaw_rate * t_left) @ rot_z(x[2])
    p_nom = np.array([ctrl.p_stand_b[i, 0], ctrl.p_stand_b[i, 1], 0.0])
    hip_td = r + v_des_w * t_left + R_td @ p_nom
    offset = (
        v[:2] * Ts / 2
        + c.raibert_gain * (v[:2] - v_des_w[:2])
        + 0.5 * ctrl.height / 9.81 * np.cross(v, np.array([0, 0, yaw_rate]))[:2]
    )
    offset = np.clip(offset, -c.foothold_max, c.foothold_max)
    ground = ground_z if ground_z is not None else liftoff_w[i, 2]
    target = np.array([hip_td[0] + offset[0], hip_td[1] + offset[1], ground])
    start = liftoff_w[i]
    b, db = 3 * s * s - 2 * s**3, (6 * s - 6 * s * s) / Tsw
    p, dp = start + (target - start) * b, (target - start) * db
    lift, dlift = swing_lift(s, c.swing_height, Tsw)
    p[2] += lift
    dp[2] += dlift
    return p, dp


def _legs_ref(ctrl, x, q, p_b, J, contact, s_prog, f, v_cmd, ground_z, liftoff_w):
    c = ctrl.config
    R = matrix_from_euler(x[:3])
    r, w, v = x[3:6], x[6:9], x[9:12]
    q_des, dq_des = q.copy(), np.zeros(12)
    kp, kd, tau = np.zeros(12), np.full(12, c.kd_stance), np.zeros(12)
    for i in range(4):
        sl = slice(3 * i, 3 * i + 3)
        if contact[i] > 0.5:
            tau[sl] = J[i].T @ (-(R.T @ f[i]))
            continue
        p_des_w, v_des_w = _swing_target_ref(ctrl, i, s_prog[i], x, v_cmd, ground_z, liftoff_w)
        rel = p_des_w - r
        Jinv = np.linalg.solve(J[i].T @ J[i] + 1e-4 * np.eye(3), J[i].T)
        q_des[sl] = q[sl] + Jinv @ (R.T @ rel - p_b[i])
        dq_des[sl] = Jinv @ (R.T @ (v_des_w - v - np.cross(w, rel)))
        kp[sl], kd[sl] = c.kp_swing, c.kd_swing
    lim = ctrl.torque_limit
    q_des = np.clip(q_des, ctrl.robot.joint_range[:, 0], ctrl.robot.joint_range[:, 1])
    return q_des, dq_des, kp, kd, np.clip(tau, -lim, lim)


@pytest.fixture(scope="module")
def ctrl(builtin_robot):
    return LocomotionController(builtin_robot)


def _random_inputs(ctrl, rng):
    x = np.concatenate(
        [rng.normal(0, 0.2, 2), rng.uniform(-3, 3, 1), rng.normal(0, 1, 3), rng.normal(0, 1, 6)]
    )
    q = ctrl.robot.stand_pose + rng.normal(0, 0.3, 12)
    p_b, _, J = ctrl.kin.foot_state(q, rng.normal(0, 1, 12))
    contact = rng.integers(0, 2, 4).astype(float)
    s_prog = np.where(contact > 0.5, 0.0, rng.uniform(0, 1, 4))
    f = rng.normal(0, 60, (4, 3))
    v_cmd = rng.normal(0, 0.5, 3)
    liftoff_w = rng.normal(0, 0.3, (4, 3))
    return x, q, p_b, J, contact, s_prog, f, v_cmd, liftoff_w


@pytest.mark.parametrize("ground_z", [None, 0.05])
def test_leg_kernel_matches_numpy(ctrl, ground_z):
    rng = np.random.default_rng(3)
    for _ in range(200):
        x, q, p_b, J, contact, s_prog, f, v_cmd, liftoff_w = _random_inputs(ctrl, rng)
        state = np.array([*v_cmd, np.nan if ground_z is None else ground_z])
        out = [np.full(12, np.nan) for _ in range(5)]
        _leg_kernel(
            x, matrix_from_euler(x[:3]), q, p_b, J, contact, s_prog, f, state, liftoff_w,
            ctrl.p_stand_b, ctrl._prm, ctrl._q_lo, ctrl._q_hi, ctrl.torque_limit, *out,
        )  # fmt: skip
        ref = _legs_ref(ctrl, x, q, p_b, J, contact, s_prog, f, v_cmd, ground_z, liftoff_w)
        for a, b in zip(out, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
        i = int(rng.integers(4))
        p, dp = np.empty(3), np.empty(3)
        swing_target_kernel(i, 0.3, x, state, liftoff_w, ctrl.p_stand_b, ctrl._prm, p, dp)
        p_ref, dp_ref = _swing_target_ref(ctrl, i, 0.3, x, v_cmd, ground_z, liftoff_w)
        np.testing.assert_allclose(p, p_ref, atol=1e-12)
        np.testing.assert_allclose(dp, dp_ref, atol=1e-12)


def test_tick_kernel_bookkeeping(ctrl):
    rng = np.random.default_rng(4)
    x, _, p_b, _, _, _, _, _, _ = _random_inputs(ctrl, rng)
    R, feet_w = np.empty((3, 3)), np.empty((4, 3))
    state = np.array([0.0, 0.0, 0.0, np.nan])
    liftoff, prev = np.zeros((4, 3)), np.ones(4)
    contact = np.array([1.0, 0.0, 0.0, 1.0])
    command, ramp = np.array([1.0, -1.0, 0.001]), np.array([0.01, 0.01, 0.02])
    _tick_kernel(x, p_b, contact, command, ramp, state, liftoff, prev, R, feet_w)
    np.testing.assert_allclose(R, matrix_from_euler(x[:3]), atol=1e-15)
    np.testing.assert_allclose(feet_w, x[3:6] + p_b @ R.T, atol=1e-15)
    np.testing.assert_allclose(state[:3], [0.01, -0.01, 0.001])  # ramp-limited, then reached
    assert state[3] == pytest.approx(np.mean(feet_w[[0, 3], 2]))  # first stance: no filter
    np.testing.assert_array_equal(liftoff[[1, 2]], feet_w[[1, 2]])  # just lifted
    np.testing.assert_array_equal(liftoff[[0, 3]], 0.0)
    np.testing.assert_array_equal(prev, contact)
    first = state[3]
    _tick_kernel(x + 0.0, p_b, np.ones(4), command, ramp, state, liftoff, prev, R, feet_w)
    assert state[3] == pytest.approx(0.9 * first + 0.1 * np.mean(feet_w[:, 2]))
