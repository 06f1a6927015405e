"""The error measures every report, trial and trainer uses: one home for each formula.

- :func:`state_error`: ``estimate − truth`` for states in the layout of DESIGN §3 (…, 12),
  float64, with the three angle errors wrapped to (−π, π];
- :func:`rmse` / :func:`state_rmse`: root mean square over the first axis (ticks), per component;
- :func:`per_component`: a (12,) vector as ``{name: value}`` named as :data:`STATE_NAMES`, with
  ``"mean"`` over the components;
- :func:`body_velocity` / :func:`velocity_tracking_error`: the true body-frame planar velocity
  and yaw rate ``(vx_b, vy_b, ωz)`` against the controller's command.

Only NumPy, the state names and the rotation helpers: the core layers (trials, noise fitting,
the trainers' metrics) and the reports use it alike.

>>> import numpy as np
>>> from optistate_env.metrics import per_component, state_rmse
>>> truth = np.zeros((4, 12))
>>> est = truth.copy(); est[:, 2] = 2 * np.pi      # a full turn of yaw is no error
>>> per_component(state_rmse(est, truth))["theta_z"]
0.0
"""

from __future__ import annotations

import numpy as np

from optistate_env.conventions import STATE_NAMES
from optistate_env.rotations import wrap_angle

__all__ = [
    "STATE_NAMES",
    "body_velocity",
    "per_component",
    "rmse",
    "state_error",
    "state_rmse",
    "velocity_tracking_error",
]


def state_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``estimate − truth`` (…, 12) as float64, angle components (0:3) wrapped to (−π, π]."""
    e = np.asarray(estimate, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    e[..., :3] = wrap_angle(e[..., :3])
    return e


def rmse(errors: np.ndarray) -> np.ndarray:
    """Root mean square over the first axis: (T, k) errors → (k,)."""
    return np.sqrt(np.mean(np.square(np.asarray(errors, dtype=np.float64)), axis=0))


def state_rmse(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-component RMSE (12,) of estimates (T, 12) against the truth (T, 12), angles wrapped."""
    return rmse(state_error(estimate, truth))


def per_component(values: np.ndarray | list[float]) -> dict[str, float]:
    """A (12,) vector as ``{STATE_NAMES[j]: values[j]}`` plus ``"mean"``: the mean over the
    finite components (nan ones left out; nan when none is finite)."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (len(STATE_NAMES),):
        raise ValueError(f"per_component: expected ({len(STATE_NAMES)},) values, got {v.shape}")
    out = {name: float(x) for name, x in zip(STATE_NAMES, v, strict=True)}
    out["mean"] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    return out


def body_velocity(x: np.ndarray) -> np.ndarray:
    """``(vx_b, vy_b, ωz)`` (3,): the world-frame planar velocity of the state ``x`` (12,)
    rotated by −yaw into the heading frame, and the yaw rate."""
    c, s = np.cos(x[2]), np.sin(x[2])
    return np.array([c * x[9] + s * x[10], -s * x[9] + c * x[10], x[8]])


def velocity_tracking_error(x: np.ndarray, commanded: np.ndarray) -> np.ndarray:
    """:func:`body_velocity` of the true state ``x`` minus the commanded ``(vx, vy, ωz)`` (3,)."""
    return body_velocity(x) - commanded
