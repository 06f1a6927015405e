"""A robot's size against the built-in robot's: the leg-length ratio λ (pinocchio alone).

``λ = L / L₀``, ``L`` the mean hip-to-foot reach with the leg straight
(:meth:`~optistate_env.robots.kinematics.Kinematics.leg_geometry`), ``L₀`` the built-in
robot's. The controller (:mod:`optistate_env.control.config`) and the filters' default noise
(:meth:`optistate_env.estimation.noise.NoiseModel.scaled`) scale with it at equal Froude number
(lengths × λ, times × √λ). It needs no MuJoCo: the reference is the built-in robot's pinocchio
model.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from optistate_env.robots.model import load_robot_model

__all__ = ["BUILTIN_TOLERANCE", "leg_reach", "length_ratio"]

# a robot whose reach is within this relative distance of the built-in robot's is that robot
# (the MuJoCo loader's and pinocchio's models of one file agree to rounding)
BUILTIN_TOLERANCE = 1e-9


def leg_reach(robot: Any) -> float:
    """Mean hip-to-foot reach of ``robot`` (a Robot or RobotModel) with the leg straight, m."""
    _, reach, _ = robot.kinematics.leg_geometry()
    return float(np.mean(reach))


@functools.cache
def _reference_reach() -> float:
    return leg_reach(load_robot_model())


def length_ratio(robot: Any) -> float:
    """``robot``'s λ: its leg reach over the built-in robot's (1.0 exactly for the built-in
    robot, within :data:`BUILTIN_TOLERANCE`)."""
    lam = leg_reach(robot) / _reference_reach()
    return 1.0 if abs(lam - 1.0) <= BUILTIN_TOLERANCE else lam
