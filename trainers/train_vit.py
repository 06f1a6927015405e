"""Train the ViT depth autoencoder (paper §II-E) on a dataset's depth frames.

A short linear recipe over ``make_*`` factories; run it as ``optistate train-vit key=value ...``
or from Python::

    from trainers.train_vit import make_config, train
    summary = train(make_config({"dataset": "runs/vit_ds", "out": "runs/vit", "epochs": 2}))

Settings (:data:`TRAIN_VIT_DEFAULTS`: the values of ``configs/train_vit.yaml``, their one home;
types in :class:`trainers.config.ViTRecipe`) come in groups
``data``, ``model``, ``optim``, ``loss``, ``logger``, ``checkpoint`` plus top-level ``seed``,
``out``, ``threads``, ``device``. Overrides are dotted (``optim.lr=1e-4``) or flat (``lr=1e-4``)
where the name belongs to one group only; ``config=file.yaml`` is merged first. Values of the
wrong type or out of range are refused before any work (:func:`check_config`);
:data:`TRAIN_VIT_HELP` says what each setting means.

Outputs in ``out``: ``best.pt`` (lowest validation loss) and ``last.pt`` checkpoints
(:func:`optistate_env.perception.save_checkpoint`), ``loss_curve.png``,
``reconstructions.png`` (validation frames, original against the best model's reconstruction),
``summary.json`` and the TorchRL ``CSVLogger``'s scalars under ``logs/``.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.record.loggers.csv import CSVLogger
from tqdm import tqdm

from optistate_env.data.dataset import Dataset, open_dataset
from optistate_env.data.loaders import split_trajectories
from optistate_env.overrides import check_range
from optistate_env.perception.encoder import (
    load_checkpoint,
    normalise_mm,
    save_checkpoint,
)
from optistate_env.perception.vit import AugmentConfig, ViTAutoencoder, ViTConfig, augment
from optistate_env.plotting import pyplot
from trainers.config import ViTRecipe, load_recipe_file, make_recipe

__all__ = [
    "TRAIN_VIT_DEFAULTS",
    "TRAIN_VIT_HELP",
    "FrameSplit",
    "check_config",
    "make_augment",
    "make_config",
    "make_logger",
    "make_loss",
    "make_model",
    "make_optimizer",
    "make_split",
    "train",
]

log = logging.getLogger(__name__)

# Every value is in configs/train_vit.yaml (types: trainers.config.ViTRecipe).
TRAIN_VIT_DEFAULTS: dict[str, Any] = load_recipe_file(ViTRecipe, "train_vit.yaml")

# One line per setting: `optistate train-vit --help` prints these beside the defaults.
TRAIN_VIT_HELP: dict[str, str] = {
    "seed": "seed of the weights, the batches and the augmentation",
    "out": "output folder: best.pt, last.pt, plots, summary.json, logs/",
    "threads": "torch intra-op threads (null: torch's default)",
    "device": "torch device (cpu, cuda)",
    "data.dataset": "dataset folder with depth frames (optistate collect depth=true); required",
    "data.test_per_terrain": "validation trajectories held out per terrain",
    "data.split_seed": "seed of the train / validation split",
    "data.batch_size": "frames per optimiser step",
    "data.max_range": "depth in m mapped to 1.0 (missing pixels stay 0)",
    "data.augment": "random rotation, flip and zoom of the training frames",
    "data.rotation_deg": "largest rotation of the augmentation (degrees)",
    "data.flip_p": "probability of a horizontal flip",
    "data.zoom": "zoom range of the augmentation (low,high)",
    "data.val_max_frames": "validation frames (evenly spaced) scored each epoch",
    "model.img_size": "input image side (pixels)",
    "model.patch_size": "patch side (pixels); divides img_size",
    "model.in_chans": "input channels (1: grayscale depth)",
    "model.embed_dim": "encoder width = the latent's dimension",
    "model.depth": "encoder blocks",
    "model.num_heads": "encoder attention heads",
    "model.mlp_ratio": "MLP width / embedding width",
    "model.decoder_embed_dim": "decoder width",
    "model.decoder_depth": "decoder blocks",
    "model.decoder_num_heads": "decoder attention heads",
    "optim.lr": "AdamW learning rate (the paper: 4e-4)",
    "optim.weight_decay": "AdamW weight decay on weight matrices (the paper: 0.1)",
    "optim.betas": "AdamW betas (the paper: 0.9,0.95)",
    "optim.epochs": "passes over the training frames (at least 1)",
    "optim.max_steps": "stop after this many optimiser steps (null: no limit)",
    "optim.grad_clip": "max gradient norm (null: no clipping)",
    "loss.type": "reconstruction loss: mse (the paper's)",
    "logger.exp_name": "CSV logger experiment name",
    "logger.log_every": "steps between logged training losses",
    "logger.progress": "show a progress bar",
    "logger.recon_frames": "validation frames in reconstructions.png",
    "checkpoint.best": "file name of the lowest-validation-loss checkpoint in out",
    "checkpoint.last": "file name of the last checkpoint in out",
}


# -- configuration --------------------------------------------------------------------------
def _leaves(d: Mapping[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        out += _leaves(v, f"{prefix}{k}.") if isinstance(v, Mapping) else [f"{prefix}{k}"]
    return out


def _dotted(key: str) -> str:
    """A flat key (``lr``) -> its dotted path (``optim.lr``) when exactly one group has it."""
    if "." in key or key in TRAIN_VIT_DEFAULTS:
        return key
    hits = [p for p in _leaves(TRAIN_VIT_DEFAULTS) if p.split(".")[-1] == key]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise ValueError(f"setting {key!r} is ambiguous: write one of {hits}")
    raise ValueError(
        f"unknown setting {key!r}: expected one of {sorted(_leaves(TRAIN_VIT_DEFAULTS))}"
    )


def make_config(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``configs/train_vit.yaml``, then ``config=file.yaml`` (merged group by group), then
    ``key=value`` overrides, validated by OmegaConf against :class:`trainers.config.ViTRecipe`.

    Raises:
        ValueError: an unknown or ambiguous key, a value of the wrong type, a missing or
            malformed config file.
    """
    overrides = {k if k == "config" else _dotted(k): v for k, v in (overrides or {}).items()}
    return make_recipe(ViTRecipe, TRAIN_VIT_DEFAULTS, overrides)


