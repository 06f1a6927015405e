"""Gymnasium environments (DESIGN §10), registered on ``import optistate_env``:

- ``OptiState/Estimation-v0``: :class:`EstimationEnv`, estimator evaluation;
- ``OptiState/ClosedLoop-v0``: :class:`ClosedLoopEnv`, the action feeds the MPC;
- ``OptiState/Replay-v0``: :class:`~optistate_env.envs.replay.ReplayEnv`, stepping through an
  imported log or a recording, no physics (:data:`REPLAY_ID`; not in :data:`ENV_IDS`, the
  simulated ids, whose keywords it does not take).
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
    "REPLAY_ID",
    "REWARD_TERMS",
    "ActionSubstitutedWarning",
    "ClosedLoopEnv",
    "EstimationEnv",
    "OptiStateBaseEnv",
]

ENV_IDS = ("OptiState/Estimation-v0", "OptiState/ClosedLoop-v0")  # registered by optistate_env
REPLAY_ID = "OptiState/Replay-v0"  # registered by optistate_env too (optistate_env.envs.replay)
