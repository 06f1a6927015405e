"""Train the OptiState GRU estimator on a collected dataset (``optistate train-gru key=value``).

A short linear recipe over ``make_*`` factories::

    from trainers.train_gru import make_config, train
    cfg = make_config({"config": "configs/train_gru_tuned.yaml", "data.dataset": "runs/gru_ds"})
    result = train(cfg)

The recipes live in ``configs/`` only: :data:`DEFAULTS` is ``configs/train_gru.yaml`` (the
paper's), :func:`make_config` merges a ``config=`` file and ``key=value`` overrides over it
with OmegaConf, typed by :class:`trainers.config.GRURecipe`. Config groups: ``data`` (dataset,
window, split),
``model`` (:class:`~optistate_env.learning.gru.GRUConfig`), ``optim`` (paper: Adam, lr 1e-5,
weight decay 1e-5, batch 64), ``loss``, ``logger`` (TorchRL ``CSVLogger``), ``checkpoint``
(best + last, validation interval, ``patience``: stop once that many validations in a row
brought no lower loss, resume). Training windows are sampled by ``SliceSampler``
(:func:`~optistate_env.data.loaders.window_batches`) from the training split; the normaliser is
fitted on the training split only; validation runs on every window of the held-out split (one
trajectory per terrain; with ``data.validation``, every trajectory of that dataset, and every one
of ``data.dataset`` trains). Writes ``{checkpoint.dir or out}/{best,last}.pt``, the CSV logs under
``{out}/{exp_name}/`` and ``{out}/metrics.json`` (held-out RMSE per component, GRU vs KF). A
vision variant's checkpoints also record the encoder that made the dataset's latents
(``encoder``: its checkpoint path and sha256). Settings out of range (``optim.steps=-1``) are
refused before any work (:func:`check_config`); :data:`SETTINGS_HELP` says what each one means.
``workers=N`` (N > 1) trains the same recipe data-parallel on Ray Train
(:mod:`trainers.distributed`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.record.loggers.csv import CSVLogger
from tqdm import tqdm

from optistate_env.data.dataset import Dataset, open_dataset
from optistate_env.data.loaders import split_trajectories, window_batches
from optistate_env.data.metrics import (
    LATENT_KEY,
    heldout_metrics,
    predict_windows,
    split_rows,
    split_windows,
    with_latents,
)
from optistate_env.data.rebase import check_base, with_base
from optistate_env.learning.calibration import calibrated_mu, fit_mu_calibration
from optistate_env.learning.checkpoint import (
    check_compatible,
    load_checkpoint,
    load_model,
    save_checkpoint,
    update_checkpoint,
)
from optistate_env.learning.gate import GATE_SCORES, fit_gate, gate_score
from optistate_env.learning.gru import GRUConfig, GRUEstimator, Normaliser, fit_normaliser, targets
from optistate_env.metrics import per_component, state_error, state_rmse
from optistate_env.overrides import check_range
from trainers.config import GRURecipe, load_recipe_file, make_recipe

__all__ = [
    "DEFAULTS",
    "MU_LOSSES",
    "MU_ONLY_KEY",
    "SETTINGS_HELP",
    "check_config",
    "check_mu_loss",
    "gated_metrics",
    "gru_loss",
    "make_batches",
    "make_config",
    "make_dataset",
    "make_gate",
    "make_logger",
    "make_model",
    "make_model_config",
    "make_normaliser",
    "make_optimizer",
    "make_splits",
    "train",
    "trained_with_encoder",
    "with_mu_calibration",
]

log = logging.getLogger(__name__)

MU_LOSSES = ("mse", "laplace")
_MU_EPS = 1e-6  # floor on μ_n inside the Laplace NLL (normalised units)
MU_ONLY_KEY = "mu_only"  # tick column: windows ending here train μ only (loss.mu_calibration)

# The paper's recipe: every value is in configs/train_gru.yaml (types: trainers.config.GRURecipe).
DEFAULTS: dict[str, Any] = load_recipe_file(GRURecipe, "train_gru.yaml")

# One line per setting: `optistate train-gru --help` prints these beside the defaults.
SETTINGS_HELP: dict[str, str] = {
    "seed": "seed of the weights' initialisation and of the window sampling",
    "threads": "torch intra-op threads (null: torch's default; per Ray worker with workers>1, "
    "null: 1)",
    "workers": "data-parallel workers (Ray Train, gloo on CPU); 1: this process alone",
    "address": "workers>1: the Ray cluster, host:port (null: RAY_ADDRESS; neither: a local Ray "
    "of workers CPUs, started and shut down by the run)",
    "data.dataset": "dataset folder (optistate collect; vision variants need optistate encode)",
    "data.window": "N ticks per input window (the paper: 10)",
    "data.test_per_terrain": "held-out trajectories per terrain (the paper: 1)",
    "data.split_seed": "seed of the train / held-out split",
    "data.validation": "a dataset folder whose trajectories, all of them, are the validation "
    "split (stopping, μ calibration); every trajectory of data.dataset then trains (null: "
    "test_per_terrain trajectories of data.dataset per terrain)",
    "model.variant": "full (KF estimate and depth latents) | no_kf | no_vision",
    "model.hidden": "GRU hidden units",
    "model.layers": "GRU layers",
    "model.contact": "also feed the gait's reference contact (4 columns)",
    "model.residual": "predict an offset from the KF estimate: auto | none | yaw | all",
    "model.relative_pose": "KF position and yaw as offsets from the window's last tick",
    "model.normaliser": "input/output scaling fitted on the training split: minmax | standard",
    "model.dropout": "dropout between GRU layers, in [0, 1)",
    "model.mu_head": "shared (the paper: one linear head for x̄ and μ) | mlp (μ's own head)",
    "model.mu_hidden": "width of the mlp μ head",
    "model.base": "the filter whose estimate x̂ the GRU reads (replayed on the dataset's inputs): "
    "optistate_kf | linear_kf | inekf | a plugin",
    "optim.lr": "Adam learning rate (the paper: 1e-5)",
    "optim.weight_decay": "Adam weight decay (the paper: 1e-5)",
    "optim.batch_size": "windows per optimiser step (the paper: 64)",
    "optim.steps": "optimiser steps in all (at least 1; more than a resumed checkpoint's)",
    "optim.scheduler": "learning-rate schedule: none | cosine",
    "optim.grad_clip": "max gradient norm (null: no clipping)",
    "loss.mu": "μ's loss: mse (the paper) | laplace (negative log-likelihood)",
    "loss.mu_weight": "weight of μ's term beside the state MSE",
    "loss.mu_calibration": "fraction in [0, 1) of each trajectory's last ticks that train μ only",
    "gate.score": "gru_gated's score: ratio (μ over the base filter's σ) | mu",
    "gate.quantile": "gru_gated's threshold: this quantile of the training windows' score",
    "logger.out": "output folder: checkpoints, CSV logs, metrics.json",
    "logger.exp_name": "CSV logger experiment name (logs under {out}/{exp_name}/)",
    "logger.log_every": "steps between logged training losses",
    "logger.progress": "show a progress bar",
    "checkpoint.dir": "folder for best.pt and last.pt (null: logger.out)",
    "checkpoint.eval_every": "steps between validations (and checkpoints)",
    "checkpoint.eval_max_windows": "held-out windows scored per validation (null: all)",
    "checkpoint.patience": "validations without a lower validation loss before training stops "
    "(null: every step runs)",
    "checkpoint.resume": "a last.pt to continue from (same config, data and normaliser)",
}


def make_config(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The paper's recipe (``configs/train_gru.yaml``), then ``config=FILE.yaml`` (merged group
    by group, e.g. ``configs/train_gru_tuned.yaml``), then ``key=value`` overrides (dotted keys:
    ``optim.lr=1e-3``), validated by OmegaConf against :class:`~trainers.config.GRURecipe`.

    Raises:
        ValueError: an unknown key, a value of the wrong type, a missing or malformed file.
    """
    return make_recipe(GRURecipe, DEFAULTS, overrides or {})


