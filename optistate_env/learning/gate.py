"""The μ gate: when to trust the base filter over the GRU, from the GRU's own μ.

Per tick, the GRU gives x̄ and μ (12,), its predicted |x̄ − x|, and the base filter its
covariance P. The gate's per-component *ratio* is

- ``score="ratio"`` (default): ``r_j = μ_j / σ_j``, σ_j = sqrt(P_jj) the base filter's own
  standard deviation (floored at 1e-6): how the GRU's expected error compares with the error the
  filter claims for itself;
- ``score="mu"``: ``r_j = μ_j`` (physical units).

The tick's *score* is ``s = max_j r_j / scale_j``, ``scale_j`` the median of r_j over the
training windows (so no one component's units decide), and the gate passes the base filter's
estimate (and covariance) instead of x̄ when ``s > threshold``. The threshold is the
``quantile`` (default 0.99) of s over the training split's windows (:func:`fit_gate`, run by the
trainer, stored in the checkpoint under ``gate``): by construction about 1 − quantile of the
training ticks gate. Held-out μ is larger than training μ (the GRU fits its training
trajectories more tightly than it predicts new ones, docs/learning.md), so new data gates more
often; that is the point, and the estimator counts it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["GATE_SCORES", "fit_gate", "gate_ratio", "gate_score"]

GATE_SCORES = ("ratio", "mu")
_SIGMA_FLOOR = 1e-6
_SCALE_FLOOR = 1e-12


def _check_score(score: Any) -> str:
    if score not in GATE_SCORES:
        raise ValueError(f"gate score: expected one of {GATE_SCORES}, got {score!r}")
    return score


def gate_ratio(mu: np.ndarray, base_var: np.ndarray, score: str = "ratio") -> np.ndarray:
    """Per-component ratios r (..., 12) from μ (..., 12) and the base filter's variances
    (..., 12) (the diagonal of P)."""
    mu = np.asarray(mu, dtype=np.float64)
    if _check_score(score) == "mu":
        return mu
    var = np.asarray(base_var, dtype=np.float64)
    return mu / np.maximum(np.sqrt(np.maximum(var, 0.0)), _SIGMA_FLOOR)


def gate_score(
    mu: np.ndarray, base_var: np.ndarray, score: str, scale: np.ndarray | list[float]
) -> np.ndarray:
    """The score s (...,) = max_j r_j / scale_j (nan where an r_j is nan)."""
    r = gate_ratio(mu, base_var, score) / np.asarray(scale, dtype=np.float64)
    return np.max(r, axis=-1)


def fit_gate(
    mu: np.ndarray,
    base_var: np.ndarray,
    score: str = "ratio",
    quantile: float = 0.99,
    fitted_on: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The gate of training windows: μ (n, 12) and the base filter's variances (n, 12) at each
    window's last tick, **training split only** (the caller selects them).

    Returns:
        ``{"score", "quantile", "scale" (12 floats), "threshold", "fitted_on"}`` (plain values,
        as a checkpoint stores them); ``fitted_on`` gets ``n_windows`` and
        ``gated_fraction`` (of these windows, about 1 − quantile).

    Raises:
        ValueError: an unknown score, a quantile outside (0, 1), fewer than 2 windows, or
            shapes other than (n, 12).
    """
    _check_score(score)
    q = float(quantile)
    if not 0.0 < q < 1.0:
        raise ValueError(f"gate quantile: expected a number in (0, 1), got {quantile!r}")
    mu = np.asarray(mu, dtype=np.float64)
    var = np.asarray(base_var, dtype=np.float64)
    if mu.ndim != 2 or mu.shape[1] != 12 or var.shape != mu.shape or len(mu) < 2:
        raise ValueError(
            f"fit_gate: expected μ and variances of shape (n ≥ 2, 12), got {mu.shape} and "
            f"{var.shape}"
        )
    r = gate_ratio(mu, var, score)
    ok = np.isfinite(r).all(axis=1)
    if ok.sum() < 2:
        raise ValueError("fit_gate: fewer than 2 windows with a finite μ and variance")
    r = r[ok]
    scale = np.median(r, axis=0)
    scale = np.where(scale > _SCALE_FLOOR, scale, 1.0)
    s = np.max(r / scale, axis=1)
    threshold = float(np.quantile(s, q))
    return {
        "score": score,
        "quantile": q,
        "scale": [float(v) for v in scale],
        "threshold": threshold,
        "fitted_on": {
            **(fitted_on or {}),
            "n_windows": len(s),
            "gated_fraction": float(np.mean(s > threshold)),
        },
    }
