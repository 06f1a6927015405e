"""μ calibration: the GRU's μ and its base filter's σ, combined into the reported error scale.

The network's μ (:mod:`~optistate_env.learning.gru`) is trained to predict ``|x̄ − x|`` on the
training windows, where the GRU fits its data more tightly than it predicts new trajectories;
and it sees no time, so it cannot know how far a filter's position has drifted. The base
filter's own σ (``√P_jj``) grows with that drift. Per component ``j`` the calibrated μ is

    μ_cal_j = A_j · μ_j + B_j · σ_j,      A_j, B_j ≥ 0,

fitted on the **validation split** (:func:`fit_mu_calibration`, run by the trainer at the end of
training and stored in the checkpoint under ``mu_calibration``): ``(a_j, b_j)`` by non-negative
least squares of ``|e_j|`` on ``(μ_j, σ_j)``, then both scaled by the ``within`` quantile (0.6 by
default, the middle of the 50–70 % band a calibrated error scale should hold) of
``|e_j| / (a_j μ_j + b_j σ_j)``, so that that fraction of the validation errors lies within.
The validation split is the only data it sees; what it does on held-out data is measured
(``evaluate``'s ``mu`` against ``mu_raw``, docs/study.md).

Where it applies: the ``gru`` estimator's μ and covariance ``diag(μ²)`` and ``evaluate``'s
μ metrics; the μ gate (``gru_gated``) keeps the network's μ, as it was fitted on it
(:mod:`~optistate_env.learning.gate`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import nnls

__all__ = ["MU_WITHIN", "calibrated_mu", "check_mu_calibration", "fit_mu_calibration"]

MU_WITHIN = 0.6  # the validation fraction within μ the calibration is set to
_SIGMA_FLOOR = 1e-6
_SCALE_FLOOR = 1e-12


def _sigma(base_var: np.ndarray) -> np.ndarray:
    var = np.asarray(base_var, dtype=np.float64)
    return np.maximum(np.sqrt(np.maximum(var, 0.0)), _SIGMA_FLOOR)


def fit_mu_calibration(
    mu: np.ndarray,
    base_var: np.ndarray,
    err: np.ndarray,
    within: float = MU_WITHIN,
    fitted_on: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The calibration of validation windows: μ (n, 12), the base filter's variances (n, 12)
    and the absolute errors ``|x̄ − x|`` (n, 12) at each window's last tick.

    Returns:
        ``{"a": 12 floats, "b": 12 floats, "within", "fitted_on"}`` (plain values, as a
        checkpoint stores them); ``fitted_on`` gets ``n_windows`` and the fraction of these
        windows' errors within the calibrated μ per component (``within_fitted``).

    Raises:
        ValueError: ``within`` outside (0, 1), shapes other than (n ≥ 2, 12), fewer than 2
            windows with finite values.
    """
    q = float(within)
    if not 0.0 < q < 1.0:
        raise ValueError(f"mu calibration within: expected a number in (0, 1), got {within!r}")
    mu = np.asarray(mu, dtype=np.float64)
    err = np.asarray(err, dtype=np.float64)
    var = np.asarray(base_var, dtype=np.float64)
    if mu.ndim != 2 or mu.shape[1] != 12 or var.shape != mu.shape or err.shape != mu.shape:
        raise ValueError(
            f"fit_mu_calibration: expected μ, variances and errors of shape (n, 12), got "
            f"{mu.shape}, {var.shape} and {err.shape}"
        )
    ok = np.isfinite(mu).all(1) & np.isfinite(var).all(1) & np.isfinite(err).all(1)
    if ok.sum() < 2:
        raise ValueError("fit_mu_calibration: fewer than 2 windows with finite μ, σ and error")
    mu, sig, err = mu[ok], _sigma(var[ok]), np.abs(err[ok])
    a, b, inside = np.zeros(12), np.zeros(12), np.zeros(12)
    for j in range(12):
        cols = np.stack([mu[:, j], sig[:, j]], axis=1)
        norms = np.maximum(np.linalg.norm(cols, axis=0), _SCALE_FLOOR)  # conditioning only
        coef, _ = nnls(cols / norms, err[:, j])
        aj, bj = coef / norms
        if aj + bj <= 0.0:  # no fit (e.g. all errors zero): μ alone
            aj, bj = 1.0, 0.0
        pred = np.maximum(aj * mu[:, j] + bj * sig[:, j], _SCALE_FLOOR)
        k = float(np.quantile(err[:, j] / pred, q))
        k = k if k > _SCALE_FLOOR else 1.0
        a[j], b[j] = k * aj, k * bj
        inside[j] = float(np.mean(err[:, j] <= a[j] * mu[:, j] + b[j] * sig[:, j]))
    return {
        "a": [float(v) for v in a],
        "b": [float(v) for v in b],
        "within": q,
        "fitted_on": {
            **(fitted_on or {}),
            "n_windows": int(ok.sum()),
            "within_fitted": [float(v) for v in inside],
        },
    }


def check_mu_calibration(cal: Any, where: str = "mu_calibration") -> dict[str, Any]:
    """``cal`` if it is a calibration :func:`fit_mu_calibration` returns (12 non-negative finite
    ``a`` and ``b``), else a ``ValueError`` that says what is wrong."""
    if not isinstance(cal, dict):
        raise ValueError(f"{where}: expected a dict with 'a' and 'b', got {type(cal).__name__}")
    for key in ("a", "b"):
        v = np.asarray(cal.get(key, []), dtype=np.float64)
        if v.shape != (12,) or not np.isfinite(v).all() or (v < 0).any():
            raise ValueError(f"{where}: {key!r}: expected 12 non-negative finite numbers")
    return cal


def calibrated_mu(cal: dict[str, Any], mu: np.ndarray, base_var: np.ndarray) -> np.ndarray:
    """``A μ + B σ`` (…, 12) from μ (…, 12) and the base filter's variances (…, 12)."""
    a = np.asarray(cal["a"], dtype=np.float64)
    b = np.asarray(cal["b"], dtype=np.float64)
    return a * np.asarray(mu, dtype=np.float64) + b * _sigma(base_var)
