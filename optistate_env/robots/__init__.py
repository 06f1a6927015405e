"""Robot models: MJCF or URDF loading (one robot object, names resolved once), pinocchio
kinematics, a standing pose checked or solved (:mod:`optistate_env.robots.stand`).

Two loaders of the same file: :func:`load_robot` (MuJoCo: the robot to simulate) and
:func:`load_robot_model` (pinocchio alone: what the estimators need, for a real robot without
MuJoCo). The MuJoCo loader's names are imported on first use, so that ``import
optistate_env.robots`` (and the estimators above it) work where MuJoCo is not installed.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from optistate_env.conventions import LEG_NAMES
from optistate_env.robots.kinematics import Kinematics
from optistate_env.robots.legs import LegSpec
from optistate_env.robots.model import (
    BUILTIN_ROBOT,
    RobotModel,
    builtin_robot_path,
    load_robot_model,
)
from optistate_env.robots.stand import StandPoseWarning

if TYPE_CHECKING:
    from optistate_env.robots.robot import Robot, RobotIndex, load_robot

__all__ = [
    "BUILTIN_ROBOT",
    "LEG_NAMES",
    "Kinematics",
    "LegSpec",
    "Robot",
    "RobotIndex",
    "RobotModel",
    "StandPoseWarning",
    "builtin_robot_path",
    "load_robot",
    "load_robot_model",
]

_NEEDS_MUJOCO = ("Robot", "RobotIndex", "load_robot")


def __getattr__(name: str) -> object:
    # MuJoCo is optional below the simulator: its loader is imported when first asked for.
    if name in _NEEDS_MUJOCO:
        return getattr(importlib.import_module("optistate_env.robots.robot"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
