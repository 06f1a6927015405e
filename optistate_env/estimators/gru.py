"""``gru`` and ``gru_gated``: a trained GRU checkpoint as a per-tick estimator of the registry.

The GRU reads a window of feature rows (:mod:`optistate_env.features`) whose first 12
columns are its *base filter*'s estimate. :class:`GRUStepEstimator` owns that filter (``base``:
the one the checkpoint was trained over, ``model.base``, by default; another is refused with
the reason), builds each tick's row by the env's own rule
(:class:`~optistate_env.features.FeatureRows`) and returns x̄ of the last window; ``cov`` is
``diag(μ²)`` (μ: the GRU's predicted |x̄ − x|, calibrated with the base filter's σ where the
checkpoint has a calibration, :mod:`optistate_env.learning.calibration`; the network's own μ is
:attr:`GRUStepEstimator.mu_raw`).

:class:`GatedGRUEstimator` (``gru_gated``) returns the base filter's estimate and covariance
instead wherever the GRU's μ gate passes its threshold (:mod:`optistate_env.learning.gate`: the
score ``max_j r_j / scale_j`` with ``r_j = μ_j / σ_j`` of the base filter, or ``μ_j``, with
the network's μ, on which the gate was fitted; the
threshold a quantile of the training windows' scores, stored in the checkpoint by the trainer,
or the option ``threshold=``); it counts the gated ticks (``gated``, ``ticks``,
``gated_fraction``).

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
from optistate_env.learning.checkpoint import load_checkpoint, load_model
from optistate_env.learning.gate import GATE_SCORES, gate_score
from optistate_env.learning.gru import GRUConfig
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.learning.smoothing import PositionSmoother, check_tau
from optistate_env.robots.robot import Robot

__all__ = ["GRUStepEstimator", "GatedGRUEstimator", "gru", "gru_gated"]

_BOUND = 1e6  # feature rows clipped like the env's observation (envs.base.OBS_BOUND)


class GRUStepEstimator(Estimator):
    """A GRU checkpoint stepped one tick at a time (see the module docstring)."""

    name = "gru"

    def __init__(
        self,
        robot: Robot,
        checkpoint: str | Path,
        base: str | None = None,
        dt: float = 0.005,
        position_tau: float = 0.0,
    ) -> None:
        super().__init__()
        self.checkpoint = str(checkpoint)
        self.doc = load_checkpoint(checkpoint)
        trained = GRUConfig.from_dict(self.doc["model_config"]).base
        self.base = trained if base is None else str(base)
        # refuses a base other than the checkpoint's (a no_kf model takes any)
        where = f"estimator {self.name!r} ({self.checkpoint}), option base={self.base!r}"
        self.learned = LearnedEstimator(
            load_model(self.doc), self.base, where, self.doc.get("mu_calibration")
        )
        self.filter = make(self.base, robot)
        self.robot, self.dt = robot, float(dt)
        self.rows = FeatureRows(robot.kinematics, robot.stand_pose, self.dt, _BOUND)
        cfg = self.learned.config
        self.uses_vision = bool(cfg.uses_vision)
        self.window = FeatureWindow(int(cfg.window))
        self.latents = (
            FeatureWindow(int(cfg.window), int(cfg.latent_dim)) if self.uses_vision else None
        )
        self.depth_latent: np.ndarray | None = None  # vision variants: set before each step
        self.mu = np.zeros(12)  # the reported μ (calibrated where the checkpoint is)
        self.mu_raw = np.zeros(12)  # the network's μ (what the μ gate was fitted on)
        self.xbar = np.zeros(12)
        # the position correction low-passed (optistate_env.learning.smoothing; 0: none)
        self.smoother = PositionSmoother(check_tau(position_tau), self.dt)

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
        self.smoother.reset()
        self.state = np.array(self.filter.state, dtype=float)
        self.cov = np.array(self.filter.cov, dtype=float)

    def step(self, reading: Any, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        f, c = check_inputs(reading, forces_w, contact)
        if self.uses_vision and self.depth_latent is None:
            raise ValueError(
                f"estimator {self.name!r} ({self.checkpoint}): variant "
                f"{self.learned.config.variant!r} reads depth latents: set depth_latent (D,) "
                "before each step (the ViT encoding of the latest depth frame)"
            )
        self.filter.step(reading, f, c)
        self.window.push(self.rows.row(self.filter.state, reading, f, c))
        lat = None
        if self.latents is not None:
            self.latents.push(np.asarray(self.depth_latent, dtype=np.float32))
            lat = self.latents.array()
        self.xbar, self.mu_raw = self.learned.estimate(self.window.array(), lat)
        self.mu = self.learned.calibrate(self.mu_raw, np.diag(self.filter.cov))
        self.xbar = self.smoother(self.xbar, self.filter.state)
        self._output()
        return self.state

    def _output(self) -> None:
        """The tick's output from :attr:`xbar`, :attr:`mu` and the filter: x̄, diag(μ²)."""
        self.state = self.xbar
        self.cov = np.diag(self.mu**2)