def check_config(cfg: dict[str, Any]) -> None:
    """Refuse settings outside their range before any work (``ValueError`` naming the key, the
    range expected and the value that came)."""
    d, o = cfg["data"], cfg["optim"]
    if not d["dataset"]:
        raise ValueError("train-vit: dataset=... is required (a folder made by optistate collect)")
    check_range("data.batch_size", d["batch_size"], at_least=1)
    check_range("data.test_per_terrain", d["test_per_terrain"], at_least=1)
    check_range("data.max_range", d["max_range"], above=0.0)
    check_range("data.flip_p", d["flip_p"], at_least=0.0, at_most=1.0)
    check_range("data.val_max_frames", d["val_max_frames"], at_least=1)
    check_range("optim.epochs", o["epochs"], at_least=1)
    check_range("optim.max_steps", o["max_steps"], at_least=1, nullable=True)
    check_range("optim.lr", o["lr"], above=0.0)
    check_range("optim.weight_decay", o["weight_decay"], at_least=0.0)
    check_range("optim.grad_clip", o["grad_clip"], above=0.0, nullable=True)
    check_range("logger.log_every", cfg["logger"]["log_every"], at_least=1)
    check_range("logger.recon_frames", cfg["logger"]["recon_frames"], at_least=1)


# -- factories ------------------------------------------------------------------------------
class FrameSplit:
    """The depth frames of a dataset split by trajectory: ``train`` and ``val`` frame rows."""

    def __init__(self, ds: Dataset, train_ids: list[int], val_ids: list[int]) -> None:
        self.ds = ds
        self.frames_mm = ds.frames["depth_mm"]  # memory-mapped (m, H, W) int16
        tid = ds.frames["traj_id"]
        self.train_ids, self.val_ids = train_ids, val_ids
        self.train = torch.nonzero(torch.isin(tid, torch.tensor(train_ids))).reshape(-1)
        self.val = torch.nonzero(torch.isin(tid, torch.tensor(val_ids))).reshape(-1)

    def batch(self, rows: torch.Tensor) -> torch.Tensor:
        """int16 millimetres (B, H, W) of the given frame rows."""
        return self.frames_mm[torch.sort(rows).values]


def make_split(cfg: dict[str, Any]) -> FrameSplit:
    """Train/validation frames, split by trajectory (``split_trajectories``: held out per
    terrain). Where no terrain has two trajectories, one whole trajectory is held out instead.

    Raises:
        ValueError: no dataset given, a dataset without frames or with a single trajectory.
    """
    d = cfg["data"]
    if not d["dataset"]:
        raise ValueError("train-vit: dataset=... is required (a folder made by optistate collect)")
    ds = open_dataset(d["dataset"])
    if ds.frames.shape[0] == 0:
        raise ValueError(f"dataset {ds.root} has no depth frames: collect it with depth=true")
    train, val = split_trajectories(ds, int(d["test_per_terrain"]), int(d["split_seed"]))
    if not val:
        ids = ds.trajectory_ids().tolist()
        if len(ids) < 2:
            raise ValueError(
                f"dataset {ds.root} has a single trajectory: validation needs a held-out one"
            )
        g = torch.Generator().manual_seed(int(d["split_seed"]))
        held = ids[int(torch.randint(len(ids), (1,), generator=g))]
        train, val = [i for i in ids if i != held], [held]
        log.warning(
            "no terrain of %s has two trajectories: holding out trajectory %d (%s) whole",
            ds.root, held, ds.trajectory_terrains()[held],
        )  # fmt: skip
    split = FrameSplit(ds, train, val)
    if len(split.train) == 0 or len(split.val) == 0:
        raise ValueError(f"dataset {ds.root}: a split without frames (train {train}, val {val})")
    log.info("frames: %d train (trajectories %s), %d validation (trajectories %s)",
             len(split.train), train, len(split.val), val)  # fmt: skip
    return split