def check_config(cfg: dict[str, Any]) -> None:
    """Refuse settings outside their range before any work (``ValueError`` naming the key, the
    range expected and the value that came)."""
    o, ck = cfg["optim"], cfg["checkpoint"]
    check_range("optim.steps", o["steps"], at_least=1)
    check_range("optim.batch_size", o["batch_size"], at_least=1)
    check_range("workers", cfg["workers"], at_least=1)
    if o["batch_size"] % cfg["workers"]:
        raise ValueError(
            f"optim.batch_size: expected a multiple of workers={cfg['workers']} (each worker "
            f"takes an equal share of the global batch), got {o['batch_size']}"
        )
    check_range("optim.lr", o["lr"], above=0.0)
    check_range("optim.weight_decay", o["weight_decay"], at_least=0.0)
    check_range("optim.grad_clip", o["grad_clip"], above=0.0, nullable=True)
    check_range("data.window", cfg["data"]["window"], at_least=1)
    check_range("data.test_per_terrain", cfg["data"]["test_per_terrain"], at_least=1)
    check_range("loss.mu_weight", cfg["loss"]["mu_weight"], at_least=0.0)
    check_range("model.dropout", cfg["model"]["dropout"], at_least=0.0, below=1.0)
    check_range("checkpoint.eval_every", ck["eval_every"], at_least=1)
    check_range("checkpoint.eval_max_windows", ck["eval_max_windows"], at_least=1, nullable=True)
    check_range("checkpoint.patience", ck["patience"], at_least=1, nullable=True)
    check_range("logger.log_every", cfg["logger"]["log_every"], at_least=1)
    check_range("gate.quantile", cfg["gate"]["quantile"], above=0.0, below=1.0)
    if cfg["gate"]["score"] not in GATE_SCORES:
        raise ValueError(f"gate.score: expected one of {GATE_SCORES}, got {cfg['gate']['score']!r}")
    check_base(cfg["model"]["base"])


