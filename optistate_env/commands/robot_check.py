"""``optistate robot-check robot=PATH``: what the loader made of a robot model, and whether it
stands and trots.

A newcomer runs this first with their own robot. It reports the leg map (which joints and foot
the loader took for each leg), the joint axes in the trunk frame at the stand pose (so sign
conventions that differ from the built-in robot's are visible), the stand pose and where it came
from (a keyframe, or IK and why), the mass, leg reach and stand height, the static torque margin
of the stand, the controller derived from the model
(:func:`~optistate_env.control.config.controller_config`), and then stands it and trots it on
flat ground with the truth fed to the MPC (the one loop,
:func:`~optistate_env.study.trial.run_trial`, commands scaled to the robot's legs at equal
Froude number) and says whether it held.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from optistate_env.control.config import controller_config, robot_scale
from optistate_env.robots import load_robot
from optistate_env.robots.robot import Robot
from optistate_env.sim.commands import CommandConfig
from optistate_env.study.trial import run_trial

__all__ = ["robot_check"]


def _stand_torque_margin(robot: Robot) -> float:
    """The largest |Jᵀ f| / limit over the leg joints at the stand pose, with each foot carrying
    a quarter of the weight (below 1: the motors hold the stand)."""
    kin = robot.kinematics
    J = kin.jacobians(robot.stand_pose)  # (4, 3, 3) foot Jacobians, base frame
    f = np.array([0.0, 0.0, -robot.mass * 9.81 / 4.0])  # the foot pushes down on the ground
    tau = np.concatenate([J[i].T @ f for i in range(4)])
    return float(np.max(np.abs(tau) / robot.torque_limit))


def robot_check(cfg: dict[str, Any]) -> tuple[list[str], dict[str, Any]]:
    """Load ``cfg["robot"]``, report what was found, trot ``cfg["seconds"]`` on flat ground;
    returns (the report's lines, its figures as a JSON-ready dict with ``fell``)."""
    path = cfg["robot"]
    robot = load_robot(None if path in (None, "builtin") else path)
    scale = robot_scale(robot)
    ctl = controller_config(robot)
    margin = _stand_torque_margin(robot)
    axes = robot.kinematics.joint_axes(robot.stand_pose).tolist()
    command = CommandConfig(mode="random").froude_scaled(scale.time)
    trial = run_trial(
        "optistate_kf", "flat", int(cfg["seed"]), float(cfg["seconds"]), command=command,
        feedback="truth", robot=robot,
    )  # fmt: skip
    lines = [f"robot {robot.name} ({robot.source})", "legs (hip, thigh, knee joints; foot):"]
    for i, leg in enumerate(robot.legs):
        ax = " ".join("[" + ", ".join(f"{v:+.2f}" for v in axes[3 * i + k]) + "]" for k in range(3))
        lines.append(f"  {leg.name}: {', '.join(leg.joints)}; {leg.foot_geom}  axes {ax}")
    stand = ", ".join(f"{v:+.2f}" for v in robot.stand_pose)
    lines += [
        f"stand pose ({robot.stand_pose_source}: {robot.stand_pose_reason}): [{stand}] rad",
        f"mass {robot.mass:.2f} kg, leg reach {scale.reach:.3f} m, stand height "
        f"{robot.stand_height:.3f} m; stand torque / limit {margin:.2f} at most",
        f"scale against the built-in robot: length {scale.length:.2f}, mass {scale.mass:.2f}, "
        f"leg inertia {scale.leg_inertia:.2f}, time {scale.time:.2f}",
        f"controller: gait period {ctl.gait_period or 0.36:.3f} s, MPC dt {ctl.mpc.dt:.4f} s, "
        f"fz_max {ctl.mpc.fz_max:.0f} N, swing height {ctl.swing_height:.3f} m, swing kp "
        f"{ctl.kp_swing:.1f} / kd {ctl.kd_swing:.2f}, stance kd {ctl.kd_stance:.2f}, Raibert "
        f"{ctl.raibert_gain:.3f} s, foothold clamp {ctl.foothold_max:.3f} m",
    ]
    v = trial["vel_rmse"]
    verdict = (
        f"FELL at {trial['seconds']:.1f} s" if trial["fell"] else f"held {trial['seconds']:.1f} s"
    )
    lines.append(
        f"trot on flat ground, truth-fed, random commands scaled to its legs (seed "
        f"{cfg['seed']}): {verdict}; velocity RMSE vx {v[0]:.3f} m/s, vy {v[1]:.3f} m/s, "
        f"yaw rate {v[2]:.3f} rad/s; max tilt {trial['max_tilt']:.2f} rad; MPC fallbacks "
        f"{trial['mpc_fallbacks']}"
    )
    doc = {
        "robot": robot.name,
        "source": str(robot.source),
        "legs": {
            leg.name: {"joints": list(leg.joints), "foot": leg.foot_geom} for leg in robot.legs
        },
        "joint_axes_trunk": axes,
        "stand_pose": [float(x) for x in robot.stand_pose],
        "stand_pose_source": robot.stand_pose_source,
        "stand_pose_reason": robot.stand_pose_reason,
        "mass": robot.mass,
        "leg_reach": scale.reach,
        "stand_height": robot.stand_height,
        "stand_torque_ratio": margin,
        "scale": {"length": scale.length, "mass": scale.mass, "leg_inertia": scale.leg_inertia},
        "controller": {
            "gait_period": ctl.gait_period,
            "mpc_dt": ctl.mpc.dt,
            "fz_max": ctl.mpc.fz_max,
            "swing_height": ctl.swing_height,
            "kp_swing": ctl.kp_swing,
            "kd_swing": ctl.kd_swing,
            "kd_stance": ctl.kd_stance,
            "raibert_gain": ctl.raibert_gain,
            "foothold_max": ctl.foothold_max,
        },
        "trot": {k: trial[k] for k in ("fell", "seconds", "vel_rmse", "max_tilt", "mpc_fallbacks")},
        "fell": trial["fell"],
    }
    return lines, doc
