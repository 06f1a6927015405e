"""Low-pass the learned position correction: ``position_tau`` of the ``gru`` estimators.

A GRU over a base filter predicts each window's x̄ = x̂ + Δ. For the position components Δ is
the filter's accumulated drift, which no window observes: the network guesses it from the
window, and the guess changes from one window to the next. Those changes are noise on the
trajectory's shape (its RPE), while their average is what lowers the ATE. So the correction is
passed through a causal first-order low-pass of time constant ``tau`` (s)::

    d_k = x̄_r,k − x̂_r,k,    c_k = c_{k−1} + (dt / τ)(d_k − c_{k−1}),    c_0 = d_0,
    output r_k = x̂_r,k + c_k

(the other 9 components are x̄ unchanged). ``tau = 0`` returns x̄ as it is.
:class:`PositionSmoother` runs it tick by tick (the registry's ``gru``, online);
:func:`smooth_positions` over a whole recorded trajectory (the held-out evaluation): the two
give the same numbers (tested). Measured on the standard study's held-out trajectories
(``docs/learning.md``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

__all__ = ["POSITION", "PositionSmoother", "check_tau", "smooth_positions"]

POSITION = slice(3, 6)  # r_x, r_y, r_z in the state layout (DESIGN §3)


def check_tau(tau: object, where: str = "position_tau") -> float:
    """``tau`` as a float ≥ 0 (s), or a ``ValueError`` naming ``where``."""
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau):
        raise ValueError(f"{where}: expected a number of seconds ≥ 0, got {tau!r}")
    if tau < 0:
        raise ValueError(f"{where}: expected a number of seconds ≥ 0, got {tau!r}")
    return float(tau)


def _gain(tau: float, dt: float) -> float:
    return min(1.0, dt / tau)


def smooth_positions(
    xbar: np.ndarray, xhat: np.ndarray, tau: float, dt: float = 0.005
) -> np.ndarray:
    """``xbar`` (n, 12) of one trajectory, ticks in order, with its position correction over
    the base filter's ``xhat`` (n, 12) low-passed with time constant ``tau`` s (module
    docstring); a copy."""
    tau = check_tau(tau)
    out = np.array(xbar, dtype=np.float64, copy=True)
    if tau == 0.0 or len(out) == 0:
        return out
    d = out[:, POSITION] - np.asarray(xhat, dtype=np.float64)[:, POSITION]
    a = _gain(tau, dt)
    c, _ = lfilter([a], [1.0, a - 1.0], d, axis=0, zi=((1.0 - a) * d[:1]))
    out[:, POSITION] = np.asarray(xhat, dtype=np.float64)[:, POSITION] + c
    return out


class PositionSmoother:
    """:func:`smooth_positions` one tick at a time; :meth:`reset` at each episode's start."""

    def __init__(self, tau: float, dt: float = 0.005) -> None:
        self.tau = check_tau(tau)
        self.gain = _gain(self.tau, dt) if self.tau > 0 else 1.0
        self.c: np.ndarray | None = None

    def reset(self) -> None:
        self.c = None

    def __call__(self, xbar: np.ndarray, xhat: np.ndarray) -> np.ndarray:
        out = np.array(xbar, dtype=np.float64, copy=True)
        if self.tau == 0.0:
            return out
        d = out[POSITION] - np.asarray(xhat, dtype=np.float64)[POSITION]
        self.c = d.copy() if self.c is None else self.c + self.gain * (d - self.c)
        out[POSITION] = np.asarray(xhat, dtype=np.float64)[POSITION] + self.c
        return out
