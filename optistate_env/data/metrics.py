"""Windows of a dataset split for the GRU, batched prediction, and held-out metrics.

Metrics compare like with like: the KF estimate x̂ (``features[:, :12]``) and the GRU's x̄ at the
same ticks (the last tick of every full window of the split), against ``true_state``; angle
errors are wrapped to (−π, π] (DESIGN §3).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from optistate_env.data.dataset import Dataset
from optistate_env.data.loaders import window_starts
from optistate_env.learning.gru import GRUConfig, GRUEstimator
from optistate_env.metrics import per_component, rmse, state_error

__all__ = [
    "LATENT_KEY",
    "error_autocorrelation",
    "heldout_metrics",
    "mu_oracle",
    "mu_spearman",
    "predict_windows",
    "split_windows",
    "with_latents",
]

LATENT_KEY = "depth_latent"


def with_latents(ds: Dataset, cfg: GRUConfig) -> Dataset:
    """The dataset with a per-tick ``depth_latent`` column for vision variants (the tick's latest
    frame latent); unchanged for ``no_vision``.

    Raises:
        ValueError: a vision variant on a dataset without latents ("encode it first").
    """
    if not cfg.uses_vision:
        return ds
    if ds.latents is None:
        raise ValueError(
            f"model.variant={cfg.variant!r} uses depth latents, but dataset {ds.root} has none: "
            "encode it first (optistate encode dataset=... checkpoint=...), or train "
            "model.variant=no_vision"
        )
    lat = ds.tick_latents()
    if lat.shape[1] != cfg.latent_dim:
        raise ValueError(
            f"dataset latents have dimension {lat.shape[1]}, model.latent_dim is {cfg.latent_dim}"
        )
    ticks = ds.ticks.to_tensordict()
    ticks[LATENT_KEY] = lat.to(torch.float32)
    return dataclasses.replace(ds, ticks=ticks)


def split_rows(ds: Dataset, ids: list[int]) -> TensorDict:
    """The tick rows (in memory) of the trajectories ``ids``."""
    mask = torch.isin(ds.ticks["traj_id"], torch.tensor(ids, dtype=torch.int64))
    return ds.ticks[mask].to_tensordict()


def split_windows(
    ticks: TensorDict, window: int, max_windows: int | None = None, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Every full window of ``ticks`` (or ``max_windows`` of them, evenly spaced):
    ``features`` (n, N, 58), ``depth_latent`` (n, N, D) when present, ``truth`` (n, 12),
    ``terrain`` (n,) and, where the ticks have it, ``kf_cov`` (n, 12) (the base filter's
    variances) at each window's last tick."""
    starts = window_starts(ticks["traj_id"], window)
    if max_windows is not None and len(starts) > max_windows:
        starts = starts[torch.linspace(0, len(starts) - 1, max_windows).long()]
    idx = starts[:, None] + torch.arange(window)
    out = {
        "features": ticks["features"][idx].to(torch.float32),
        "truth": ticks["true_state"][idx[:, -1]].to(torch.float64),
        "terrain": ticks["terrain"][idx[:, -1]],
    }
    if "kf_cov" in ticks.keys():
        out["kf_cov"] = ticks["kf_cov"][idx[:, -1]]
    if LATENT_KEY in ticks.keys():
        out[LATENT_KEY] = ticks[LATENT_KEY][idx]
    return out


@torch.no_grad()
def predict_windows(
    model: GRUEstimator, windows: dict[str, torch.Tensor], batch: int = 4096
) -> tuple[torch.Tensor, torch.Tensor]:
    """x̄, μ (n, 12) for every window (model in eval mode during the call)."""
    was = model.training
    model.eval()
    xs, mus = [], []
    n = windows["features"].shape[0]
    for s in range(0, n, batch):
        lat = windows.get(LATENT_KEY)
        x, m = model(
            windows["features"][s : s + batch], None if lat is None else lat[s : s + batch]
        )
        xs.append(x)
        mus.append(m)
    model.train(was)
    empty = torch.zeros(0, 12)
    return (torch.cat(xs) if xs else empty), (torch.cat(mus) if mus else empty)


def mu_spearman(mu: np.ndarray, abs_err: np.ndarray) -> list[float]:
    """Spearman rank correlation of μ with |x̄ − x| per component (both (T, 12)). A constant μ
    ranks nothing and scores 0 (so it cannot drop out of a mean); a constant error leaves
    nothing to rank and gives nan."""
    from scipy.stats import spearmanr

    rho = []
    for j in range(mu.shape[1]):
        if np.ptp(abs_err[:, j]) == 0.0:
            rho.append(float("nan"))
        elif np.ptp(mu[:, j]) == 0.0:
            rho.append(0.0)
        else:
            r = spearmanr(mu[:, j], abs_err[:, j]).statistic
            rho.append(float(r) if np.isfinite(r) else float("nan"))
    return rho