def make_model(cfg: dict[str, Any]) -> ViTAutoencoder:
    return ViTAutoencoder(ViTConfig.from_dict(cfg["model"])).to(cfg["device"])


def make_augment(cfg: dict[str, Any]) -> AugmentConfig | None:
    d = cfg["data"]
    if not d["augment"]:
        return None
    return AugmentConfig(d["rotation_deg"], d["flip_p"], tuple(d["zoom"]))


def make_optimizer(model: torch.nn.Module, cfg: dict[str, Any]) -> torch.optim.Optimizer:
    """AdamW (the paper's: lr 4e-4, betas 0.9/0.95, weight decay 0.1 on weight matrices)."""
    o = cfg["optim"]
    decay = [p for p in model.parameters() if p.ndim >= 2]
    rest = [p for p in model.parameters() if p.ndim < 2]
    groups = [
        {"params": decay, "weight_decay": float(o["weight_decay"])},
        {"params": rest, "weight_decay": 0.0},
    ]
    betas = tuple(float(b) for b in o["betas"])
    return torch.optim.AdamW(groups, lr=float(o["lr"]), betas=betas)  # type: ignore[arg-type]


def make_loss(cfg: dict[str, Any]) -> torch.nn.Module:
    kind = cfg["loss"]["type"]
    if kind != "mse":
        raise ValueError(f"loss.type: expected 'mse' (the paper's), got {kind!r}")
    return torch.nn.MSELoss()


def make_logger(cfg: dict[str, Any]):
    out = Path(cfg["out"])
    logger = CSVLogger(exp_name=cfg["logger"]["exp_name"], log_dir=str(out / "logs"))
    logger.log_hparams({k: json.dumps(v) for k, v in cfg.items()})
    return logger


# -- the recipe -----------------------------------------------------------------------------
def _batches(rows: torch.Tensor, bs: int, g: torch.Generator) -> Iterator[torch.Tensor]:
    perm = rows[torch.randperm(len(rows), generator=g)]
    for i in range(0, len(perm), bs):
        yield perm[i : i + bs]


def _val_rows(split: FrameSplit, cap: int) -> torch.Tensor:
    rows = split.val
    if len(rows) > cap:
        rows = rows[torch.linspace(0, len(rows) - 1, cap).round().long()]
    return rows


@torch.no_grad()
def _validate(model, loss_fn, split, rows, bs, max_range, device) -> float:
    model.eval()
    total, n = 0.0, 0
    for i in range(0, len(rows), bs):
        x = normalise_mm(split.batch(rows[i : i + bs]), max_range).to(device)
        recon, _ = model(x)
        total += float(loss_fn(recon, x)) * x.shape[0]
        n += x.shape[0]
    model.train()
    return total / max(n, 1)


