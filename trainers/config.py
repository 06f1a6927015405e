"""The training recipes' settings: YAML files in ``configs/``, typed by structured configs.

The values of a recipe live in one place, its file in ``configs/`` (``train_gru.yaml``,
``train_gru_tuned.yaml``, ``train_vit.yaml``); the dataclasses here give only its shape and the
type of every setting (no values: each field is OmegaConf's ``MISSING``). :func:`make_recipe`
builds the settings a trainer runs with, the way TorchRL's recipes do, with OmegaConf
(``OmegaConf.structured`` + ``OmegaConf.merge``):

1. the recipe's file (every key, checked complete),
2. ``config=FILE.yaml`` if given (merged group by group: a group keeps the keys FILE leaves out),
3. the ``key=value`` overrides (dotted keys: ``optim.lr=1e-3``),

each layer validated against the schema as it is merged: an unknown key or a value of the wrong
type is a ``ValueError`` of one line naming the key and the type expected
(``optim.steps: expected an integer, got 'abc'``). Before OmegaConf sees a value, the spellings
of the command line are read as the other commands read them (:mod:`optistate_env.overrides`):
``1e-5`` (text to YAML) is a number, a whole ``2e3`` or ``2.0`` is an integer, ``0.9,1.1`` is a
list; a boolean must be ``true`` or ``false`` (OmegaConf alone would take ``1`` or ``yes``) and a
number must be finite. Hydra's override grammar is not used: it reads ``a,b`` as a sweep.

``configs/`` sits at the repository root, beside this package; the install commands (README,
``.ci/run``) install the checkout in editable mode (``pip install -e .``), so it is found there.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from omegaconf import MISSING, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from optistate_env.overrides import read_config_file

__all__ = [
    "CONFIGS",
    "GRURecipe",
    "ViTRecipe",
    "config_path",
    "load_recipe_file",
    "make_recipe",
    "optional_examples",
    "setting_types",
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
    resume: str | None = MISSING


@dataclass
class GRURecipe:
    """``optistate train-gru``: ``configs/train_gru.yaml`` (the paper's) and
    ``configs/train_gru_tuned.yaml`` (the CPU-budget recipe)."""

    seed: int = MISSING
    threads: int | None = MISSING
    data: GRUData = field(default_factory=GRUData)
    model: GRUModel = field(default_factory=GRUModel)
    optim: GRUOptim = field(default_factory=GRUOptim)
    loss: GRULoss = field(default_factory=GRULoss)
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


# -- types of the settings ---------------------------------------------------------------------
@dataclass(frozen=True)
class _Kind:
    """A setting's type: ``base`` (bool, int, float, str), a list of ``base``, or a group."""

    base: type | None  # None: a group
    is_list: bool = False
    optional: bool = False
    group: type | None = None  # the group's dataclass


def _kind(hint: Any) -> _Kind:
    optional = False
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        optional = True
        (hint,) = (a for a in args if a is not type(None))
    if dataclasses.is_dataclass(hint):
        return _Kind(None, group=hint)
    if typing.get_origin(hint) is list:
        return _Kind(typing.get_args(hint)[0], is_list=True, optional=optional)
    return _Kind(hint, optional=optional)


def _fields(schema: type) -> dict[str, _Kind]:
    hints = typing.get_type_hints(schema)
    return {f.name: _kind(hints[f.name]) for f in dataclasses.fields(schema)}


def setting_types(schema: type, prefix: str = "") -> dict[str, _Kind]:
    """Every setting of ``schema`` by dotted key (groups and leaves), with its type."""
    out: dict[str, _Kind] = {}
    for name, kind in _fields(schema).items():
        out[prefix + name] = kind
        if kind.group is not None:
            out.update(setting_types(kind.group, f"{prefix}{name}."))
    return out


def optional_examples(schema: type) -> dict[str, Any]:
    """The numeric settings that may be null, each with an example of the type they take
    otherwise (``{"optim.grad_clip": 1.0}``): what ``optistate COMMAND --help`` and the tests
    read (:func:`optistate_env.cli.command_settings`)."""
    return {
        k: kind.base(1)
        for k, kind in setting_types(schema).items()
        if kind.optional and not kind.is_list and kind.base in (int, float)
    }


_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
_PLURAL = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}


def _expected(key: str, kind: _Kind, example: Any = None) -> str:
    null = " (or null)" if kind.optional else ""
    if kind.group is not None:
        names = ", ".join(f"{key}.{f.name}" for f in dataclasses.fields(kind.group))
        return f"a group of settings ({names})"
    if kind.is_list:
        e = f" (e.g. {','.join(str(x) for x in example)})" if isinstance(example, list) else ""
        return f"a list of {_PLURAL[kind.base]}{null}{e}"
    return f"{_WORDS[kind.base]}{null}"


