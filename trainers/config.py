"""The training recipes' settings: YAML files in ``configs/``, typed by structured configs.

The values of a recipe live in one place, its file in ``configs/`` (``train_gru.yaml``,
``train_gru_tuned.yaml``, ``train_vit.yaml``); the dataclasses here give only its shape and the
type of every setting (no values: each field is OmegaConf's ``MISSING``, so a file that leaves
a key out is refused). :func:`make_recipe` builds the settings a trainer runs with on the
machinery every command's settings go through (:func:`optistate_env.overrides.make_settings`,
``OmegaConf.structured`` + ``OmegaConf.merge``): the recipe's file (every key), then
``config=FILE.yaml`` if given (merged group by group), then the ``key=value`` overrides
(``optim.lr=1e-3``), each layer validated as it is merged; an unknown key or a value of the
wrong type is a ``ValueError`` of one line naming the key and the type expected
(``optim.steps: expected an integer, got 'abc'``).

``configs/`` sits at the repository root, beside this package; the install commands (README,
``.ci/run``) install the checkout in editable mode (``pip install -e .``), so it is found there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import MISSING

from optistate_env.overrides import make_settings

__all__ = [
    "CONFIGS",
    "GRURecipe",
    "ViTRecipe",
    "config_path",
    "load_recipe_file",
    "make_recipe",
]

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def config_path(name: str) -> Path:
    """``configs/{name}`` of this checkout.

    Raises:
        ValueError: the file is not there (an install without the repository's ``configs/``).
    """
    path = CONFIGS / name
    if not path.is_file():
        raise ValueError(
            f"training config {str(path)!r} not found: the recipes live in the repository's "
            "configs/ folder; install from a checkout with pip install -e ."
        )
    return path


# -- the schemas (types only; the values are in configs/) -------------------------------------
@dataclass
class GRUData:
    dataset: str = MISSING
    window: int = MISSING
    test_per_terrain: int = MISSING
    split_seed: int = MISSING
    validation: str | None = MISSING


@dataclass
class GRUModel:  # the fields of optistate_env.learning.gru.GRUConfig a recipe sets
    variant: str = MISSING
    hidden: int = MISSING
    layers: int = MISSING
    contact: bool = MISSING
    residual: str = MISSING
    relative_pose: bool = MISSING
    normaliser: str = MISSING
    dropout: float = MISSING
    mu_head: str = MISSING
    mu_hidden: int = MISSING
    base: str = MISSING


@dataclass
class GRUOptim:
    lr: float = MISSING
    weight_decay: float = MISSING
    batch_size: int = MISSING
    steps: int = MISSING
    scheduler: str = MISSING
    grad_clip: float | None = MISSING


@dataclass
class GRULoss:
    mu: str = MISSING
    mu_weight: float = MISSING
    mu_calibration: float = MISSING


@dataclass
class GRUGate:
    score: str = MISSING
    quantile: float = MISSING


@dataclass
class GRULogger:
    out: str = MISSING
    exp_name: str = MISSING
    log_every: int = MISSING
    progress: bool = MISSING


@dataclass
class GRUCheckpoint:
    dir: str | None = MISSING
    eval_every: int = MISSING
    eval_max_windows: int | None = MISSING
    patience: int | None = MISSING
    resume: str | None = MISSING


@dataclass
class GRURecipe:
    """``optistate train-gru``: ``configs/train_gru.yaml`` (the paper's) and
    ``configs/train_gru_tuned.yaml`` (the CPU-budget recipe)."""

    seed: int = MISSING
    threads: int | None = MISSING
    workers: int = MISSING
    address: str | None = MISSING
    data: GRUData = field(default_factory=GRUData)
    model: GRUModel = field(default_factory=GRUModel)
    optim: GRUOptim = field(default_factory=GRUOptim)
    loss: GRULoss = field(default_factory=GRULoss)
    gate: GRUGate = field(default_factory=GRUGate)
    logger: GRULogger = field(default_factory=GRULogger)
    checkpoint: GRUCheckpoint = field(default_factory=GRUCheckpoint)


@dataclass
class ViTData:
    dataset: str | None = MISSING
    test_per_terrain: int = MISSING
    split_seed: int = MISSING
    batch_size: int = MISSING
    max_range: float = MISSING
    augment: bool = MISSING
    rotation_deg: float = MISSING
    flip_p: float = MISSING
    zoom: list[float] = MISSING
    val_max_frames: int = MISSING


@dataclass
class ViTModel:  # the fields of optistate_env.perception.vit.ViTConfig
    img_size: int = MISSING
    patch_size: int = MISSING
    in_chans: int = MISSING
    embed_dim: int = MISSING
    depth: int = MISSING
    num_heads: int = MISSING
    mlp_ratio: float = MISSING
    decoder_embed_dim: int = MISSING
    decoder_depth: int = MISSING
    decoder_num_heads: int = MISSING


@dataclass
class ViTOptim:
    lr: float = MISSING
    weight_decay: float = MISSING
    betas: list[float] = MISSING
    epochs: int = MISSING
    max_steps: int | None = MISSING
    grad_clip: float | None = MISSING


@dataclass
class ViTLoss:
    type: str = MISSING


@dataclass
class ViTLogger:
    exp_name: str = MISSING
    log_every: int = MISSING
    progress: bool = MISSING
    recon_frames: int = MISSING


@dataclass
class ViTCheckpoint:
    best: str = MISSING
    last: str = MISSING


@dataclass
class ViTRecipe:
    """``optistate train-vit``: ``configs/train_vit.yaml``."""

    seed: int = MISSING
    out: str = MISSING
    threads: int | None = MISSING
    device: str = MISSING
    data: ViTData = field(default_factory=ViTData)
    model: ViTModel = field(default_factory=ViTModel)
    optim: ViTOptim = field(default_factory=ViTOptim)
    loss: ViTLoss = field(default_factory=ViTLoss)
    logger: ViTLogger = field(default_factory=ViTLogger)
    checkpoint: ViTCheckpoint = field(default_factory=ViTCheckpoint)


# -- building a recipe -------------------------------------------------------------------------
def make_recipe(
    schema: type, base: Mapping[str, Any], overrides: Mapping[str, Any]
) -> dict[str, Any]:
    """``base`` (a recipe's complete settings), then ``config=FILE`` (if given), then the other
    ``key=value`` overrides (dotted keys), merged and validated by OmegaConf against
    ``schema`` (:func:`optistate_env.overrides.make_settings`); returns plain dicts and lists.

    Raises:
        ValueError: one line: an unknown key (with the valid ones), a value of the wrong type
            (``optim.lr: expected a number, got 'abc'``), a missing or malformed config file, a
            key without a value.
    """
    return make_settings(schema, overrides, base=base)


def load_recipe_file(schema: type, name: str) -> dict[str, Any]:
    """The complete settings of ``configs/{name}``, validated against ``schema``.

    Raises:
        ValueError: the file is missing, incomplete or has a value of the wrong type.
    """
    return make_recipe(schema, {}, {"config": str(config_path(name))})
