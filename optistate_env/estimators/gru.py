"""``gru``: a trained GRU checkpoint as a per-tick estimator of the registry.

The GRU reads a window of feature rows (:mod:`optistate_env.features`) whose first 12
columns are a filter's estimate. :class:`GRUStepEstimator` owns that filter (``features_from``,
``optistate_kf`` by default, as the env that collected its training data), builds each tick's
row by the env's own rule (:class:`~optistate_env.features.FeatureRows`) and returns
x̄ of the last window; ``cov`` is ``diag(μ²)`` (μ: the GRU's predicted |x̄ − x|).

A vision variant also reads the ViT depth latent of every tick, which ``step`` does not carry:
the loop sets :attr:`GRUStepEstimator.depth_latent` (D,) before each step; a step without it
is refused (``ValueError``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.estimation.base import Estimator, check_inputs
from optistate_env.estimators import make
from optistate_env.features import FeatureRows, FeatureWindow
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.robots.robot import Robot

__all__ = ["GRUStepEstimator", "gru"]

_BOUND = 1e6  # feature rows clipped like the env's observation (envs.base.OBS_BOUND)


class GRUStepEstimator(Estimator):
    """A GRU checkpoint stepped one tick at a time (see the module docstring)."""

    name = "gru"

    def __init__(
        self,
        robot: Robot,
        checkpoint: str | Path,
        features_from: str = "optistate_kf",
        dt: float = 0.005,
    ) -> None:
        super().__init__()
        self.checkpoint = str(checkpoint)
        self.learned = LearnedEstimator.load(checkpoint)
        self.filter = make(features_from, robot)
        self.robot, self.dt = robot, float(dt)
        self.rows = FeatureRows(robot.kinematics, robot.stand_pose, self.dt, _BOUND)
        cfg = self.learned.config
        self.uses_vision = bool(cfg.uses_vision)
        self.window = FeatureWindow(int(cfg.window))
        self.latents = (
            FeatureWindow(int(cfg.window), int(cfg.latent_dim)) if self.uses_vision else None
        )
        self.depth_latent: np.ndarray | None = None  # vision variants: set before each step
        self.mu = np.zeros(12)

    @property
    def rejections(self) -> dict[str, int]:  # the filter's screening is the GRU's
        return self.filter.rejections

    @rejections.setter
    def rejections(self, value: dict[str, int]) -> None:
        pass  # the base class initialises it; the filter owns the counters

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.filter.reset(x0)
        self.window.reset()
        if self.latents is not None:
            self.latents.reset()
        self.rows.reset()
        self.state = np.array(self.filter.state, dtype=float)
        self.cov = np.array(self.filter.cov, dtype=float)

    def step(self, reading: Any, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        f, c = check_inputs(reading, forces_w, contact)
        if self.uses_vision and self.depth_latent is None:
            raise ValueError(
                f"estimator 'gru' ({self.checkpoint}): variant {self.learned.config.variant!r} "
                "reads depth latents: set depth_latent (D,) before each step (the ViT encoding "
                "of the latest depth frame)"
            )
        x_f = self.filter.step(reading, f, c)
        self.window.push(self.rows.row(x_f, reading, f, c))
        lat = None
        if self.latents is not None:
            self.latents.push(np.asarray(self.depth_latent, dtype=np.float32))
            lat = self.latents.array()
        xbar, mu = self.learned.estimate(self.window.array(), lat)
        self.state, self.mu = xbar, mu
        self.cov = np.diag(mu**2)
        return self.state


def gru(robot: Robot, checkpoint: str | Path | None = None, **options: Any) -> GRUStepEstimator:
    """``gru``: option ``checkpoint=`` (a GRU checkpoint, required); ``features_from=`` (the
    filter whose estimate fills the window, default ``optistate_kf``); ``dt=`` (s, 0.005)."""
    if not checkpoint:
        raise ValueError("estimator 'gru': expected the option checkpoint=PATH (a GRU checkpoint)")
    return GRUStepEstimator(robot, checkpoint, **options)