class GatedGRUEstimator(GRUStepEstimator):
    """``gru_gated``: the GRU's x̄, or the base filter's estimate where the μ gate passes its
    threshold (module docstring).

    Args:
        threshold: the score above which the base filter's estimate is output; None: the
            checkpoint's (``gate.threshold``, fitted by the trainer on the training split).
        score: ``ratio`` (μ / σ of the base filter) or ``mu``; None: the checkpoint's gate's.
            A score other than the stored gate's needs its own ``threshold`` (the per-component
            scale is then 1).
    """

    name = "gru_gated"

    def __init__(
        self,
        robot: Robot,
        checkpoint: str | Path,
        base: str | None = None,
        dt: float = 0.005,
        threshold: float | None = None,
        score: str | None = None,
    ) -> None:
        super().__init__(robot, checkpoint, base, dt)
        where = f"estimator 'gru_gated' ({self.checkpoint})"
        gate = self.doc.get("gate")
        if score is not None and score not in GATE_SCORES:
            raise ValueError(f"{where}: option score: expected one of {GATE_SCORES}, got {score!r}")
        stored = isinstance(gate, dict) and (score is None or score == gate.get("score"))
        if threshold is None and not stored:
            raise ValueError(
                f"{where}: "
                + (
                    "the checkpoint records no gate (trained before optistate train-gru fitted "
                    "one): retrain it, or give threshold= (and score=ratio|mu)"
                    if not isinstance(gate, dict)
                    else f"its gate was fitted for score {gate.get('score')!r}, not {score!r}: "
                    "give that score's threshold= too"
                )
            )
        self.score = str(gate["score"]) if stored else str(score or "ratio")
        self.scale = np.asarray(gate["scale"] if stored else np.ones(12), dtype=np.float64)
        if self.scale.shape != (12,) or not np.all(self.scale > 0):
            raise ValueError(f"{where}: gate scale: expected 12 positive numbers")
        t = float(gate["threshold"] if threshold is None else threshold)
        if not np.isfinite(t):
            raise ValueError(f"{where}: threshold: expected a finite number, got {threshold!r}")
        self.threshold = t
        self.gated = 0  # ticks whose output was the base filter's
        self.ticks = 0
        self.gated_now = False
        self.last_score = float("nan")

    @property
    def gated_fraction(self) -> float:
        """Gated ticks over stepped ticks since the last reset (0 before any)."""
        return self.gated / self.ticks if self.ticks else 0.0

    def reset(self, x0: np.ndarray | None = None) -> None:
        super().reset(x0)
        self.gated, self.ticks, self.gated_now = 0, 0, False
        self.last_score = float("nan")

    def _output(self) -> None:
        s = float(gate_score(self.mu_raw, np.diag(self.filter.cov), self.score, self.scale))
        self.last_score = s
        # a nan score (a non-finite μ or variance) gates: the filter is the safe side
        self.gated_now = not s <= self.threshold
        self.ticks += 1
        if self.gated_now:
            self.gated += 1
            self.state = np.array(self.filter.state, dtype=float)
            self.cov = np.array(self.filter.cov, dtype=float)
        else:
            super()._output()


def _check_options(name: str, checkpoint: Any, options: dict[str, Any]) -> None:
    if not checkpoint:
        raise ValueError(
            f"estimator {name!r}: expected the option checkpoint=PATH (a GRU checkpoint)"
        )
    if "features_from" in options:
        raise ValueError(f"estimator {name!r}: the option features_from= was renamed base=")


def gru(robot: Robot, checkpoint: str | Path | None = None, **options: Any) -> GRUStepEstimator:
    """``gru``: option ``checkpoint=`` (a GRU checkpoint, required); ``base=`` (the filter whose
    estimate fills the window: the checkpoint's ``model.base``, and only that); ``dt=`` (s,
    0.005); ``position_tau=`` (s, 0: none; the position correction low-passed,
    :mod:`optistate_env.learning.smoothing`)."""
    _check_options("gru", checkpoint, options)
    return GRUStepEstimator(robot, checkpoint, **options)


def gru_gated(
    robot: Robot, checkpoint: str | Path | None = None, **options: Any
) -> GatedGRUEstimator:
    """``gru_gated``: the options of ``gru``, and ``threshold=``, ``score=`` (the μ gate:
    :class:`GatedGRUEstimator`)."""
    _check_options("gru_gated", checkpoint, options)
    return GatedGRUEstimator(robot, checkpoint, **options)
