"""optistate-env: legged-robot state estimation in a MuJoCo world (OptiState, ICRA 2024).

Importing the package selects MuJoCo's EGL backend for offscreen depth rendering unless
``MUJOCO_GL`` is already set (the ray-cast camera needs no GL at all).
"""

from __future__ import annotations

import os

import gymnasium as gym

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

__all__ = ["__version__"]


def _register() -> None:
    # Entry points are strings: registering does not import MuJoCo or the env modules.
    for env_id, entry in (
        ("OptiState/Estimation-v0", "optistate_env.envs.estimation:EstimationEnv"),
        ("OptiState/ClosedLoop-v0", "optistate_env.envs.estimation:ClosedLoopEnv"),
        ("OptiState/Replay-v0", "optistate_env.envs.replay:ReplayEnv"),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry)


_register()