def make_dataset(cfg: dict[str, Any], path: str | None = None) -> Dataset:
    """Open the dataset (``path``, default ``data.dataset``), its ``features`` and ``kf_cov``
    over the base filter ``model.base`` (replayed on the recorded inputs where the stored rows
    are another filter's, :func:`~optistate_env.data.rebase.with_base`), with per-tick latents
    for vision variants (or the "encode first" error)."""
    path = cfg["data"]["dataset"] if path is None else path
    ds = with_base(open_dataset(path), check_base(cfg["model"]["base"]))
    return with_latents(
        ds, GRUConfig(**cfg["model"], window=cfg["data"]["window"], latent_dim=_latent_dim(ds))
    )


def make_validation(cfg: dict[str, Any], ds: Dataset) -> Dataset:
    """The dataset the validation split's windows come from: ``data.validation`` opened as
    :func:`make_dataset` opens the training one (same base filter, latents), else ``ds``.

    Raises:
        ValueError: a validation folder that is no dataset, lacks latents a vision variant needs
            or (for a vision variant) whose latents differ in width from the training one's.
    """
    path = cfg["data"].get("validation")
    if not path:
        return ds
    try:
        val = make_dataset(cfg, str(path))
    except (OSError, ValueError) as e:
        raise ValueError(f"data.validation: {e}") from e
    vision = make_model_config(cfg, ds).uses_vision  # (a no-vision model reads no latents)
    if vision and _latent_dim(ds) != _latent_dim(val):
        raise ValueError(
            f"data.validation {path}: its latents ({_latent_shape(val)}) differ from those of "
            f"data.dataset {ds.root} ({_latent_shape(ds)}): encode both with one encoder"
        )
    return val


def _latent_shape(ds: Dataset) -> str:
    return "none" if ds.latents is None else f"{ds.latents.shape[1]} wide"


def _latent_dim(ds: Dataset) -> int:
    return int(ds.latents.shape[1]) if ds.latents is not None else 128


def with_mu_calibration(ds: Dataset, fraction: float) -> Dataset:
    """The dataset with a bool tick column ``mu_only``: the last ``fraction`` of the ticks of
    every trajectory (by ``step``). Windows that end on such a tick train only μ
    (``loss.mu_calibration``); only training windows are sampled, so the held-out split is
    untouched. ``fraction=0``: the dataset unchanged."""
    fraction = float(fraction)
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"loss.mu_calibration: expected a fraction in [0, 1), got {fraction!r}")
    if fraction == 0.0:
        return ds
    ticks = ds.ticks.to_tensordict()
    tid, step = ticks["traj_id"], ticks["step"]
    length = torch.zeros(int(tid.max()) + 1, dtype=torch.int64).index_add_(
        0, tid, torch.ones_like(tid)
    )
    ticks[MU_ONLY_KEY] = step >= torch.ceil((1.0 - fraction) * length[tid]).long()
    return dataclasses.replace(ds, ticks=ticks)


