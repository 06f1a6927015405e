"""The controller derived from the robot model, Froude-scaled commands and ``robot-check``."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from optistate_env.cli import main
from optistate_env.control.config import (
    ControllerConfig,
    controller_config,
    froude_command,
    robot_scale,
)
from optistate_env.control.locomotion import LocomotionController
from optistate_env.robots import load_robot
from optistate_env.sim import TERRAINS
from optistate_env.sim.commands import CommandConfig, paper_command_mode
from optistate_env.study.trial import run_trial
from tests.conftest import ASSETS

ROBOTS = ("small_5kg.xml", "short_9kg.xml", "heavy_50kg.xml")


def _load(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # short_9kg's keyframe is rejected on purpose
        return load_robot(ASSETS / name)


def test_the_builtin_robot_keeps_its_hand_tuned_controller(builtin_robot):
    s = robot_scale(builtin_robot)
    assert (s.length, s.mass, s.leg_inertia) == (1.0, 1.0, 1.0)
    assert controller_config(builtin_robot) == ControllerConfig()
    assert LocomotionController(builtin_robot).config == ControllerConfig()


@pytest.mark.parametrize("name", ROBOTS)
def test_every_setting_follows_its_scaling_rule(name, builtin_robot):
    robot = _load(name)
    s, base = robot_scale(robot), ControllerConfig()
    lam, mu, tau, inertia = s.length, s.mass, s.time, s.leg_inertia
    # the figures: reach from the leg geometry, mass from the model, against the built-in's
    _, reach0, _ = builtin_robot.kinematics.leg_geometry()
    assert lam == pytest.approx(s.reach / np.mean(reach0), rel=1e-12)
    assert mu == pytest.approx(robot.mass / builtin_robot.mass, rel=1e-12)
    c = controller_config(robot)
    assert c.gait_period == pytest.approx(0.36 * tau)
    assert c.mpc.dt == pytest.approx(base.mpc.dt * tau)
    assert c.swing_height == pytest.approx(base.swing_height * lam)
    assert c.foothold_max == pytest.approx(base.foothold_max * lam)
    assert c.raibert_gain == pytest.approx(base.raibert_gain * tau)
    assert c.velocity_integral == pytest.approx(base.velocity_integral / tau)
    assert c.velocity_integral_max == pytest.approx(base.velocity_integral_max * tau)
    # fractions of the swing and a ratio of its damping: the same for every robot
    assert (c.swing_settle, c.swing_land_phase) == (base.swing_settle, base.swing_land_phase)
    assert c.swing_land_damping == base.swing_land_damping
    assert c.stance_compensation == base.stance_compensation
    assert c.kp_swing == pytest.approx(base.kp_swing * inertia / lam)
    assert c.kd_swing == pytest.approx(base.kd_swing * max(mu * lam**1.5, inertia / tau))
    assert c.kd_stance == pytest.approx(base.kd_stance * mu * lam**1.5)
    assert c.mpc.fz_max == pytest.approx(base.mpc.fz_max * mu)
    assert c.mpc.force_weight == pytest.approx(base.mpc.force_weight / mu**2)
    w, w0 = np.array(c.mpc.state_weights), np.array(base.mpc.state_weights)
    np.testing.assert_allclose(w, w0 * np.repeat([1, 1 / lam**2, lam, 1 / lam], 3))
    # the controller a robot gets without a config is this one, with its gait period
    ctl = LocomotionController(robot)
    assert ctl.config == c and ctl.gait.gait.period == pytest.approx(c.gait_period)


def test_froude_scaled_commands(builtin_robot):
    robot = _load("heavy_50kg.xml")
    tau = robot_scale(robot).time
    assert froude_command((0.5, 0.1, 0.4), robot) == pytest.approx(
        (0.5 * tau, 0.1 * tau, 0.4 / tau)
    )
    assert froude_command((0.5, 0.1, 0.4), builtin_robot) == (0.5, 0.1, 0.4)
    c = CommandConfig().froude_scaled(tau)
    assert c.vx_range == pytest.approx((-0.3 * tau, 0.8 * tau))
    assert c.yaw_rate_max == pytest.approx(0.5 / tau) and c.hold_range[1] == pytest.approx(5 * tau)
    with pytest.raises(ValueError, match="time_scale: expected a positive number"):
        CommandConfig().froude_scaled(math.nan)


def test_bad_controller_settings_are_refused():
    with pytest.raises(ValueError, match=r"gait_period: expected None or a number in \[0.05, 5\]"):
        ControllerConfig(gait_period=0.0)
    with pytest.raises(ValueError, match=r"height: expected None or a number in \[0.02, 2\] m"):
        ControllerConfig(height=float("nan"))
    with pytest.raises(ValueError, match=r"velocity_integral: expected a number in \[0.0, 100.0\]"):
        ControllerConfig(velocity_integral=-1.0)
    with pytest.raises(ValueError, match="stance_compensation: expected a bool, got 1"):
        ControllerConfig(stance_compensation=1)
    with pytest.raises(ValueError, match=r"swing_land_damping: expected a number in \[1.0, 20.0\]"):
        ControllerConfig(swing_land_damping=0.5)  # less damping at touch-down than in the swing
    with pytest.raises(ValueError, match=r"swing_land_phase: expected a number in \[0.0, 0.6\]"):
        ControllerConfig(swing_land_phase=float("nan"))


def test_robot_check_reports_the_loader_and_trots(tmp_path, capsys):
    out = tmp_path / "rc"
    args = ["robot-check", f"robot={ASSETS / 'short_9kg.xml'}", "seconds=1", f"out={out}"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(args) == 0
    text = capsys.readouterr().out
    assert "FL: FL_hip_joint, FL_thigh_joint, FL_calf_joint; FL_foot" in text
    assert "stand pose (ik: keyframe 'home' rejected: stand height" in text
    assert "held 1.0 s" in text and "swing kp" in text
    doc = json.loads((out / "robot_check.json").read_text())["runs"][0]
    assert doc["stand_pose_source"] == "ik" and not doc["fell"]
    # the thigh and knee axes of this robot point along -y: its sign convention, visible
    assert doc["joint_axes_trunk"][1] == pytest.approx([0.0, -1.0, 0.0], abs=1e-6)
    assert main(["robot-check", "robot=/no/such.xml", "seconds=1"]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("feedback", ["truth", "kf"])
@pytest.mark.parametrize("terrain", TERRAINS)
def test_test_robots_walk_30_s_on_every_terrain(name, feedback, terrain):
    """No fall in 30 s, seeds 0-2, Froude-scaled paper commands (the measured table and the
    tracking against the built-in robot: docs/robots.md)."""
    robot = _load(name)
    cmd = CommandConfig(mode=paper_command_mode(terrain)).froude_scaled(robot_scale(robot).time)
    for seed in (0, 1, 2):
        r = run_trial("optistate_kf", terrain, seed, 30.0, command=cmd, feedback=feedback,
                      robot=robot)  # fmt: skip
        assert not r["fell"], (name, terrain, seed, r)


def test_the_kf_noise_defaults_scale_with_the_robot(builtin_robot):
    """The shipped Q, R were fitted on the built-in robot: another robot's default is scaled to
    its size (std × 1 for angles, λ for lengths, 1/√λ for rates, √λ for velocities; the AHRS
    and the gyro are sensors); a noise file given explicitly is used as it is."""
    from optistate_env.estimation.noise import default_noise_path
    from optistate_env.estimation.optistate_kf import KFConfig, OptiStateKF
    from optistate_env.robots.model import load_robot_model
    from optistate_env.robots.scale import length_ratio

    base = OptiStateKF(builtin_robot)
    assert length_ratio(builtin_robot) == 1.0 == length_ratio(load_robot_model())
    assert "scaled" not in base.noise.meta
    heavy = _load("heavy_50kg.xml")
    lam = length_ratio(heavy)
    assert lam == pytest.approx(robot_scale(heavy).length, rel=1e-12)
    kf = OptiStateKF(heavy)
    s = np.repeat([1.0, lam, lam**-0.5, lam**0.5], 3)
    np.testing.assert_allclose(kf.Q, s[:, None] * base.Q * s[None, :], rtol=1e-12)
    sz = np.array([1, 1, 1, lam, 1, 1, 1, lam**0.5, lam**0.5, lam**0.5])
    np.testing.assert_allclose(kf.R, sz[:, None] * base.R * sz[None, :], rtol=1e-12)
    assert kf.noise.meta["scaled"]["length_ratio"] == pytest.approx(lam)
    given = OptiStateKF(heavy, KFConfig(noise=str(default_noise_path("optistate_kf"))))
    np.testing.assert_array_equal(given.Q, base.Q)


def _touchdown_speeds(robot_path, land_damping: float, seconds: float = 4.0) -> np.ndarray:
    """Horizontal world speeds (m/s) of the feet over the tick they touch the ground (the
    simulator's contacts: a measurement of the test, never the controller's input), for the
    robot trotting forward at 0.4 m/s (Froude-scaled), the truth fed, no swing settle."""
    import gymnasium as gym

    import optistate_env  # noqa: F401  (registers the envs)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # short_9kg's keyframe is rejected on purpose
        robot = load_robot(robot_path)
        env = gym.make("OptiState/ClosedLoop-v0", terrain="flat", robot=str(robot_path),
                       command=froude_command((0.4, 0.0, 0.0), robot), feedback="truth",
                       episode_seconds=seconds)  # fmt: skip
    core = env.unwrapped
    cfg = replace(core.controller.config, swing_settle=0.0, swing_land_damping=land_damping)
    core.controller = LocomotionController(core.robot, cfg)
    _, info = env.reset(seed=0)
    d, feet = core.world.data, [int(g) for g in core.world.index.foot_geoms]
    prev = {g: d.geom_xpos[g].copy() for g in feet}
    air = dict.fromkeys(feet, 0)
    speeds, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.asarray(info["true_state"], np.float32))
        done = term or trunc
        touching = {int(g) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)}
        for g in feet:
            p = d.geom_xpos[g].copy()
            if g in touching:
                if air[g] >= 4 and info["time"] > 1.0:  # a landing after a swing, walking
                    speeds.append(np.hypot(*(p - prev[g])[:2]) / core.dt)
                air[g] = 0
            else:
                air[g] += 1
            prev[g] = p
    assert not info["fell"]
    env.close()
    return np.asarray(speeds)


def test_the_landing_damping_stills_the_swing_feet():
    """The swing PD's damping × 3 over the last 20 % of the swing (an option, off by default)
    lands the 9 kg test robot's feet slower than the same PD throughout (median over a 20 s
    random walk: 0.212 against 0.320 m/s, docs/study.md; this 4 s trot: 0.228 against 0.464)."""
    robot = ASSETS / "short_9kg.xml"
    with_damping = _touchdown_speeds(robot, 3.0)
    without = _touchdown_speeds(robot, 1.0)
    assert len(with_damping) >= 20 and len(without) >= 20
    assert np.median(with_damping) < 0.8 * np.median(without)
