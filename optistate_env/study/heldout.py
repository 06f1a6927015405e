"""Held-out evaluation of the estimators (paper Fig. 4 and Fig. 5).

On the held-out trajectories (one per terrain, :func:`split_trajectories`), at the last tick of
every full window (the longest of ``window`` and the GRUs' own windows, so that every estimator
is scored on the same ticks), against ``true_state`` (angle errors wrapped): ``optistate_kf``
(the stored ``features[:, :12]``; replayed where the data was collected with another filter,
whose name then labels the stored x̂), ``linear_kf`` (the stored ``baseline_state``, when
collected), each GRU instance (x̄ and μ of its checkpoint, μ calibrated where the checkpoint
has a calibration, on windows over its base filter, ``model.base``: the stored windows where
the trajectory was collected with that filter, else windows rebuilt over it,
:func:`~optistate_env.data.rebase.base_features`, on the same ticks) and any other estimator
instance of the registry (:mod:`optistate_env.estimators`, plugins included), replayed on each
held-out trajectory's recorded float64 inputs
(:meth:`~optistate_env.data.dataset.Dataset.recording`,
:func:`~optistate_env.estimation.recording.replay`; a replay equals the filter run live).
Tables and keys use the instances' labels.

``heldout.json`` keys (stable)::

    {"rmse": {label: {terrain | "all": {component: rmse, "mean": ...}}},
     "improvement_over_kf_pct": {label: {component: %, "mean": %, "of_mean_rmse": %}},
     "improvement_over_baseline_pct": {...},
     "mu": {gru label: {"spearman": {component: rho, "mean": ...},
                        "within_mu": {component: fraction, "mean": ...}}},
     "mu_raw": {gru label: the same for the network's μ, before the checkpoint's calibration},
     "mu_oracle": {gru label: the same for the oracle of the true local error level
                   (:func:`~optistate_env.data.metrics.mu_oracle`, ±ORACLE_HALF_WIDTH ticks),
                   and "lag1_autocorr": {component: the errors' lag-1 autocorrelation, ...}},
     "base": {gru label: the base filter its windows' x̂ came from},
     "trajectory": {label: {terrain | "all": {"ate_m", "rpe_1m", "drift_h_pct",
                                              "vel_rmse", "trajectories"}}},
     "ticks": {terrain: n}}

``trajectory``: :func:`~optistate_env.metrics.trajectory_metrics` of each held-out trajectory
on the same ticks (from its first full window on), ``vel_rmse`` the mean of the three linear
velocities' RMSE, averaged over a terrain's trajectories (``all``: over every trajectory; nan
measures, e.g. no 1 m segment, left out of the mean).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from optistate_env import estimators as registry
from optistate_env.conventions import STATE_NAMES
from optistate_env.data.dataset import Dataset, open_dataset
from optistate_env.data.loaders import split_trajectories, window_starts
from optistate_env.data.metrics import error_autocorrelation, mu_oracle, mu_spearman
from optistate_env.data.rebase import base_features, stored_base
from optistate_env.estimation.recording import replay
from optistate_env.estimators import EstimatorSpec, parse_specs
from optistate_env.learning.checkpoint import load_checkpoint
from optistate_env.learning.gru import GRUConfig
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.learning.smoothing import check_tau, smooth_positions
from optistate_env.metrics import per_component, state_error, state_rmse, trajectory_metrics
from optistate_env.robots.robot import load_robot

__all__ = [
    "ORACLE_HALF_WIDTH",
    "evaluate_heldout",
    "features_over",
    "plot_bars",
    "plot_mu_band",
    "plot_timeseries",
]

ORACLE_HALF_WIDTH = 50  # ticks (0.25 s at 200 Hz): the μ oracle's window on either side


def _replayed(ds: Dataset, ticks: Any, specs: list[EstimatorSpec]) -> dict[str, np.ndarray]:
    """Estimates (n_ticks, 12) of ``specs`` on the held-out ``ticks``: each estimator replays
    each held-out trajectory's recorded inputs from its first tick (its first true state, as
    the env's filter starts)."""
    out = {s.label: np.full((len(ticks["traj_id"]), 12), np.nan) for s in specs}
    robots: dict[Any, Any] = {}
    for tid in torch.unique(ticks["traj_id"]).tolist():
        rows = torch.nonzero(ticks["traj_id"] == tid).squeeze(1).numpy()
        steps = ticks["step"][rows].numpy()
        rec = ds.recording(tid)
        path = (ds.meta["settings"].get(rec.meta["settings_key"]) or {}).get("robot")
        if path not in robots:  # the robot it was collected with (None: the built-in one)
            robots[path] = load_robot(path)
        robot = robots[path]
        for spec in specs:
            est = spec.make(robot)
            registry.attach_truth(est, iter(rec["true_state"]).__next__)
            out[spec.label][rows] = replay(rec, est)[steps]
    return out


