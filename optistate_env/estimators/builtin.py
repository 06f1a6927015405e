"""The built-in estimators of the registry: ``truth``, ``optistate_kf``, ``linear_kf`` and
``inekf``.

Each factory is ``f(robot, **options) -> Estimator``; the options are the estimator's own
keyword arguments (``config=``, ``noise=`` for the filters).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from optistate_env.estimation.base import Estimator, check_state
from optistate_env.estimation.inekf import InEKF
from optistate_env.estimation.linear_kf import LinearKF
from optistate_env.estimation.optistate_kf import OptiStateKF
from optistate_env.robots.robot import Robot

__all__ = ["TruthEstimator", "inekf", "linear_kf", "optistate_kf", "truth"]


class TruthEstimator(Estimator):
    """The ground truth as an estimator: a reference, not something a robot can run.

    It reads the truth, so it declares ``needs_truth = True``: the loop that steps it sets
    :attr:`truth_source`, a callable ``() -> (12,)`` returning the true state of the tick being
    estimated, before the first :meth:`step` (the env, the evaluations' replays and the trials
    do). Stepped without one it refuses (``RuntimeError``). ``cov`` is zero.
    """

    name = "truth"
    needs_truth = True

    def __init__(self) -> None:
        super().__init__()
        self.cov = np.zeros((12, 12))
        self.truth_source: Callable[[], np.ndarray] | None = None

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.rejections = dict.fromkeys(self.rejection_reasons, 0)
        self.state = np.zeros(12) if x0 is None else check_state(x0)

    def step(self, reading: Any, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        if self.truth_source is None:
            raise RuntimeError(
                "estimator 'truth': expected the loop to set truth_source (a callable returning "
                "the true state (12,)) before step; it reads the truth, it cannot estimate it"
            )
        self.state = np.array(self.truth_source(), dtype=float)
        return self.state


def truth(robot: Robot | None = None) -> TruthEstimator:
    """``truth``: the ground truth (no options)."""
    return TruthEstimator()


def optistate_kf(robot: Robot, **options: Any) -> Estimator:
    """``optistate_kf``: the paper's OptiState KF; options ``config=`` (a ``KFConfig``),
    ``noise=`` (a ``NoiseModel``)."""
    return OptiStateKF(robot, **options)


def linear_kf(robot: Robot, **options: Any) -> Estimator:
    """``linear_kf``: the Cheetah-style linear KF; options ``config=`` (a ``LinearKFConfig``),
    ``noise=``."""
    return LinearKF(robot, **options)


def inekf(robot: Robot, **options: Any) -> Estimator:
    """``inekf``: the contact-aided right-invariant EKF; option ``config=`` (an
    ``InEKFConfig``)."""
    return InEKF(robot, **options)
