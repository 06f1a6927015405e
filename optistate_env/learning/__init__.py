"""Learned estimators: the OptiState GRU (x̄, μ from a window of ticks), its checkpoints, the
TensorDict policy (its held-out metrics on datasets: :mod:`optistate_env.data.metrics`).

- :mod:`~optistate_env.learning.gru`: :class:`GRUConfig`, :class:`GRUEstimator`,
  :class:`GRUStreamer`, :func:`fit_normaliser`, :func:`input_layout`;
- :mod:`~optistate_env.learning.checkpoint`: :func:`save_checkpoint`, :func:`load_checkpoint`
  (``weights_only=True``, validated), :func:`load_model`, :func:`check_compatible`;
- :mod:`~optistate_env.learning.policy`: :func:`load_policy`, :class:`LearnedEstimator`;

The trainer is ``trainers/train_gru.py`` (``optistate train-gru``).
"""

from __future__ import annotations

from optistate_env.learning.checkpoint import (
    check_compatible,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from optistate_env.learning.gru import (
    GRUConfig,
    GRUEstimator,
    GRUStreamer,
    Normaliser,
    fit_normaliser,
    input_layout,
)
from optistate_env.learning.policy import LearnedEstimator, load_policy

__all__ = [
    "GRUConfig",
    "GRUEstimator",
    "GRUStreamer",
    "LearnedEstimator",
    "Normaliser",
    "check_compatible",
    "fit_normaliser",
    "input_layout",
    "load_checkpoint",
    "load_model",
    "load_policy",
    "save_checkpoint",
]
