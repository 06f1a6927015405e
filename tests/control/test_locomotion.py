"""The locomotion controller in the loop: it trots, it respects limits, bad input is handled."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.control.locomotion import ControllerConfig, LocomotionController, swing_lift
from optistate_env.sim import TERRAINS, World
from optistate_env.study.trial import run_trial


def run_walk(robot, terrain, seconds, command="random", seed=0):
    """A truth-fed trot on the one loop (the env's step)."""
    return run_trial("optistate_kf", terrain, seed, seconds, command=command, feedback="truth",
                     robot=robot)  # fmt: skip


def test_trots_following_a_command_on_flat(builtin_robot):
    r = run_walk(builtin_robot, "flat", seconds=5.0, command=(0.5, 0.0, 0.2), seed=0)
    assert not r["fell"]
    v = r["vel_rmse"]
    assert v[0] < 0.15 and v[1] < 0.1 and v[2] < 0.15
    assert r["distance"] > 1.5  # 4.5 s at up to 0.5 m/s, ramped
    assert r["mpc_solves"] >= 5.0 / 0.02 - 1 and r["mpc_fallbacks"] == 0


def test_second_robot_trots(second_robot):
    r = run_walk(second_robot, "flat", seconds=4.0, command="straight", seed=0)
    assert not r["fell"] and r["vel_rmse"][0] < 0.15


def test_stance_torques_are_jacobian_transpose_of_forces(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    ctl = LocomotionController(builtin_robot)
    x = w.true_state()
    q, dq = w.joint_state()
    mc = ctl.act(0.0, x, q, dq, np.zeros(3))
    J = builtin_robot.kinematics.jacobians(q)
    f = ctl.last_forces.reshape(4, 3)
    for i in np.flatnonzero(ctl.last_contact):
        np.testing.assert_allclose(mc.tau_ff[3 * i : 3 * i + 3], J[i].T @ -f[i], atol=1e-9)
        assert mc.kp[3 * i] == 0.0
    assert f[ctl.last_contact > 0, 2].sum() == pytest.approx(builtin_robot.mass * 9.81, rel=0.15)
    assert np.all(np.abs(mc.tau_ff) <= builtin_robot.torque_limit + 1e-12)


def test_non_finite_inputs(builtin_robot):
    w = World(robot=builtin_robot, seed=0)
    ctl = LocomotionController(builtin_robot)
    x = w.true_state()
    q, dq = w.joint_state()
    bad = x.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match="finite state"):
        ctl.act(0.0, bad, q, dq, np.zeros(3))
    with pytest.raises(ValueError, match=r"state \(12,\)"):
        ctl.act(0.0, x[:11], q, dq, np.zeros(3))
    ctl.act(0.0, x, q, dq, np.zeros(3))
    mc = ctl.act(0.005, bad, q, dq, np.array([np.inf, 0, 0]), strict=False)
    assert ctl.input_fallbacks == 1
    for a in (mc.q_des, mc.dq_des, mc.kp, mc.kd, mc.tau_ff):
        assert np.all(np.isfinite(a))


def test_swing_lift_leaves_and_lands_at_rest():
    h, T = 0.07, 0.18
    assert swing_lift(0.0, h, T) == (0.0, 0.0) and swing_lift(1.0, h, T) == (0.0, 0.0)
    z, dz = swing_lift(0.5, h, T)
    assert z == pytest.approx(h) and dz == pytest.approx(0.0)
    # The velocity is the time derivative of the height (s = t / T).
    s, ds = 0.3, 1e-6
    fd = (swing_lift(s + ds, h, T)[0] - swing_lift(s - ds, h, T)[0]) / (2 * ds * T)
    assert swing_lift(s, h, T)[1] == pytest.approx(fd, rel=1e-6)


def test_bad_controller_config():
    with pytest.raises(ValueError, match="swing_height"):
        ControllerConfig(swing_height=-1.0)
    with pytest.raises(ValueError, match="mpc_every"):
        ControllerConfig(mpc_every=0)


@pytest.mark.slow
@pytest.mark.parametrize("terrain", TERRAINS)
@pytest.mark.parametrize("robot_name", ["builtin", "anymal_like"])
def test_trots_30_s_random_commands(terrain, robot_name, builtin_robot, second_robot):
    robot = builtin_robot if robot_name == "builtin" else second_robot
    r = run_walk(robot, terrain, seconds=30.0, seed=0)
    assert not r["fell"], r
    assert max(r["vel_rmse"]) < 0.25


@pytest.mark.slow
@pytest.mark.parametrize("terrain", ["slippery", "incline"])
def test_straight_runs_30_s(terrain, builtin_robot, second_robot):
    for robot in (builtin_robot, second_robot):
        r = run_walk(robot, terrain, seconds=30.0, command="straight", seed=0)
        assert not r["fell"], r


@pytest.mark.slow
def test_rough_robust_across_seeds(builtin_robot):
    falls = [run_walk(builtin_robot, "rough", seconds=30.0, seed=s)["fell"] for s in (1, 2, 3)]
    assert not any(falls)
