"""Held-out evaluation of the learned estimators (paper Fig. 4 and Fig. 5).

On the held-out trajectories (one per terrain, :func:`split_trajectories`), at the last tick of
every full window: the OptiState KF (``features[:, :12]``), the baseline KF (``baseline_state``)
and each GRU checkpoint (x̄, μ), against ``true_state``. Angle errors are wrapped.

``heldout.json`` keys (stable)::

    {"rmse": {estimator: {terrain | "all": {component: rmse, "mean": ...}}},
     "improvement_over_kf_pct": {estimator: {component: %, "mean": %, "of_mean_rmse": %}},
     "improvement_over_baseline_pct": {...},
     "mu": {gru estimator: {"spearman": {component: rho, "mean": ...},
                            "within_mu": {component: fraction, "mean": ...}}},
     "ticks": {terrain: n}}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from optistate_env.data.dataset import open_dataset
from optistate_env.data.loaders import split_trajectories, window_starts
from optistate_env.estimation.noise import STATE_NAMES
from optistate_env.rotations import wrap_angle

__all__ = ["evaluate_heldout", "plot_bars", "plot_mu_band", "plot_timeseries"]


def _wrapped(e: np.ndarray) -> np.ndarray:
    e = np.array(e, dtype=np.float64)
    e[..., :3] = wrap_angle(e[..., :3])
    return e


def _named(v: np.ndarray) -> dict[str, float]:
    d = {n: float(x) for n, x in zip(STATE_NAMES, v, strict=True)}
    d["mean"] = float(np.nanmean(v))
    return d


def _rmse(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(_wrapped(est - truth) ** 2, axis=0))


def evaluate_heldout(
    dataset: str | Path,
    checkpoints: dict[str, str],
    out: str | Path,
    seed: int = 0,
    window: int = 10,
) -> dict[str, Any]:
    """Evaluate every checkpoint (name → GRU checkpoint path) with the KF and the baseline on the
    held-out split; writes ``heldout.json`` and the plots into ``out``; returns the metrics."""
    from optistate_env.learning.metrics import mu_spearman
    from optistate_env.learning.policy import LearnedEstimator

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = open_dataset(dataset)
    _, test_ids = split_trajectories(ds, test_per_terrain=1, seed=seed)
    if not test_ids:
        raise ValueError(f"dataset {dataset}: no held-out trajectory (each terrain needs two)")
    mask = torch.isin(ds.ticks["traj_id"], torch.tensor(test_ids))
    ticks = ds.ticks[mask].to_tensordict()
    lat_all = ds.tick_latents()[mask] if ds.latents is not None else None
    starts = window_starts(ticks["traj_id"], window)
    idx = starts[:, None] + torch.arange(window)
    last = idx[:, -1]
    feats = ticks["features"][idx].numpy()
    truth = ticks["true_state"][last].numpy()
    names = ds.meta["terrains"]
    terrain = np.array([names[int(t)] for t in ticks["terrain"][last]])
    est: dict[str, np.ndarray] = {"kf": ticks["features"][last, :12].numpy().astype(np.float64)}
    if "baseline_state" in ticks.keys():
        est["baseline_kf"] = ticks["baseline_state"][last].numpy()
    mus: dict[str, np.ndarray] = {}
    for name, path in checkpoints.items():
        model = LearnedEstimator.load(path)
        lat = None
        if model.config.uses_vision:
            if lat_all is None:
                raise ValueError(f"{name}: a vision GRU needs latents: encode the dataset first")
            lat = lat_all[idx].numpy()
        est[name], mus[name] = model.estimate(feats, lat)

    metrics: dict[str, Any] = {
        "rmse": {},
        "improvement_over_kf_pct": {},
        "improvement_over_baseline_pct": {},
        "mu": {},
        "ticks": {t: int((terrain == t).sum()) for t in np.unique(terrain)},
    }
    for name, x in est.items():
        by = {t: _named(_rmse(x[terrain == t], truth[terrain == t])) for t in np.unique(terrain)}
        by["all"] = _named(_rmse(x, truth))
        metrics["rmse"][name] = by
    for ref, key in (
        ("kf", "improvement_over_kf_pct"),
        ("baseline_kf", "improvement_over_baseline_pct"),
    ):
        if ref not in est:
            continue
        r_ref = _rmse(est[ref], truth)
        for name, x in est.items():
            if name == ref:
                continue
            r = _rmse(x, truth)
            d = _named(100.0 * (r_ref - r) / np.maximum(r_ref, 1e-12))
            d["of_mean_rmse"] = float(100.0 * (r_ref.mean() - r.mean()) / max(r_ref.mean(), 1e-12))
            metrics[key][name] = d
    for name, mu in mus.items():
        err = np.abs(_wrapped(est[name] - truth))
        metrics["mu"][name] = {
            "spearman": _named(np.array(mu_spearman(mu, err))),
            "within_mu": _named(np.mean(err <= mu, axis=0)),
        }
    (out / "heldout.json").write_text(json.dumps(metrics, indent=1))
    t_axis = np.arange(len(truth)) * 0.005
    plots = [
        plot_timeseries(out / "heldout_estimates.png", t_axis, truth, est, terrain),
        plot_bars(out / "heldout_rmse.png", metrics["rmse"]),
    ]
    if mus:
        first = next(iter(mus))
        plots.append(
            plot_mu_band(
                out / "heldout_mu.png",
                t_axis,
                truth,
                est[first],
                mus[first],
                component=9,
                name=first,
            )
        )
    metrics["plots"] = [p.name for p in plots]
    return metrics


def _plt():
    from optistate_env.plotting import pyplot

    return pyplot()


def plot_timeseries(path: Path, t, truth, est: dict[str, np.ndarray], terrain) -> Path:
    """Fig. 4A: every estimator and the truth over the held-out trajectories, 12 components."""
    plt = _plt()
    fig, axes = plt.subplots(4, 3, figsize=(14, 10), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t, truth[:, j], "k", lw=1.2, label="truth")
        for name, x in est.items():
            ax.plot(t, x[:, j], lw=0.7, label=name)
        ax.set_title(STATE_NAMES[j], fontsize=9)
        edges = np.flatnonzero(terrain[1:] != terrain[:-1])
        for e in edges:
            ax.axvline(t[e], color="grey", lw=0.5, ls="--")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("held-out trajectories (" + " | ".join(dict.fromkeys(terrain)) + ")")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plot_bars(path: Path, rmse: dict[str, dict[str, dict[str, float]]]) -> Path:
    """Fig. 4B: RMSE per component (all held-out ticks) for every estimator."""
    plt = _plt()
    names = list(rmse)
    width = 0.8 / len(names)
    fig, ax = plt.subplots(figsize=(14, 4))
    xs = np.arange(12)
    for i, n in enumerate(names):
        ax.bar(xs + i * width, [rmse[n]["all"][c] for c in STATE_NAMES], width, label=n)
    ax.set_xticks(xs + 0.4 - width / 2, STATE_NAMES, rotation=30)
    ax.set_yscale("log")
    ax.set_ylabel("RMSE (rad, m, rad/s, m/s)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plot_mu_band(path: Path, t, truth, xbar, mu, component: int, name: str) -> Path:
    """Fig. 5: x̄ ± μ on one component against the truth."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(12, 3.5))
    ax.fill_between(
        t,
        xbar[:, component] - mu[:, component],
        xbar[:, component] + mu[:, component],
        alpha=0.3,
        label="x̄ ± μ",
    )
    ax.plot(t, xbar[:, component], lw=0.8, label=f"{name} x̄")
    ax.plot(t, truth[:, component], "k", lw=0.8, label="truth")
    ax.set_title(f"{STATE_NAMES[component]}: predicted error band")
    ax.set_xlabel("time (s), held-out trajectories concatenated")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