def trained_with_encoder(ds: Dataset) -> dict[str, Any]:
    """``{"encoder": ...}``: the encoder that made the dataset's latents, as ``optistate encode``
    recorded it (checkpoint path, sha256, ...), for a vision GRU's checkpoint to carry; ``{}``
    where the dataset does not record one. ``optistate closed-loop`` names it when a vision GRU
    comes without ``encoder=``."""
    meta = (ds.meta.get("latents") or {}).get("encoder")
    if isinstance(meta, dict):
        meta = {k: v for k, v in meta.items() if k in ("checkpoint", "sha256")}
    return {"encoder": meta} if meta else {}


def make_model_config(cfg: dict[str, Any], ds: Dataset) -> GRUConfig:
    return GRUConfig(**cfg["model"], window=int(cfg["data"]["window"]), latent_dim=_latent_dim(ds))


def make_splits(
    cfg: dict[str, Any], ds: Dataset, val: Dataset | None = None
) -> tuple[list[int], list[int]]:
    """Training and validation trajectory ids: with ``data.validation`` (``val``, its opened
    dataset, :func:`make_validation`), every trajectory of ``ds`` and every one of ``val``;
    else the split of ``ds`` by :func:`~optistate_env.data.loaders.split_trajectories`."""
    d = cfg["data"]
    if d.get("validation"):
        val = make_validation(cfg, ds) if val is None else val
        train_ids, test_ids = ds.trajectory_ids().tolist(), val.trajectory_ids().tolist()
        if not test_ids:
            raise ValueError(f"data.validation {d['validation']}: no trajectory in it")
        return train_ids, test_ids
    train_ids, test_ids = split_trajectories(ds, int(d["test_per_terrain"]), int(d["split_seed"]))
    if not test_ids:
        raise ValueError(
            f"dataset {ds.root}: no held-out trajectory (every terrain needs at least 2)"
        )
    return train_ids, test_ids


def make_normaliser(mcfg: GRUConfig, ds: Dataset, train_ids: list[int]) -> Normaliser:
    """Fitted on the rows of the training trajectories only."""
    rows = split_rows(ds, train_ids)
    return fit_normaliser(
        mcfg,
        rows["features"],
        rows["true_state"],
        rows[LATENT_KEY] if mcfg.uses_vision else None,
        traj_id=rows["traj_id"],
        fitted_on={
            "split": "train",
            "dataset": str(ds.root),
            "traj_ids": list(train_ids),
            "n_rows": int(rows.shape[0]),
        },
    )


def make_model(
    mcfg: GRUConfig, norm: Normaliser, ds: Dataset | None = None, train_ids: list[int] | None = None
) -> GRUEstimator:
    """The network; with ``ds`` and ``train_ids`` its head starts at the mean training target."""
    model = GRUEstimator(mcfg, norm)
    if ds is not None and train_ids is not None:
        rows = split_rows(ds, train_ids)
        model.init_head(targets(mcfg, rows["features"], rows["true_state"]).mean(0))
    return model


def make_optimizer(
    cfg: dict[str, Any], model: GRUEstimator
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler | None]:
    o = cfg["optim"]
    opt = torch.optim.Adam(
        model.parameters(), lr=float(o["lr"]), weight_decay=float(o["weight_decay"])
    )
    if o["scheduler"] == "none":
        return opt, None
    if o["scheduler"] == "cosine":
        return opt, torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(int(o["steps"]), 1))
    raise ValueError(f"optim.scheduler: expected 'none' or 'cosine', got {o['scheduler']!r}")


def make_batches(cfg: dict[str, Any], ds: Dataset, mcfg: GRUConfig):
    """Random training windows (``SliceSampler``, never across a trajectory)."""
    keys = ["features", "true_state"] + ([LATENT_KEY] if mcfg.uses_vision else [])
    if MU_ONLY_KEY in ds.ticks.keys():
        keys.append(MU_ONLY_KEY)
    d = cfg["data"]
    return window_batches(
        ds,
        batch_size=int(cfg["optim"]["batch_size"]),
        window=mcfg.window,
        split="all" if d.get("validation") else "train",
        test_per_terrain=int(d["test_per_terrain"]),
        seed=int(d["split_seed"]),
        keys=keys,
    )


