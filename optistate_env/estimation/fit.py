"""Fitting Q and R from recorded runs with ground truth (the reference code does this with mocap).

With the true state ``x_k`` at every tick:

- ``R`` is the second moment of the measurement residuals ``z_k − H x_k`` (sensor noise, bias
  and the odometry's model error, e.g. foot slip), over the ticks where the row was measured;
- ``Q`` is the second moment of the one-step model residuals ``x_{k+1} − Dyn(x_k, f_k)`` (what
  the single-rigid-body model misses: leg dynamics, torque clipping, contact compliance).

Second moments, not centred covariances: a residual's mean (e.g. the yaw drift of the AHRS) is
error the filter must allow for. Then the filter is replayed with the fitted model and its
innovation statistics are reported: the normalised innovation squared (NIS) per measurement
block, whose mean equals the block's dimension for a consistent filter.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from optistate_env.conventions import STATE_NAMES
from optistate_env.estimation import kf_core
from optistate_env.estimation.noise import NoiseModel
from optistate_env.estimation.optistate_kf import _ROWS, MEAS_NAMES, KFConfig, OptiStateKF
from optistate_env.estimation.recording import Recording
from optistate_env.metrics import state_error, state_rmse
from optistate_env.rotations import matrix_from_euler, wrap_angle

if TYPE_CHECKING:  # either loader's robot: the filter reads the same fields of both
    from optistate_env.robots.model import RobotModel
    from optistate_env.robots.robot import Robot

__all__ = ["fit_noise", "innovation_stats"]

_FLOOR = 1e-10  # variance floor so Q and R stay positive definite


def _second_moment(e: np.ndarray) -> np.ndarray:
    M = e.T @ e / max(len(e), 1)
    return 0.5 * (M + M.T)


def _with_floor(M: np.ndarray) -> np.ndarray:
    n = len(M)
    # Keep correlations but make sure every direction has at least the floor variance.
    w, V = np.linalg.eigh(M)
    out = (V * np.maximum(w, _FLOOR)) @ V.T
    return 0.5 * (out + out.T) + _FLOOR * np.eye(n)


def _residuals(robot: Robot | RobotModel, log: Recording, config: KFConfig):
    kf = OptiStateKF(robot, config)
    truth = log["true_state"]
    n = len(log)
    meas_err = np.full((n, 10), np.nan)
    model_err = np.full((n - 1, 12), np.nan)
    dt = config.dt
    p_prev = None
    for k in range(n):
        kf.state = truth[k].copy()  # the yaw unwrap and fallbacks use the state
        z, mask, odo = kf._measure(log.reading(k), log["contact"][k])
        e = z - truth[k][kf_core.MEAS_TO_STATE]
        e[0:3] = wrap_angle(e[0:3])
        meas_err[k, mask] = e[mask]
        if k + 1 < n and p_prev is not None:
            x = truth[k].copy()
            P = np.eye(12)
            w_R_b = matrix_from_euler(x[:3])
            Iinv_w = w_R_b @ kf.inertia_b_inv @ w_R_b.T
            lever_w = (p_prev - kf.com_b) @ w_R_b.T
            # forces_w[k + 1] were applied over the tick k -> k + 1.
            f = log["forces_w"][k + 1]
            kf_core.predict(x, P, w_R_b, Iinv_w, lever_w, f, kf.mass, dt, np.eye(12))
            model_err[k] = state_error(truth[k + 1], x)
        if odo is not None:
            p_prev = odo.p_b
    return meas_err, model_err


def fit_noise(
    robot: Robot | RobotModel,
    logs: list[Recording],
    config: KFConfig | None = None,
    skip_seconds: float = 0.5,
) -> NoiseModel:
    """Fit the OptiState KF's Q (12, 12) and R (10, 10) from logs with ground truth.

    ``skip_seconds`` drops the start of each run (the robot settling from its drop).
    """
    config = config or KFConfig()
    if not logs:
        raise ValueError("fit_noise: expected at least one recording")
    meas, model = [], []
    for log in logs:
        if len(log) < 10:
            raise ValueError(f"fit_noise: a recording has {len(log)} ticks, expected at least 10")
        m, d = _residuals(robot, log, config)
        k0 = int(skip_seconds / config.dt)
        meas.append(m[k0:])
        model.append(d[k0:])
    meas_err = np.concatenate(meas)
    model_err = np.concatenate(model)
    model_err = model_err[np.all(np.isfinite(model_err), axis=1)]
    R = np.zeros((10, 10))
    for rows in _ROWS.values():  # blocks are measured together; fit each block's moment
        e = meas_err[:, rows]
        e = e[np.all(np.isfinite(e), axis=1)]
        R[rows, rows] = _second_moment(e)
    Q = _with_floor(_second_moment(model_err))
    R = _with_floor(R)
    meta = {
        "source": "fit_noise",
        "runs": [log.meta for log in logs],
        "ticks": len(model_err),
        "dt": config.dt,
        "height_frame": config.height_frame,
    }
    return NoiseModel("optistate_kf", STATE_NAMES, MEAS_NAMES, Q, R, meta)


def innovation_stats(
    robot: Robot | RobotModel, log: Recording, noise: NoiseModel, config: KFConfig | None = None
) -> tuple[dict[str, float], np.ndarray]:
    """Replay ``log`` with ``noise``: the mean NIS per measurement block (equal to the block's
    dimension for a consistent filter) and the estimate's RMSE (12,) against the truth."""
    kf = OptiStateKF(robot, config or KFConfig(), noise=noise)
    kf.track_innovations = True
    kf.reset(log["true_state"][0])
    nis: dict[str, list[float]] = {name: [] for name in _ROWS}
    est = np.empty((len(log), 12))
    for k in range(len(log)):
        kf.last_nis = {}
        est[k] = kf.step(*log.inputs(k))
        for name, v in kf.last_nis.items():
            nis[name].append(v)
    mean_nis = {name: float(np.mean(v)) if v else float("nan") for name, v in nis.items()}
    return mean_nis, state_rmse(est, log["true_state"])
