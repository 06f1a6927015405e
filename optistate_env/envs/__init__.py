"""Gymnasium environments (DESIGN §10), registered on ``import optistate_env``:

- ``OptiState/Estimation-v0``: :class:`EstimationEnv`, estimator evaluation;
- ``OptiState/ClosedLoop-v0``: :class:`ClosedLoopEnv`, the action feeds the MPC.
"""

from __future__ import annotations

from optistate_env.conventions import FEATURE_NAMES, FEATURE_SLICES, N_FEATURES
from optistate_env.envs.base import (
    ENV_KWARGS,
    FEEDBACKS,
    REWARD_TERMS,
    ActionSubstitutedWarning,
    OptiStateBaseEnv,
)
from optistate_env.envs.estimation import ClosedLoopEnv, EstimationEnv
from optistate_env.envs.readings import READING_KEYS
from optistate_env.envs.render import RENDER_MODES

__all__ = [
    "ENV_IDS",
    "ENV_KWARGS",
    "FEATURE_NAMES",
    "FEATURE_SLICES",
    "FEEDBACKS",
    "N_FEATURES",
    "READING_KEYS",
    "RENDER_MODES",
    "REWARD_TERMS",
    "ActionSubstitutedWarning",
    "ClosedLoopEnv",
    "EstimationEnv",
    "OptiStateBaseEnv",
]

ENV_IDS = ("OptiState/Estimation-v0", "OptiState/ClosedLoop-v0")  # registered by optistate_env