def features_over(
    ds: Dataset, ticks: Any, base: str, with_cov: bool = False
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """The feature rows (n_ticks, 58) of ``ticks`` (whole trajectories of ``ds``, in its tick
    order) with x̂ from the filter ``base``: a trajectory collected with ``base`` keeps its
    stored rows, the others are rebuilt over it
    (:func:`~optistate_env.data.rebase.base_features`; columns 12: checked equal).
    ``with_cov``: also ``base``'s variances (n_ticks, 12), as ``kf_cov`` stores them."""
    feats = ticks["features"].clone()
    cov = ticks["kf_cov"].clone() if with_cov else None
    ids = [int(t) for t in torch.unique(ticks["traj_id"]).tolist()]
    todo = [t for t in ids if stored_base(ds, t) != base]
    for tid, (f, c) in base_features(ds, base, todo).items():
        sel = ticks["traj_id"] == tid
        feats[sel] = f  # whole trajectories, in the dataset's tick order
        if cov is not None:
            cov[sel] = c
    return (feats, cov) if with_cov else feats


def evaluate_heldout(
    dataset: str | Path,
    checkpoints: dict[str, str] | None,
    out: str | Path,
    seed: int = 0,
    window: int = 10,
    estimators: Any = None,
    split: str = "heldout",
    position_tau: float = 0.0,
) -> dict[str, Any]:
    """Score estimator instances on the held-out split; writes ``heldout.json`` and the plots
    into ``out``; returns the metrics.

    ``checkpoints``: label → GRU checkpoint path (each a ``gru`` instance). ``estimators``:
    more instances (:func:`~optistate_env.estimators.parse_specs`: a ``gru`` one with its
    ``checkpoint`` option, any other registered estimator). ``optistate_kf`` and ``linear_kf``
    (when the dataset stores ``baseline_state``) are always scored, from the stored columns.
    ``split``: ``"heldout"`` (the held-out trajectories, one per terrain, of the split of
    ``seed``) or ``"all"`` (every trajectory of the dataset, e.g. one collected for scoring).
    A GRU checkpoint reads windows over its own base filter (``model.base``), on the same
    ticks and against the same truth as the others; the filters' rows are unchanged.
    ``position_tau`` (s): the ``checkpoints``' position corrections low-passed with that time
    constant (:mod:`~optistate_env.learning.smoothing`; 0: none); a ``gru`` instance of
    ``estimators`` takes its own option ``position_tau=``.
    """
    tau = check_tau(position_tau)
    specs = [
        EstimatorSpec("gru", label, {"checkpoint": path, **({"position_tau": tau} if tau else {})})
        for label, path in (checkpoints or {}).items()
    ]
    specs = parse_specs([*specs, *parse_specs(estimators)])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if split not in ("heldout", "all"):
        raise ValueError(f"split: expected 'heldout' or 'all', got {split!r}")
    ds = open_dataset(dataset)
    if split == "all":
        test_ids = ds.trajectory_ids().tolist()
    else:
        _, test_ids = split_trajectories(ds, test_per_terrain=1, seed=seed)
    if not test_ids:
        raise ValueError(
            f"dataset {dataset}: no held-out trajectory (each terrain needs two; split=all "
            "scores every trajectory)"
        )
    mask = torch.isin(ds.ticks["traj_id"], torch.tensor(test_ids))
    ticks = ds.ticks[mask].to_tensordict()
    lat_all = ds.tick_latents()[mask] if ds.latents is not None else None
    docs = {  # each GRU's checkpoint, read once: its window sets the ticks every one is scored on
        spec.label: load_checkpoint(spec.options["checkpoint"])
        for spec in specs
        if spec.name == "gru" and spec.options.get("checkpoint")
    }
    windows = [int(GRUConfig.from_dict(d["model_config"]).window) for d in docs.values()]
    span = max([int(window), *windows])  # the longest window: every estimator on its last ticks
    last = window_starts(ticks["traj_id"], span) + span - 1
    feats: dict[str, torch.Tensor] = {}  # every tick's feature row over each GRU's base
    covs: dict[str, torch.Tensor] = {}  # and that base's variances
    truth = ticks["true_state"][last].numpy()
    names = ds.meta["terrains"]
    terrain = np.array([names[int(t)] for t in ticks["terrain"][last]])
    # the stored x̂ is the collection env's filter's (optistate_kf unless it ran another,
    # collect's estimator=): labelled by it where every scored trajectory has the same one
    kf_names = {stored_base(ds, t) for t in test_ids}
    stored = {}
    if len(kf_names) == 1:
        stored[kf_names.pop()] = ticks["features"][last, :12].numpy().astype(np.float64)
    if "optistate_kf" not in stored and not any(s.label == "optistate_kf" for s in specs):
        specs.append(EstimatorSpec("optistate_kf"))  # always scored: replayed where not stored
    if "baseline_state" in ticks.keys():
        stored["linear_kf"] = ticks["baseline_state"][last].numpy()
    est: dict[str, np.ndarray] = dict(stored)
    mus: dict[str, np.ndarray] = {}  # the reported μ (calibrated where the checkpoint is)
    mus_raw: dict[str, np.ndarray] = {}  # the network's μ
    bases: dict[str, str] = {}
    again = []
    for spec in specs:
        if spec.name in stored and not spec.options:  # the stored estimate, maybe relabelled
            est[spec.label] = stored[spec.name]
            continue
        if spec.label in stored:
            raise ValueError(
                f"estimator label {spec.label!r}: taken by the stored estimate of that name"
            )
        if spec.name == "gru":
            if not spec.options.get("checkpoint"):
                raise ValueError(
                    f"estimator {spec.label!r} (gru): expected its checkpoint=PATH option"
                )
            doc = docs[spec.label]
            base = GRUConfig.from_dict(doc["model_config"]).base
            model = LearnedEstimator.load(doc, base)
            bases[spec.label] = base
            if base not in feats:
                feats[base], covs[base] = features_over(ds, ticks, base, with_cov=True)
            w = int(model.config.window)
            idx = last[:, None] - (w - 1) + torch.arange(w)  # its windows, ending on those ticks
            lat = None
            if model.config.uses_vision:
                if lat_all is None:
                    raise ValueError(
                        f"{spec.label}: a vision GRU needs latents: encode the dataset first"
                    )
                lat = lat_all[idx].numpy()
            est[spec.label], mus_raw[spec.label] = model.estimate(feats[base][idx].numpy(), lat)
            mus[spec.label] = model.calibrate(mus_raw[spec.label], covs[base][last].numpy())
            smoothing = check_tau(
                spec.options.get("position_tau", 0.0), f"{spec.label}: position_tau"
            )
            if smoothing:  # per trajectory, ticks in order
                xhat = feats[base][last, :12].numpy().astype(np.float64)
                traj = ticks["traj_id"][last].numpy()
                for tid in np.unique(traj):
                    sel = traj == tid
                    est[spec.label][sel] = smooth_positions(est[spec.label][sel], xhat[sel],
                                                            smoothing)  # fmt: skip
        elif spec.name == "truth":
            est[spec.label] = truth.astype(np.float64)
        else:
            again.append(spec)
    if again:
        for label, x in _replayed(ds, ticks, again).items():
            est[label] = x[last.numpy()]

    metrics: dict[str, Any] = {
        "rmse": {},
        "improvement_over_kf_pct": {},
        "improvement_over_baseline_pct": {},
        "mu": {},
        "base": bases,
        "ticks": {t: int((terrain == t).sum()) for t in np.unique(terrain)},
    }
    for name, x in est.items():
        by = {
            t: per_component(state_rmse(x[terrain == t], truth[terrain == t]))
            for t in np.unique(terrain)
        }
        by["all"] = per_component(state_rmse(x, truth))
        metrics["rmse"][name] = by
    for ref, key in (
        ("optistate_kf", "improvement_over_kf_pct"),
        ("linear_kf", "improvement_over_baseline_pct"),
    ):
        if ref not in est:
            continue
        r_ref = state_rmse(est[ref], truth)
        for name, x in est.items():
            if name == ref:
                continue
            r = state_rmse(x, truth)
            d = per_component(100.0 * (r_ref - r) / np.maximum(r_ref, 1e-12))
            d["of_mean_rmse"] = float(100.0 * (r_ref.mean() - r.mean()) / max(r_ref.mean(), 1e-12))
            metrics[key][name] = d
    metrics["trajectory"] = _trajectory_table(
        est, truth, ticks["time"][last].numpy(), ticks["traj_id"][last].numpy(), terrain
    )
    metrics["mu_raw"] = {}
    for key, table in (("mu", mus), ("mu_raw", mus_raw)):
        for name, mu in table.items():
            err = np.abs(state_error(est[name], truth))
            metrics[key][name] = {
                "spearman": per_component(np.array(mu_spearman(mu, err))),
                "within_mu": per_component(np.mean(err <= mu, axis=0)),
            }
    metrics["mu_oracle"] = {}
    traj_last = ticks["traj_id"][last].numpy()
    for name in mus:  # the bound: what knowing the true local error level ranks
        e = state_error(est[name], truth)
        mu_o = mu_oracle(e, traj_last, ORACLE_HALF_WIDTH)
        metrics["mu_oracle"][name] = {
            "spearman": per_component(np.array(mu_spearman(mu_o, np.abs(e)))),
            "within_mu": per_component(np.mean(np.abs(e) <= mu_o, axis=0)),
            "lag1_autocorr": per_component(error_autocorrelation(e, traj_last)),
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


_TRAJECTORY_KEYS = ("ate_m", "rpe_1m", "drift_h_pct", "vel_rmse")
_VELOCITY = [STATE_NAMES.index(c) for c in ("v_x", "v_y", "v_z")]


def _trajectory_table(
    est: dict[str, np.ndarray], truth: np.ndarray, times: np.ndarray, traj: np.ndarray,
    terrain: np.ndarray,
) -> dict[str, dict[str, dict[str, float]]]:  # fmt: skip
    """Per estimator, per terrain and ``all``: the mean over the trajectories of their ATE,
    RPE (1 m), horizontal drift and velocity RMSE."""
    ids = list(dict.fromkeys(traj.tolist()))  # in the order of the ticks
    table: dict[str, dict[str, dict[str, float]]] = {}
    for label, x in est.items():
        per: dict[str, list[dict[str, float]]] = {}
        for tid in ids:
            sel = traj == tid
            if sel.sum() < 2:
                continue
            m = trajectory_metrics(x[sel], truth[sel], times[sel])
            vel = float(np.mean(state_rmse(x[sel], truth[sel])[_VELOCITY]))
            row = {"ate_m": m.ate_m, "rpe_1m": m.rpe_1m, "drift_h_pct": m.drift_h_pct,
                   "vel_rmse": vel}  # fmt: skip
            for where in (str(terrain[sel][0]), "all"):
                per.setdefault(where, []).append(row)
        table[label] = {
            where: {
                **{k: _nanmean([r[k] for r in rows]) for k in _TRAJECTORY_KEYS},
                "trajectories": len(rows),
            }
            for where, rows in per.items()
        }
    return table


def _nanmean(values: list[float]) -> float:
    v = np.asarray(values, dtype=np.float64)
    return float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan")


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
