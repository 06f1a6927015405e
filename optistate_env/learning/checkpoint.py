"""GRU checkpoints: one ``torch.save`` dict of tensors and plain values, loaded with
``torch.load(..., weights_only=True)`` and checked before use.

Keys (:data:`REQUIRED_KEYS`): ``schema`` (``"optistate-gru"``), ``schema_version``,
``model_config`` (:class:`~optistate_env.learning.gru.GRUConfig` as a dict), ``config`` (the full
training config), ``input_names`` (the input layout, by column name), ``output_names`` (the 12
state components), ``feature_names`` (the dataset's 58 feature columns), ``normaliser``
(kind, shift/scale tensors, what it was fitted on), ``state_dict``, ``step``, ``metrics``.

A checkpoint of another schema, with missing keys, another feature layout, an input layout that
its model config does not produce, or normaliser statistics of the wrong shape is refused with a
``ValueError`` naming the reason; :func:`check_compatible` also refuses one that belongs to
another model config, input layout or normaliser than the caller's (used when resuming).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from optistate_env.conventions import FEATURE_NAMES, STATE_NAMES
from optistate_env.learning.gru import GRUConfig, GRUEstimator, Normaliser, input_layout

__all__ = [
    "CHECKPOINT_SCHEMA",
    "CHECKPOINT_VERSION",
    "REQUIRED_KEYS",
    "check_compatible",
    "load_checkpoint",
    "load_model",
    "save_checkpoint",
    "update_checkpoint",
]

CHECKPOINT_SCHEMA = "optistate-gru"
CHECKPOINT_VERSION = 1
REQUIRED_KEYS = (
    "schema",
    "schema_version",
    "model_config",
    "config",
    "input_names",
    "output_names",
    "feature_names",
    "normaliser",
    "state_dict",
    "step",
    "metrics",
)
_NORM_KEYS = ("kind", "in_shift", "in_scale", "out_shift", "out_scale", "fitted_on")


def save_checkpoint(
    path: str | Path,
    model: GRUEstimator,
    config: dict[str, Any] | None = None,
    step: int = 0,
    metrics: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model`` (config, layout, normaliser, weights) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "schema": CHECKPOINT_SCHEMA,
        "schema_version": CHECKPOINT_VERSION,
        "model_config": model.cfg.to_dict(),
        "config": config or {},
        "input_names": list(model.input_names),
        "output_names": list(STATE_NAMES),
        "feature_names": list(FEATURE_NAMES),
        "normaliser": model.normaliser.to_dict(),
        "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "step": int(step),
        "metrics": metrics or {},
        **(extra or {}),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(doc, tmp)
    tmp.replace(path)
    return path


def update_checkpoint(path: str | Path, **keys: Any) -> Path:
    """Add or replace top-level ``keys`` (plain values) of the checkpoint at ``path``, atomically;
    the weights and every other key are kept."""
    path = Path(path)
    doc = load_checkpoint(path)
    doc.update(keys)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(doc, tmp)
    tmp.replace(path)
    return path


def validate_checkpoint(doc: Any, where: str = "checkpoint") -> GRUConfig:
    """Check a loaded checkpoint dict; returns its model config. Raises ``ValueError``."""
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a dict saved by save_checkpoint, got {type(doc)}")
    if doc.get("schema") != CHECKPOINT_SCHEMA:
        raise ValueError(
            f"{where}: schema tag {doc.get('schema')!r} is not {CHECKPOINT_SCHEMA!r} (not a GRU "
            "checkpoint of this project)"
        )
    if doc.get("schema_version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{where}: schema version {doc.get('schema_version')!r}, this version reads "
            f"{CHECKPOINT_VERSION}: retrain it"
        )
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    if list(doc["feature_names"]) != list(FEATURE_NAMES):
        diff = [
            (i, a, b)
            for i, (a, b) in enumerate(zip(doc["feature_names"], FEATURE_NAMES, strict=False))
            if a != b
        ]
        raise ValueError(
            f"{where}: trained on other feature columns than this version's "
            f"({len(doc['feature_names'])} vs {len(FEATURE_NAMES)} columns; first differences "
            f"{diff[:3]})"
        )
    if list(doc["output_names"]) != list(STATE_NAMES):
        raise ValueError(f"{where}: output names {doc['output_names']} are not {list(STATE_NAMES)}")
    cfg = GRUConfig.from_dict(doc["model_config"])
    names, _ = input_layout(cfg)
    if list(doc["input_names"]) != names:
        raise ValueError(
            f"{where}: its input layout ({len(doc['input_names'])} columns) differs from the one "
            f"its model config builds ({len(names)} columns): first different "
            f"{_first_diff(doc['input_names'], names)}"
        )
    norm = doc["normaliser"]
    nmissing = [k for k in _NORM_KEYS if not isinstance(norm, dict) or k not in norm]
    if nmissing:
        raise ValueError(f"{where}: normaliser misses {nmissing}")
    for k, n in (
        ("in_shift", len(names)),
        ("in_scale", len(names)),
        ("out_shift", 12),
        ("out_scale", 12),
    ):
        v = norm[k]
        if not isinstance(v, torch.Tensor) or v.shape != (n,):
            raise ValueError(f"{where}: normaliser {k} should be a ({n},) tensor")
        if not torch.all(torch.isfinite(v)):
            raise ValueError(f"{where}: normaliser {k} is not finite")
    if norm["kind"] != cfg.normaliser:
        raise ValueError(f"{where}: normaliser kind {norm['kind']!r} != {cfg.normaliser!r}")
    if norm["fitted_on"].get("split", "train") != "train":
        raise ValueError(f"{where}: normaliser fitted on {norm['fitted_on'].get('split')!r}")
    return cfg


def _first_diff(a: list[str], b: list[str]) -> str:
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return f"column {i}: {x!r} vs {y!r}"
    return f"lengths {len(a)} vs {len(b)}"


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """``torch.load(path, weights_only=True)``, validated (:func:`validate_checkpoint`)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"GRU checkpoint not found: {str(path)!r}")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # unpickling refused or a corrupt file
        raise ValueError(f"{path}: not loadable with weights_only=True ({e})") from None
    validate_checkpoint(doc, str(path))
    return doc


