"""Robot models: MJCF loading (one robot object, names resolved once) and pinocchio kinematics."""

from optistate_env.robots.kinematics import Kinematics
from optistate_env.robots.robot import (
    BUILTIN_ROBOT,
    LEG_NAMES,
    LegSpec,
    Robot,
    RobotIndex,
    builtin_robot_path,
    load_robot,
)

__all__ = [
    "BUILTIN_ROBOT",
    "LEG_NAMES",
    "Kinematics",
    "LegSpec",
    "Robot",
    "RobotIndex",
    "builtin_robot_path",
    "load_robot",
]