def make_logger(cfg: dict[str, Any]):
    lg = cfg["logger"]
    return CSVLogger(exp_name=str(lg["exp_name"]), log_dir=str(lg["out"]))


def check_mu_loss(mu_loss: str) -> str:
    """``mu_loss`` if it is one of :data:`MU_LOSSES`, else a ``ValueError`` naming them."""
    if mu_loss not in MU_LOSSES:
        raise ValueError(f"loss.mu: expected one of {MU_LOSSES}, got {mu_loss!r}")
    return mu_loss


def gru_loss(
    model: GRUEstimator,
    features: torch.Tensor,
    truth_last: torch.Tensor,
    latents: torch.Tensor | None,
    mu_weight: float = 1.0,
    mu_loss: str = "mse",
    mu_only: torch.Tensor | None = None,
    shares: tuple[float, float] | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """MSE(x̄, x) + mu_weight · (μ term), in normalised output units, with ``e = |y − t_n|``
    detached (the μ term never pulls x̄):

    - ``mse`` (the paper): ``MSE(μ_n, e)``;
    - ``laplace``: the Laplace negative log-likelihood ``mean(e / μ_n + log μ_n)``.

    Both are minimised by ``μ_n = E[e | window]`` (the paper's μ ≈ |x̄ − x|); the NLL weighs
    every error by its own scale, so small-error windows and components count as much as large
    ones. ``mu_only`` (B,) bool: windows that enter only the μ term (the others only the state
    term); None: every window enters both. ``shares`` (state, μ): factors on the two means,
    a data-parallel worker's share of the global batch's means
    (:class:`trainers.distributed.GradientShard`); the loss and ``parts`` are then that share.
    """
    check_mu_loss(mu_loss)
    y, mu_n = model.forward_normalised(features, latents)
    t_n = model.normalise_targets(targets(model.cfg, features[:, -1], truth_last))
    err = (y - t_n).abs().detach()
    if mu_loss == "mse":
        per_mu = (mu_n - err) ** 2
    else:
        m = mu_n + _MU_EPS
        per_mu = err / m + torch.log(m)
    per_est = (y - t_n) ** 2
    if mu_only is None:
        est, mu = per_est.mean(), per_mu.mean()
    else:
        est, mu = _masked_mean(per_est, ~mu_only), _masked_mean(per_mu, mu_only)
    if shares is not None:
        est, mu = shares[0] * est, shares[1] * mu
    return est + mu_weight * mu, {"loss_state": est.item(), "loss_mu": mu.item()}


def _masked_mean(per: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """Mean of ``per`` (B, 12) over the rows ``rows`` (B,) bool; 0 (with a graph) if none."""
    if not bool(rows.any()):
        return per.sum() * 0.0
    return per[rows].mean()


def _window_loss(
    model: GRUEstimator, w: dict[str, torch.Tensor], mu_weight: float, mu_loss: str = "mse"
) -> float:
    was = model.training
    model.eval()
    with torch.no_grad():
        total, n = 0.0, w["features"].shape[0]
        for s in range(0, n, 4096):
            lat = w.get(LATENT_KEY)
            loss, _ = gru_loss(
                model,
                w["features"][s : s + 4096],
                w["truth"][s : s + 4096],
                None if lat is None else lat[s : s + 4096],
                mu_weight,
                mu_loss,
            )
            total += loss.item() * min(4096, n - s)
    model.train(was)
    return total / max(n, 1)


def make_gate(
    cfg: dict[str, Any], model: GRUEstimator, train_w: dict[str, torch.Tensor], train_ids: list
) -> dict[str, Any]:
    """``gru_gated``'s gate (:func:`~optistate_env.learning.gate.fit_gate`) on training windows
    only: μ of the model and the base filter's variances (``kf_cov``) at each window's last
    tick; the threshold is the ``gate.quantile`` of their scores."""
    _, mu = predict_windows(model, train_w)
    g = cfg["gate"]
    return fit_gate(
        mu.double().numpy(),
        train_w["kf_cov"].double().numpy(),
        str(g["score"]),
        float(g["quantile"]),
        {"split": "train", "traj_ids": list(train_ids)},
    )


def make_mu_calibration(
    model: GRUEstimator, val_w: dict[str, torch.Tensor], val_ids: list, dataset: str | None = None
) -> dict[str, Any]:
    """The μ calibration (:func:`~optistate_env.learning.calibration.fit_mu_calibration`) of
    ``model`` on the **validation** windows: its μ, the base filter's variances and its errors
    at each window's last tick."""
    xbar, mu = predict_windows(model, val_w)
    err = np.abs(state_error(xbar.double().numpy(), val_w["truth"].double().numpy()))
    return fit_mu_calibration(mu.double().numpy(), val_w["kf_cov"].double().numpy(), err,
                              fitted_on={"split": "validation", "traj_ids": list(val_ids),
                                         **({"dataset": dataset} if dataset else {})})  # fmt: skip


def _calibrate_checkpoint(
    path: Path, val_w: dict[str, torch.Tensor], val_ids: list, dataset: str
) -> dict:
    """Fit the μ calibration of the checkpoint at ``path`` and store it there; returns the
    fraction of the validation errors within μ, raw and calibrated (per component)."""
    model = load_model(path)
    cal = make_mu_calibration(model, val_w, val_ids, dataset)
    update_checkpoint(path, mu_calibration=cal)
    xbar, mu = predict_windows(model, val_w)
    err = np.abs(state_error(xbar.double().numpy(), val_w["truth"].double().numpy()))
    mu = mu.double().numpy()
    cal_mu = calibrated_mu(cal, mu, val_w["kf_cov"].double().numpy())
    return {"within_raw": per_component(np.mean(err <= mu, axis=0)),
            "within_calibrated": per_component(np.mean(err <= cal_mu, axis=0))}  # fmt: skip


def gated_metrics(
    model: GRUEstimator, w: dict[str, torch.Tensor], gate: dict[str, Any]
) -> dict[str, Any]:
    """What ``gru_gated`` with ``gate`` does on the windows ``w`` (held out): the fraction of
    gated windows and the per-component RMSE of its output (the base filter's x̂ where gated,
    x̄ elsewhere) beside the GRU's and the base filter's."""
    xbar, mu = predict_windows(model, w)
    base = w["features"][:, -1, :12].double().numpy()
    s = gate_score(mu.double().numpy(), w["kf_cov"].double().numpy(), gate["score"], gate["scale"])
    gated = ~(s <= gate["threshold"])
    out = np.where(gated[:, None], base, xbar.double().numpy())
    truth = w["truth"].numpy()
    return {
        "gated_fraction": float(gated.mean()) if len(gated) else 0.0,
        "rmse_gated": per_component(state_rmse(out, truth)),
        "rmse_gru": per_component(state_rmse(xbar.double().numpy(), truth)),
        "rmse_base": per_component(state_rmse(base, truth)),
    }


def _evaluate(model: GRUEstimator, w: dict[str, torch.Tensor]) -> dict[str, Any]:
    xbar, mu = predict_windows(model, w)
    kf = w["features"][:, -1, :12].double()
    return heldout_metrics(
        xbar.double().numpy(), mu.double().numpy(), kf.numpy(), w["truth"].numpy()
    )


def train(cfg: dict[str, Any]) -> dict[str, Any]:
    """Run the recipe; returns a JSON-ready summary (also written to ``{out}/metrics.json``).
    ``workers > 1``: data-parallel on Ray Train (:func:`trainers.distributed.train_on_ray`)."""
    if cfg["workers"] != 1:
        check_config(cfg)  # before Ray starts
        from trainers.distributed import train_on_ray  # ray is an extra: imported only here

        return train_on_ray(cfg)
    threads = torch.get_num_threads()
    if cfg["threads"]:
        torch.set_num_threads(int(cfg["threads"]))
    try:
        return _train(cfg)
    finally:
        torch.set_num_threads(threads)


def _batch_inputs(
    td: Any, mcfg: GRUConfig, rows: slice = slice(None)
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """:func:`gru_loss`'s inputs from a batch of windows ``td`` (B, N), its rows ``rows``:
    features, the truth at the last tick, the latents (vision variants) and ``mu_only``."""
    lat = td[LATENT_KEY][rows] if mcfg.uses_vision else None
    mu_only = td[MU_ONLY_KEY][rows, -1] if MU_ONLY_KEY in td.keys() else None
    return td["features"][rows], td["true_state"][rows, -1], lat, mu_only


def _train(cfg: dict[str, Any], shard: Any = None) -> dict[str, Any]:
    """The recipe in this process; with ``shard`` (a :class:`trainers.distributed.GradientShard`)
    as one data-parallel worker: every worker builds the same model and draws the same global
    batches, each step's gradients are summed over the workers' shares, and only rank 0
    validates, logs and writes (the other ranks return ``{}``)."""
    check_config(cfg)  # before any work
    mu_loss = check_mu_loss(cfg["loss"]["mu"])
    torch.manual_seed(int(cfg["seed"]))
    ds = with_mu_calibration(make_dataset(cfg), cfg["loss"]["mu_calibration"])
    mcfg = make_model_config(cfg, ds)
    val_ds = make_validation(cfg, ds)
    train_ids, test_ids = make_splits(cfg, ds, val_ds)
    norm = make_normaliser(mcfg, ds, train_ids)
    model = make_model(mcfg, norm, ds, train_ids)
    opt, sched = make_optimizer(cfg, model)
    ck = cfg["checkpoint"]
    out = Path(cfg["logger"]["out"])
    ckdir = Path(ck["dir"]) if ck["dir"] else out
    data_keys = ("dataset", "window", "test_per_terrain", "split_seed", "validation")
    data_key = {k: cfg["data"][k] for k in data_keys}  # (a key a checkpoint lacks: not checked)
    start, best, stale = 0, math.inf, 0  # stale: validations since the best one
    patience = ck["patience"]
    if ck["resume"]:
        doc = load_checkpoint(ck["resume"])
        check_compatible(doc, mcfg, norm, data_key)
        model.load_state_dict(doc["state_dict"])
        if "optimizer" in doc:
            opt.load_state_dict(doc["optimizer"])
        start, best = int(doc["step"]), float(doc["metrics"].get("best_val_loss", math.inf))
        stale = int(doc["metrics"].get("stale_validations", 0))
        if int(cfg["optim"]["steps"]) <= start:
            raise ValueError(
                f"optim.steps: expected more than the {start} steps of the resumed checkpoint "
                f"{ck['resume']}, got {cfg['optim']['steps']}"
            )
        log.info("resumed from %s at step %d", ck["resume"], start)
    main = shard is None or shard.rank == 0
    if shard is not None:
        shard.broadcast(model)  # rank 0's weights (equal already: the same seed and code)
    mu_w = float(cfg["loss"]["mu_weight"])
    steps, every = int(cfg["optim"]["steps"]), int(ck["eval_every"])
    log_every, clip = int(cfg["logger"]["log_every"]), cfg["optim"]["grad_clip"]
    if main:
        logger = make_logger(cfg)
        encoder_record = trained_with_encoder(ds) if mcfg.uses_vision else {}
        val_w = split_windows(split_rows(val_ds, test_ids), mcfg.window, ck["eval_max_windows"])
        train_w = split_windows(split_rows(ds, train_ids), mcfg.window, 4096)
        log.info(
            "GRU %s: %d inputs, %d train / %d held-out trajectories, %d held-out windows, %d steps",
            mcfg.variant,
            len(model.input_names),
            len(train_ids),
            len(test_ids),
            val_w["features"].shape[0],
            steps,
        )
        initial_train_loss = _window_loss(model, train_w, mu_w, mu_loss)
    batches = make_batches(cfg, ds, mcfg)
    bar = tqdm(
        range(start, steps),
        desc="train-gru",
        unit="step",
        file=sys.stderr,
        disable=not (cfg["logger"]["progress"] and main),
        initial=start,
        total=steps,
    )
    running, t0, val_loss, ran = [], time.perf_counter(), math.nan, start
    for step in bar:
        ran = step + 1
        td = next(batches)
        opt.zero_grad()
        if shard is None:
            features, truth_last, lat, mu_only = _batch_inputs(td, mcfg)
            loss, parts = gru_loss(model, features, truth_last, lat, mu_w, mu_loss, mu_only)
            loss.backward()
            loss_value, loss_mu = loss.item(), parts["loss_mu"]
        else:  # this worker's rows; the gradients and both losses summed over the workers
            loss_value, loss_mu = shard.backward(model, td, mcfg, mu_w, mu_loss)
        if clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), float(clip))
        opt.step()
        if sched is not None:
            sched.step()
        validate = (step + 1) % every == 0 or step + 1 == steps
        if not main:
            if validate and patience is not None and shard.agree(False):
                break  # rank 0 stopped: the validation loss stopped improving
            continue
        running.append(loss_value)
        if (step + 1) % log_every == 0:
            logger.log_scalar("train/loss", sum(running) / len(running), step + 1)
            logger.log_scalar("train/loss_mu", loss_mu, step + 1)
            logger.log_scalar("train/lr", opt.param_groups[0]["lr"], step + 1)
            bar.set_postfix(loss=f"{sum(running) / len(running):.4g}", val=f"{val_loss:.4g}")
            running = []
        if validate:
            val_loss = _window_loss(model, val_w, mu_w, mu_loss)
            m = _evaluate(model, val_w)
            logger.log_scalar("val/loss", val_loss, step + 1)
            logger.log_scalar("val/rmse_mean", m["rmse_gru"]["mean"], step + 1)
            logger.log_scalar("val/rmse_kf_mean", m["rmse_kf"]["mean"], step + 1)
            gate = make_gate(cfg, model, train_w, train_ids)
            state = {"optimizer": opt.state_dict(), "gate": gate, **encoder_record}
            metrics = {"val_loss": val_loss, "val_rmse_mean": m["rmse_gru"]["mean"]}
            stale = 0 if val_loss < best else stale + 1
            metrics["stale_validations"] = stale
            if val_loss < best:
                best = val_loss
                save_checkpoint(
                    ckdir / "best.pt",
                    model,
                    cfg,
                    step + 1,
                    {**metrics, "best_val_loss": best},
                    state,
                )
            save_checkpoint(
                ckdir / "last.pt", model, cfg, step + 1, {**metrics, "best_val_loss": best}, state
            )
            if patience is not None:
                stop = stale >= patience
                if shard is not None:
                    stop = shard.agree(stop)
                if stop:
                    log.info("step %d: no lower validation loss in %d validations (best %.5g): "
                             "stopped", step + 1, stale, best)  # fmt: skip
                    break
    if not main:
        return {}
    wall = time.perf_counter() - t0
    final_train_loss = _window_loss(model, train_w, mu_w, mu_loss)
    result: dict[str, Any] = {
        "config": cfg,
        "base": mcfg.base,  # heldout_*'s rmse_kf is this filter's (the windows' x̂)
        "gate": make_gate(cfg, model, train_w, train_ids),
        "steps": steps,
        "steps_run": ran,  # fewer than steps: stopped by checkpoint.patience
        "stopped_early": ran < steps,
        "wall_seconds": wall,
        "train_loss_initial": initial_train_loss,
        "train_loss_final": final_train_loss,
        "val_loss_last": val_loss,
        "best_val_loss": best,
        "train_trajectories": train_ids,
        "test_trajectories": test_ids,
        "heldout_last": _evaluate(model, val_w),
    }
    result["heldout_gated"] = gated_metrics(model, val_w, result["gate"])
    best_path = ckdir / "best.pt"
    if best_path.exists():
        result["heldout_best"] = _evaluate(load_model(best_path), val_w)
    # μ calibrated on the validation split, stored in each checkpoint (learning/calibration.py)
    result["mu_calibration"] = {
        name: _calibrate_checkpoint(ckdir / name, val_w, test_ids, str(val_ds.root))
        for name in ("best.pt", "last.pt")
        if (ckdir / name).exists()
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=1))
    log.info(
        "held-out mean RMSE: KF %.4f, GRU (last) %.4f; wrote %s",
        result["heldout_last"]["rmse_kf"]["mean"],
        result["heldout_last"]["rmse_gru"]["mean"],
        out / "metrics.json",
    )
    return result