def load_model(path_or_doc: str | Path | dict[str, Any]) -> GRUEstimator:
    """A :class:`GRUEstimator` in eval mode from a checkpoint path or a loaded dict."""
    doc = path_or_doc if isinstance(path_or_doc, dict) else load_checkpoint(path_or_doc)
    cfg = validate_checkpoint(doc)
    model = GRUEstimator(cfg, Normaliser.from_dict(doc["normaliser"]))
    try:
        model.load_state_dict(doc["state_dict"], strict=True)
    except RuntimeError as e:
        raise ValueError(f"checkpoint weights do not fit its model config: {e}") from None
    return model.eval()


def check_compatible(
    doc: dict[str, Any],
    model_config: GRUConfig,
    normaliser: Normaliser | None = None,
    data_config: dict[str, Any] | None = None,
) -> None:
    """Refuse (``ValueError`` with the reason) a checkpoint that belongs to another model
    config, input layout, normaliser or data config than the caller's."""
    cfg = validate_checkpoint(doc)
    if cfg != model_config:
        a, b = cfg.to_dict(), model_config.to_dict()
        diff = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
        raise ValueError(f"checkpoint is for another model config (checkpoint, ours): {diff}")
    names, _ = input_layout(model_config)
    if list(doc["input_names"]) != names:
        raise ValueError(
            f"checkpoint input layout differs: {_first_diff(doc['input_names'], names)}"
        )
    if normaliser is not None:
        theirs = Normaliser.from_dict(doc["normaliser"])
        if not theirs.equals(normaliser):
            raise ValueError(
                "checkpoint normaliser differs from the one fitted on this training split "
                f"(checkpoint fitted on {theirs.fitted_on}, ours on {normaliser.fitted_on})"
            )
    if data_config is not None:
        theirs_data = doc["config"].get("data", {})
        diff = {
            k: (theirs_data.get(k), v)
            for k, v in data_config.items()
            if k in theirs_data and theirs_data.get(k) != v
        }
        if diff:
            raise ValueError(f"checkpoint is for another data config (checkpoint, ours): {diff}")