def _runs(traj_id: np.ndarray) -> list[slice]:
    """The contiguous runs of equal ``traj_id`` (each trajectory's ticks, in order)."""
    traj_id = np.asarray(traj_id)
    cut = np.flatnonzero(traj_id[1:] != traj_id[:-1]) + 1
    edges = [0, *cut.tolist(), len(traj_id)]
    return [slice(a, b) for a, b in itertools.pairwise(edges) if b > a]


def mu_oracle(err: np.ndarray, traj_id: np.ndarray, half_width: int = 50) -> np.ndarray:
    """The μ of an oracle that knows the true local error level but not the tick's own error:
    √(2/π) · the RMS of the errors ``err`` (T, 12) over the ticks within ``half_width`` of t in
    t's trajectory (``traj_id`` (T,), each trajectory's ticks contiguous and in order), t itself
    left out. √(2/π)·σ is E|e| of a zero-mean Gaussian error of level σ, so ~57 % of errors lie
    within it where the errors are Gaussian.

    Where the errors are white (no correlation from tick to tick, e.g. the angular rates' gyro
    noise), the neighbours say nothing of the tick's own error beyond its level, and no μ
    computed without the truth ranks the errors better than this one (up to the level's
    estimation noise): it is the bound of the Spearman target. Where they are correlated (the
    positions' drift), the neighbours carry the tick's own error and the oracle is no bound:
    :func:`error_autocorrelation` tells the two apart.

    Raises:
        ValueError: shapes that differ, or ``half_width`` < 1.
    """
    err = np.asarray(err, dtype=np.float64)
    traj_id = np.asarray(traj_id)
    if err.ndim != 2 or traj_id.shape != (err.shape[0],):
        raise ValueError(
            f"mu_oracle: expected err (T, n) and traj_id (T,), got {err.shape} and {traj_id.shape}"
        )
    if int(half_width) < 1:
        raise ValueError(f"mu_oracle: expected half_width >= 1 tick, got {half_width}")
    k = int(half_width)
    out = np.full(err.shape, np.nan)
    for run in _runs(traj_id):
        e2 = err[run] ** 2
        n = e2.shape[0]
        if n < 2:
            continue
        c = np.vstack([np.zeros((1, e2.shape[1])), np.cumsum(e2, axis=0)])
        t = np.arange(n)
        lo, hi = np.maximum(t - k, 0), np.minimum(t + k + 1, n)
        total = c[hi] - c[lo] - e2  # the window's sum, the tick itself out
        count = (hi - lo - 1)[:, None]
        out[run] = np.sqrt(2.0 / np.pi) * np.sqrt(total / count)
    return out


def error_autocorrelation(err: np.ndarray, traj_id: np.ndarray, lag: int = 1) -> np.ndarray:
    """Per component (n,), the correlation of each error with the one ``lag`` ticks later in the
    same trajectory (``err`` (T, n), ``traj_id`` as in :func:`mu_oracle`): ~0 for white errors,
    ~1 for drift. nan for a component with no variation or no pair."""
    err = np.asarray(err, dtype=np.float64)
    a, b = [], []
    for run in _runs(traj_id):
        e = err[run]
        if e.shape[0] > lag:
            a.append(e[:-lag])
            b.append(e[lag:])
    if not a:
        return np.full(err.shape[1], np.nan)
    x, y = np.concatenate(a), np.concatenate(b)
    x, y = x - x.mean(axis=0), y - y.mean(axis=0)
    den = np.sqrt((x**2).sum(axis=0) * (y**2).sum(axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (x * y).sum(axis=0) / den, np.nan)


def heldout_metrics(
    xbar: np.ndarray, mu: np.ndarray, kf: np.ndarray, truth: np.ndarray
) -> dict[str, Any]:
    """Per-component RMSE of the KF and the GRU, percent improvement of the GRU over the KF,
    the Spearman correlation of μ with |x̄ − x| (:func:`mu_spearman`) and the fraction
    of ticks with |x̄ − x| ≤ μ per component; ``mean`` over components (nan ones left out)."""
    e_gru, e_kf = state_error(xbar, truth), state_error(kf, truth)
    r_gru, r_kf = rmse(e_gru), rmse(e_kf)
    improve = 100.0 * (r_kf - r_gru) / np.maximum(r_kf, 1e-12)
    mu = np.asarray(mu, dtype=np.float64)
    rho = mu_spearman(mu, np.abs(e_gru))

    return {
        "n": len(truth),
        "rmse_kf": per_component(r_kf),
        "rmse_gru": per_component(r_gru),
        "improvement_pct": {
            **per_component(improve),
            "of_mean_rmse": float(100 * (r_kf.mean() - r_gru.mean()) / max(r_kf.mean(), 1e-12)),
        },
        "spearman_mu_abs_error": per_component(rho),
        "within_mu": per_component(np.mean(np.abs(e_gru) <= mu, axis=0)),
    }