# -- reading values as the command line writes them --------------------------------------------
class _Refused(ValueError):
    """A value that cannot be of its setting's type (the key and the value ride along)."""

    def __init__(self, key: str, value: Any) -> None:
        super().__init__(key)
        self.key, self.value = key, value


def _scalar(key: str, base: type, value: Any) -> Any:
    if value is None or base is str:
        return value  # null: OmegaConf checks it is allowed; text: OmegaConf converts numbers
    if base is bool:
        if isinstance(value, bool):
            return value
        raise _Refused(key, value)
    if isinstance(value, bool):
        raise _Refused(key, value)
    number = value
    if isinstance(value, str):
        try:
            number = float(value.strip())
        except ValueError:
            raise _Refused(key, value) from None
    if not isinstance(number, (int, float)) or not math.isfinite(number):
        raise _Refused(key, value)
    if base is int:
        if isinstance(number, float) and not number.is_integer():
            raise _Refused(key, value)
        return int(number)
    return float(number)


def _normalise(schema: type, values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``values`` with the command line's spellings read as their settings' types (keys the
    schema lacks pass through: OmegaConf refuses them)."""
    kinds = _fields(schema)
    out: dict[str, Any] = {}
    for name, value in values.items():
        key, kind = f"{prefix}{name}", kinds.get(str(name))
        if kind is None:
            out[name] = value
        elif kind.group is not None:
            if not isinstance(value, Mapping):
                raise _Refused(key, value)
            out[name] = _normalise(kind.group, value, f"{key}.")
        elif kind.is_list and value is not None:
            items = value
            if isinstance(value, str):
                parts = [s.strip() for s in value.strip().strip("[]").split(",") if s.strip()]
                items = [_yaml_scalar(s) for s in parts]
            elif not isinstance(value, (list, tuple)):
                items = [value]
            try:
                out[name] = [_scalar(key, kind.base, x) for x in items]
            except _Refused:
                raise _Refused(key, value) from None
        else:
            out[name] = _scalar(key, kind.base, value)
    return out


def _yaml_scalar(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _nest(dotted: Mapping[str, Any]) -> dict[str, Any]:
    """``{"optim.lr": 1e-3}`` -> ``{"optim": {"lr": 1e-3}}``."""
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        *groups, leaf = str(key).split(".")
        node = out
        for g in groups:
            node = node.setdefault(g, {})
            if not isinstance(node, dict):
                raise ValueError(f"setting {key!r}: {g!r} is given a value and a group")
        node[leaf] = value
    return out


def _value_at(values: Mapping[str, Any], key: str) -> Any:
    node: Any = values
    for part in key.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    return node


# -- building a recipe -------------------------------------------------------------------------
def make_recipe(
    schema: type, base: Mapping[str, Any], overrides: Mapping[str, Any]
) -> dict[str, Any]:
    """``base`` (a recipe's complete settings), then ``config=FILE`` (if given), then the other
    ``key=value`` overrides (dotted keys), merged and validated by OmegaConf against
    ``schema``; returns plain dicts and lists.

    Raises:
        ValueError: one line: an unknown key (with the valid ones), a value of the wrong type
            (``optim.lr: expected a number, got 'abc'``), a missing or malformed config file.
    """
    overrides = dict(overrides)
    path = overrides.pop("config", None)
    layers = [("", base)]
    if path is not None:
        layers.append((f"config file {str(path)!r}: ", read_config_file(path)))
    layers.append(("", _nest(overrides)))
    cfg = OmegaConf.structured(schema)
    kinds = setting_types(schema)
    for where, values in layers:
        try:
            cfg = OmegaConf.merge(cfg, _normalise(schema, values))
        except _Refused as e:
            expected = _expected(e.key, kinds[e.key], _value_at(base, e.key))
            raise ValueError(f"{where}{e.key}: expected {expected}, got {e.value!r}") from None
        except ConfigKeyError as e:
            valid = sorted(k for k, kind in kinds.items() if kind.group is None)
            raise ValueError(
                f"{where}unknown setting {e.full_key!r}: expected one of {valid}"
            ) from None
        except OmegaConfBaseException as e:
            key = str(e.full_key or "").split("[")[0]
            if key not in kinds:
                raise ValueError(f"{where}{' '.join(str(e).split())}") from None
            example = _value_at(base, key)
            raise ValueError(
                f"{where}{key}: expected {_expected(key, kinds[key], example)}, "
                f"got {_value_at(values, key)!r}"
            ) from None
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ValueError(f"training config: no value for {missing}")
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]


def load_recipe_file(schema: type, name: str) -> dict[str, Any]:
    """The complete settings of ``configs/{name}``, validated against ``schema``.

    Raises:
        ValueError: the file is missing, incomplete or has a value of the wrong type.
    """
    return make_recipe(schema, {}, {"config": str(config_path(name))})