def train(cfg: dict[str, Any]) -> dict[str, Any]:
    """Train per ``cfg`` (from :func:`make_config`); returns the run's summary."""
    check_config(cfg)
    if cfg["threads"]:
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(int(cfg["seed"]))
    out = Path(cfg["out"])
    out.mkdir(parents=True, exist_ok=True)
    device = cfg["device"]
    split = make_split(cfg)
    model = make_model(cfg)
    aug = make_augment(cfg)
    opt = make_optimizer(model, cfg)
    loss_fn = make_loss(cfg)
    logger = make_logger(cfg)
    g = torch.Generator().manual_seed(int(cfg["seed"]))
    d, o, lg, ck = cfg["data"], cfg["optim"], cfg["logger"], cfg["checkpoint"]
    bs, max_range = int(d["batch_size"]), float(d["max_range"])
    epochs, max_steps = int(o["epochs"]), o["max_steps"]
    if bs < 1 or epochs < 1:
        raise ValueError(f"batch_size and epochs: expected at least 1, got {bs}, {epochs}")
    val_rows = _val_rows(split, int(d["val_max_frames"]))
    steps_per_epoch = math.ceil(len(split.train) / bs)
    total = (
        steps_per_epoch * epochs
        if max_steps is None
        else min(int(max_steps), steps_per_epoch * epochs)
    )
    meta = {"dataset": str(split.ds.root), "train_trajectories": split.train_ids,
            "val_trajectories": split.val_ids, "trainer_config": cfg}  # fmt: skip
    train_curve: list[tuple[int, float]] = []
    val_curve: list[tuple[int, float]] = []
    best = math.inf
    step = 0
    bar = tqdm(total=total, unit="step", desc="train-vit", disable=not lg["progress"],
               file=sys.stderr)  # fmt: skip
    model.train()
    for epoch in range(epochs):
        running = []
        for rows in _batches(split.train, bs, g):
            if step >= total:
                break
            x = normalise_mm(split.batch(rows), max_range)
            if aug is not None:
                x = augment(x, g, aug)
            x = x.to(device)
            recon, _ = model(x)
            loss = loss_fn(recon, x)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if o["grad_clip"]:
                torch.nn.utils.clip_grad_norm_(model.parameters(), float(o["grad_clip"]))
            opt.step()
            step += 1
            value = loss.item()
            if not math.isfinite(value):
                raise FloatingPointError(f"train-vit: loss became {value} at step {step}")
            running.append(value)
            train_curve.append((step, value))
            if step % int(lg["log_every"]) == 0:
                logger.log_scalar("train/loss", value, step=step)
            bar.update(1)
            bar.set_postfix(epoch=epoch, loss=f"{value:.2e}")
        val = _validate(model, loss_fn, split, val_rows, bs, max_range, device)
        val_curve.append((step, val))
        logger.log_scalar("val/loss", val, step=step)
        logger.log_scalar("train/epoch_loss", float(np.mean(running)), step=step)
        info = {**meta, "epoch": epoch, "step": step, "val_loss": val,
                "train_loss": float(np.mean(running))}  # fmt: skip
        save_checkpoint(out / ck["last"], model, max_range, info)
        if val < best:
            best = val
            save_checkpoint(out / ck["best"], model, max_range, info)
        log.info("epoch %d: train loss %.3e, validation loss %.3e (best %.3e), %d steps",
                 epoch, np.mean(running), val, best, step)  # fmt: skip
        if step >= total:
            break
    bar.close()
    best_model, _ = load_checkpoint(out / ck["best"])
    plots = [
        plot_losses(out / "loss_curve.png", train_curve, val_curve),
        plot_reconstructions(
            out / "reconstructions.png", best_model, split, val_rows, int(lg["recon_frames"]),
            max_range,
        ),
    ]  # fmt: skip
    summary = {
        "out": str(out),
        "steps": step,
        "epochs": len(val_curve),
        "train_frames": len(split.train),
        "val_frames": len(split.val),
        "train_loss_first": train_curve[0][1],
        "train_loss_last": train_curve[-1][1],
        "val_loss": [v for _, v in val_curve],
        "best_val_loss": best,
        "best": str(out / ck["best"]),
        "last": str(out / ck["last"]),
        "plots": [str(p) for p in plots],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


# -- figures --------------------------------------------------------------------------------
def plot_losses(path: Path, train_curve, val_curve) -> Path:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 3.5))
    s, v = zip(*train_curve, strict=True)
    ax.plot(s, v, lw=0.8, label="train (per step, augmented)")
    if val_curve:
        s, v = zip(*val_curve, strict=True)
        ax.plot(s, v, "o-", label="validation (per epoch)")
    ax.set(xlabel="optimiser step", ylabel="MSE (normalised depth)", yscale="log",
           title="ViT autoencoder")  # fmt: skip
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@torch.no_grad()
def plot_reconstructions(
    path: Path,
    model: ViTAutoencoder,
    split: FrameSplit,
    val_rows: torch.Tensor,
    n: int,
    max_range: float,
) -> Path:
    """Validation frames (top) against the model's reconstructions (bottom), in metres."""
    plt = pyplot()

    n = max(1, min(n, len(val_rows)))
    rows = val_rows[torch.linspace(0, len(val_rows) - 1, n).round().long()]
    x = normalise_mm(split.batch(rows), max_range)
    model.eval()
    recon, _ = model(x.to(next(model.parameters()).device))
    orig_m = x[:, 0].numpy() * max_range
    rec_m = recon[:, 0].cpu().clamp(0, 1).numpy() * max_range
    vmax = float(max(orig_m.max(), 1e-3))
    fig, axes = plt.subplots(2, n, figsize=(2.4 * n, 5), squeeze=False)
    for j in range(n):
        for i, (img, name) in enumerate(((orig_m[j], "original"), (rec_m[j], "reconstruction"))):
            ax = axes[i, j]
            im = ax.imshow(img, cmap="viridis", vmin=0, vmax=vmax)
            ax.set_title(f"{name}\nframe {int(rows[j])}", fontsize=8)
            ax.axis("off")
    fig.colorbar(im, ax=axes, shrink=0.7, label="depth (m)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
