"""The compiled leg kernels of the controller against a plain numpy rendering of the same
equations (the controller's earlier Python implementation), on random inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from optistate_env.control.locomotion import (
    ControllerConfig,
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
    tx, ty = hip_td[0] + offset[0], hip_td[1] + offset[1]
    if ground_z is None:
        ground = liftoff_w[i, 2]
    else:  # the ground plane (z at the centroid (mx, my), slope gx, gy)
        z, gx, gy, mx, my = ground_z
        ground = z + gx * (tx - mx) + gy * (ty - my)
    target = np.array([tx, ty, ground])
    start = liftoff_w[i]
    span = 1.0 - c.swing_settle  # the horizontal blend ends early, the vertical at touch-down
    u = min(s / span, 1.0)
    b = np.array([3 * u * u - 2 * u**3] * 2 + [3 * s * s - 2 * s**3])
    db = np.array([(6 * u - 6 * u * u) / (Tsw * span)] * 2 + [(6 * s - 6 * s * s) / Tsw])
    p, dp = start + (target - start) * b, (target - start) * db
    lift, dlift = swing_lift(s, c.swing_height, Tsw)
    p[2] += lift
    dp[2] += dlift
    return p, dp


def _still_foot_rates_ref(x, R, p_b_i, J_i, v_cmd, slope):
    """The joint rates of a foot still in the world while the trunk moves as commanded (along
    the ground plane's slope)."""
    v = rot_z(x[2]) @ np.array([v_cmd[0], v_cmd[1], 0.0])
    v[2] = slope[0] * v[0] + slope[1] * v[1]
    pdot_b = R.T @ -(v + np.cross([0.0, 0.0, v_cmd[2]], R @ p_b_i))
    return np.linalg.solve(J_i.T @ J_i + 1e-4 * np.eye(3), J_i.T @ pdot_b)


def _legs_ref(ctrl, x, q, p_b, J, contact, s_prog, f, v_cmd, ground_z, liftoff_w):
    c = ctrl.config
    R = matrix_from_euler(x[:3])
    r, w, v = x[3:6], x[6:9], x[9:12]
    q_des, dq_des = q.copy(), np.zeros(12)
    kp, kd, tau = np.zeros(12), np.full(12, c.kd_stance), np.zeros(12)
    slope = (0.0, 0.0) if ground_z is None else ground_z[1:3]
    for i in range(4):
        sl = slice(3 * i, 3 * i + 3)
        if contact[i] > 0.5:
            tau[sl] = J[i].T @ (-(R.T @ f[i]))
            if c.stance_compensation:
                dq_des[sl] = _still_foot_rates_ref(x, R, p_b[i], J[i], v_cmd, slope)
                tau[sl] += ctrl.robot.joint_damping[sl] * dq_des[sl]
                tau[sl] += ctrl.robot.joint_friction[sl] * np.tanh(dq_des[sl] / 0.1)
            continue
        p_des_w, v_des_w = _swing_target_ref(ctrl, i, s_prog[i], x, v_cmd, ground_z, liftoff_w)
        rel = p_des_w - r
        Jinv = np.linalg.solve(J[i].T @ J[i] + 1e-4 * np.eye(3), J[i].T)
        q_des[sl] = q[sl] + Jinv @ (R.T @ rel - p_b[i])
        dq_des[sl] = Jinv @ (R.T @ (v_des_w - v - np.cross(w, rel)))
        landing = s_prog[i] > 1.0 - c.swing_land_phase  # the foot brought to rest
        kp[sl], kd[sl] = c.kp_swing, c.kd_swing * (c.swing_land_damping if landing else 1.0)
    lim = ctrl.torque_limit
    q_des = np.clip(q_des, ctrl.robot.joint_range[:, 0], ctrl.robot.joint_range[:, 1])
    return q_des, dq_des, kp, kd, np.clip(tau, -lim, lim)


@pytest.fixture(scope="module")
def ctrl(builtin_robot):
    # the settle and no landing damping (the swing before issue 19), so that the reference
    # checks that branch too
    return LocomotionController(
        builtin_robot,
        replace(
            ControllerConfig(), stance_compensation=True, swing_settle=0.2, swing_land_damping=1.0
        ),
    )


@pytest.fixture(scope="module")
def ctrl_uncompensated(builtin_robot):
    return LocomotionController(
        # the defaults: the landing damping on (3), no settle
        builtin_robot,
        replace(ControllerConfig(), stance_compensation=False),
    )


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


@pytest.mark.parametrize("compensated", [True, False])
@pytest.mark.parametrize(
    "ground_z", [None, (0.05, 0.0, 0.0, 0.0, 0.0), (0.05, 0.17, -0.05, 0.3, -0.1)]
)
def test_leg_kernel_matches_numpy(ctrl, ctrl_uncompensated, ground_z, compensated):
    ctrl = ctrl if compensated else ctrl_uncompensated
    assert ctrl.config.stance_compensation is compensated
    rng = np.random.default_rng(3)
    for _ in range(200):
        x, q, p_b, J, contact, s_prog, f, v_cmd, liftoff_w = _random_inputs(ctrl, rng)
        plane = (np.nan, 0.0, 0.0, 0.0, 0.0) if ground_z is None else ground_z
        state = np.array([*v_cmd, *plane])
        out = [np.full(12, np.nan) for _ in range(5)]
        _leg_kernel(
            x, matrix_from_euler(x[:3]), q, p_b, J, contact, s_prog, f, state, liftoff_w,
            ctrl.p_stand_b, ctrl._prm, ctrl._q_lo, ctrl._q_hi, ctrl.torque_limit,
            ctrl._damping, ctrl._friction, *out,
        )  # fmt: skip
        ref = _legs_ref(ctrl, x, q, p_b, J, contact, s_prog, f, v_cmd, ground_z, liftoff_w)
        for a, b in zip(out, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
        i = int(rng.integers(4))
        p, dp = np.empty(3), np.empty(3)
        for s in (0.3, 0.85):  # moving, and settled over the foothold
            swing_target_kernel(i, s, x, state, liftoff_w, ctrl.p_stand_b, ctrl._prm, p, dp)
            p_ref, dp_ref = _swing_target_ref(ctrl, i, s, x, v_cmd, ground_z, liftoff_w)
            np.testing.assert_allclose(p, p_ref, atol=1e-12)
            np.testing.assert_allclose(dp, dp_ref, atol=1e-12)


@pytest.mark.parametrize("settle", [0.0, 0.2, 0.35])
def test_the_swing_foot_lands_still_in_the_world(builtin_robot, settle):
    """For a trunk moving at 0.6 m/s and turning: the swing foot's planned world velocity is
    zero at touch-down, so the leg kernel's body-frame target velocity there is
    ``−w_R_bᵀ (v + ω × r)``; with a settle the foot is over its foothold, still, that part of
    the swing early (trunk moving as commanded), and without one it still moves there."""
    ctrl = LocomotionController(builtin_robot, replace(ControllerConfig(), swing_settle=settle))
    x = np.zeros(12)
    x[:3] = [0.02, -0.03, 0.4]
    x[3:6] = [0.3, -0.1, 0.28]
    x[6:9] = [0.1, -0.2, 0.5]
    x[9:12] = [0.6, 0.1, 0.0]
    # the command (body frame) is the trunk's velocity: the foothold stays put in the world
    cmd_b = rot_z(x[2]).T @ x[9:12]
    state = np.array([cmd_b[0], cmd_b[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    liftoff_w = x[3:6] + ctrl.p_stand_b @ matrix_from_euler(x[:3]).T - [0.1, 0.0, 0.0]
    liftoff_w[:, 2] = 0.0
    p, dp = np.empty(3), np.empty(3)
    for i in range(4):
        swing_target_kernel(i, 1.0, x, state, liftoff_w, ctrl.p_stand_b, ctrl._prm, p, dp)
        np.testing.assert_allclose(dp, 0.0, atol=1e-12)
        foothold = p.copy()
        s_early = 1.0 - 0.9 * settle if settle else 0.95
        x_early = x.copy()  # the trunk that much earlier
        x_early[3:6] -= x[9:12] * (1.0 - s_early) * ctrl.gait.swing_time
        prm = ctrl._prm
        swing_target_kernel(i, s_early, x_early, state, liftoff_w, ctrl.p_stand_b, prm, p, dp)
        if settle:
            np.testing.assert_allclose(dp[:2], 0.0, atol=1e-12)
            np.testing.assert_allclose(p[:2], foothold[:2], atol=1e-12)
        else:
            assert np.hypot(dp[0], dp[1]) > 0.05
    # the leg kernel turns the world-still touch-down into −(v + ω × r) relative to the trunk
    R = matrix_from_euler(x[:3])
    q = builtin_robot.stand_pose.copy()
    p_b, _, J = ctrl.kin.foot_state(q, np.zeros(12))
    contact, s_prog = np.zeros(4), np.ones(4)
    out = [np.full(12, np.nan) for _ in range(5)]
    _leg_kernel(
        x, R, q, p_b, J, contact, s_prog, np.zeros((4, 3)), state, liftoff_w, ctrl.p_stand_b,
        ctrl._prm, ctrl._q_lo, ctrl._q_hi, ctrl.torque_limit, ctrl._damping, ctrl._friction,
        *out,
    )  # fmt: skip
    for i in range(4):
        swing_target_kernel(i, 1.0, x, state, liftoff_w, ctrl.p_stand_b, ctrl._prm, p, dp)
        rel = p - x[3:6]
        want_b = R.T @ -(x[9:12] + np.cross(x[6:9], rel))
        Ji = J[i]
        got_b = Ji @ out[1][3 * i : 3 * i + 3]
        # the damped least-squares inverse: J (JᵀJ + 10⁻⁴ I)⁻¹ Jᵀ ≈ I at the stand pose
        np.testing.assert_allclose(got_b, want_b, atol=2e-3)


def test_stance_feet_are_damped_towards_standing_still_under_the_command(ctrl):
    """The stance legs' damping target: the joint rates that keep each foot still in the world
    while the trunk moves as commanded (turning, on a slope), and the joints' own losses at
    those rates fed forward on top of ``Jᵀ(−w_R_bᵀ f)``."""
    x = np.zeros(12)
    x[:3] = [0.03, -0.12, 0.7]
    x[3:6] = [0.2, 0.1, 0.3]
    x[9:12] = [5.0, -3.0, 1.0]  # the fed velocity plays no part
    v_cmd, slope = np.array([0.5, 0.1, 0.4]), np.array([0.15, -0.05])
    state = np.array([*v_cmd, 0.0, *slope, 0.0, 0.0])
    R = matrix_from_euler(x[:3])
    q = ctrl.robot.stand_pose.copy()
    p_b, _, J = ctrl.kin.foot_state(q, np.zeros(12))
    out = [np.full(12, np.nan) for _ in range(5)]
    _leg_kernel(
        x, R, q, p_b, J, np.ones(4), np.zeros(4), np.zeros((4, 3)), state, np.zeros((4, 3)),
        ctrl.p_stand_b, ctrl._prm, ctrl._q_lo, ctrl._q_hi, ctrl.torque_limit, ctrl._damping,
        ctrl._friction, *out,
    )  # fmt: skip
    v_w = rot_z(x[2]) @ np.array([v_cmd[0], v_cmd[1], 0.0])
    v_w[2] = slope @ v_w[:2]  # along the ground plane
    dq_n = out[1]
    for i in range(4):
        sl = slice(3 * i, 3 * i + 3)
        foot_w = v_w + R @ (J[i] @ dq_n[sl]) + np.cross([0.0, 0.0, v_cmd[2]], R @ p_b[i])
        np.testing.assert_allclose(foot_w, 0.0, atol=2e-3)  # damped least squares
    loss = ctrl.robot.joint_damping * dq_n + ctrl.robot.joint_friction * np.tanh(dq_n / 0.1)
    np.testing.assert_allclose(out[4], loss, atol=1e-12)  # no force planned
    assert np.abs(loss).max() > 0.1  # the built-in robot's losses matter
    np.testing.assert_array_equal(out[3], ctrl.config.kd_stance)


def test_the_velocity_integral_removes_a_steady_error_within_its_bound(builtin_robot):
    """A fed velocity 0.1 m/s over the command (heading frame, yawed trunk): the MPC's reference
    falls by ``k ∫ e dt`` per re-plan, never by more than the bound, and not while the command
    ramps; with no gain the reference is the command."""
    ctl = LocomotionController(builtin_robot)
    c = ctl.config
    x = np.zeros(12)
    x[2] = 0.8
    x[9:11] = rot_z(x[2])[:2, :2] @ np.array([0.4, -0.05])  # 0.1 over, 0.05 to the right
    ctl._cmd_state[:2] = ctl._last_cmd[:2] = [0.3, 0.0]
    dt = c.mpc_every * c.control_dt
    assert ctl._reference_velocity(x) == pytest.approx(
        (0.3 - c.velocity_integral * 0.1 * dt, 0.0 + c.velocity_integral * 0.05 * dt)
    )
    for _ in range(2000):
        vx, vy = ctl._reference_velocity(x)
    assert (vx, vy) == pytest.approx((0.3 - c.velocity_integral_max, c.velocity_integral_max))
    ctl._last_cmd[:2] = [0.8, 0.0]  # the command stepped: the ramp is following it
    assert ctl._reference_velocity(x) == pytest.approx((vx, vy))
    ctl.reset()
    assert np.all(ctl._velocity_integral == 0.0)
    off = LocomotionController(builtin_robot, replace(c, velocity_integral=0.0))
    off._cmd_state[:2] = off._last_cmd[:2] = [0.3, 0.0]
    assert off._reference_velocity(x) == (0.3, 0.0)


def test_tick_kernel_bookkeeping(ctrl):
    rng = np.random.default_rng(4)
    x, _, p_b, _, _, _, _, _, _ = _random_inputs(ctrl, rng)
    R, feet_w = np.empty((3, 3)), np.empty((4, 3))
    state = np.array([0.0, 0.0, 0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    liftoff, prev = np.zeros((4, 3)), np.ones(4)
    contact = np.array([1.0, 0.0, 0.0, 1.0])
    command, ramp = np.array([1.0, -1.0, 0.001]), np.array([0.01, 0.01, 0.02])
    footholds, slope = np.full((4, 3), np.nan), np.array([1.0, np.tan(np.radians(25))])
    args = (R, feet_w, footholds, slope)
    _tick_kernel(x, p_b, contact, command, ramp, state, liftoff, prev, *args)
    np.testing.assert_allclose(R, matrix_from_euler(x[:3]), atol=1e-15)
    np.testing.assert_allclose(feet_w, x[3:6] + p_b @ R.T, atol=1e-15)
    np.testing.assert_allclose(state[:3], [0.01, -0.01, 0.001])  # ramp-limited, then reached
    assert state[3] == pytest.approx(np.mean(feet_w[[0, 3], 2]))  # first stance: no filter
    np.testing.assert_array_equal(liftoff[[1, 2]], feet_w[[1, 2]])  # just lifted
    np.testing.assert_array_equal(liftoff[[0, 3]], 0.0)
    np.testing.assert_array_equal(prev, contact)
    first = state[3]
    assert np.isnan(footholds[[1, 2]]).all() and state[4] == state[5] == 0.0  # 2 footholds
    np.testing.assert_array_equal(footholds[[0, 3]], feet_w[[0, 3]])
    np.testing.assert_allclose(state[6:8], np.mean(feet_w[[0, 3], :2], axis=0))
    _tick_kernel(x + 0.0, p_b, np.ones(4), command, ramp, state, liftoff, prev, *args)
    assert state[3] == pytest.approx(0.9 * first + 0.1 * np.mean(feet_w[:, 2]))


@pytest.mark.parametrize(("slope_deg", "clamp_deg"), [(8.0, 25.0), (-14.0, 25.0), (35.0, 20.0)])
def test_tick_kernel_fits_the_ground_plane_through_the_footholds(ctrl, slope_deg, clamp_deg):
    """Feet standing on a plane rising along a direction 30° from x: the low-pass slope
    converges to the plane's gradient (clamped to the limit), and stays 0 when not followed."""
    g = np.tan(np.radians(slope_deg)) * np.array([np.cos(0.52), np.sin(0.52)])
    x = np.zeros(12)
    x[3:6] = [0.4, -0.2, 0.3]
    p_b = ctrl.p_stand_b.copy()
    feet = x[3:6] + p_b
    p_b[:, 2] += feet[:, :2] @ g  # each foot on the plane z = feet_z + g · (x, y)
    for follow, want in ((1.0, g), (0.0, np.zeros(2))):
        state = np.array([0.0, 0.0, 0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
        footholds = np.full((4, 3), np.nan)
        slope = np.array([follow, np.tan(np.radians(clamp_deg))])
        bufs = (np.zeros((4, 3)), np.ones(4), np.empty((3, 3)), np.empty((4, 3)))
        for k in range(400):
            contact = np.array([1.0, 0.0, 0.0, 1.0]) if k % 2 else np.array([0.0, 1.0, 1.0, 0.0])
            _tick_kernel(x, p_b, contact, np.zeros(3), np.ones(3), state, bufs[0], bufs[1],
                         bufs[2], bufs[3], footholds, slope)  # fmt: skip
        got = state[4:6]
        if abs(slope_deg) > clamp_deg and follow:
            want = g / np.linalg.norm(g) * np.tan(np.radians(clamp_deg))
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_the_trunk_reference_follows_the_ground_slope(ctrl):
    """On ground rising 10° along the heading, the MPC's reference pitches the nose up (θy < 0
    in ZYX Euler) by 10° and keeps the trunk its standing height above the plane under it; a
    lateral slope rolls it; level ground keeps it level."""
    for gx, gy, pitch, roll in ((np.tan(np.radians(10)), 0.0, -10.0, 0.0),
                                (0.0, np.tan(np.radians(6)), 0.0, 6.0),
                                (0.0, 0.0, 0.0, 0.0)):  # fmt: skip
        ctrl.reset()
        ctrl._cmd_state[:] = [0.0, 0.0, 0.0, 0.05, gx, gy, -0.1, 0.0]
        x = np.zeros(12)
        x[3:6] = [0.3, 0.2, 0.4]
        ctrl._replan(0.0, x, np.eye(3), ctrl.p_stand_b)
        ref = ctrl.last_reference
        np.testing.assert_allclose(np.degrees(ref[:, 1]), pitch, atol=1e-9)
        np.testing.assert_allclose(np.degrees(ref[:, 0]), roll, atol=1e-9)
        ground = 0.05 + gx * (0.3 + 0.1) + gy * 0.2
        np.testing.assert_allclose(ref[:, 5], ground + ctrl.height, atol=1e-12)
