"""Depth encoder: a trained ViT checkpoint turned into frames → latents, online and offline.

Input convention (one definition for the env and for datasets):

1. a frame in metres (H, W), 0 = missing, is rounded to whole millimetres (``rint(d · 1000)``,
   clipped to [0, 32767]) — exactly what :func:`optistate_env.data.collect.collect` stores as
   ``depth_mm``; frames already in millimetres (int16, from a dataset) skip this step;
2. millimetres are divided by ``1000 · max_range`` and clipped to [0, 1]; missing pixels stay 0;
   non-finite or negative pixels are treated as missing and counted (``nonfinite_pixels``).

So the env's online latent of a frame and the offline latent of the same frame as stored in a
dataset are computed from the same float32 input and are equal bit for bit.

Precision (``load_encoder(path, precision=...)``, recorded in :attr:`DepthEncoder.meta`):
``"fp32"`` runs the model as trained; ``"bf16"`` runs :class:`~.fast.BF16Encoder`, the same
network in bfloat16, one frame at a time; ``"auto"`` (the default, what the env and
``optistate encode`` use) is ``"bf16"`` on CPUs with native bfloat16 and ``"fp32"`` elsewhere.
Online and offline latents are equal bit for bit when both sides resolve to the same precision.

Checkpoint layout (a plain dict, loaded with ``torch.load(path, weights_only=True)``)::

    schema          "optistate-vit-autoencoder"
    schema_version  1
    config          ViTConfig as a dict
    normalisation   {"max_range_m": float, "quantum_m": 0.001}
    state_dict      the ViTAutoencoder's parameters
    train           what produced it (epoch, step, losses, trainer settings); free-form
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from optistate_env.perception.fast import BF16Encoder, resolve_precision
from optistate_env.perception.vit import ViTAutoencoder, ViTConfig

__all__ = [
    "CHECKPOINT_SCHEMA",
    "CHECKPOINT_VERSION",
    "DEFAULT_MAX_RANGE",
    "DepthEncoder",
    "file_sha256",
    "load_checkpoint",
    "load_encoder",
    "metres_to_mm",
    "normalise_mm",
    "save_checkpoint",
]

CHECKPOINT_SCHEMA = "optistate-vit-autoencoder"
CHECKPOINT_VERSION = 1
DEFAULT_MAX_RANGE = 5.0  # m: the simulated camera's max range (sim.depth.DepthConfig)
MM_PER_M = 1000.0
_MM_MAX = 32767  # int16, as datasets store frames
_KEYS = ("schema", "schema_version", "config", "normalisation", "state_dict")


def metres_to_mm(frames_m: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Depth in metres (float) -> whole millimetres as float32, the dataset's rounding
    (``rint``, half to even, clipped to [0, 32767]); non-finite pixels become 0 (missing).
    Returns (mm, number of non-finite or negative pixels)."""
    x = frames_m.to(torch.float32)
    bad = ~torch.isfinite(x) | (x < 0)
    n_bad = int(bad.sum())
    if n_bad:
        x = torch.where(bad, torch.zeros_like(x), x)
    return torch.round(x * MM_PER_M).clamp_(0, _MM_MAX), n_bad


def normalise_mm(frames_mm: torch.Tensor, max_range: float) -> torch.Tensor:
    """Millimetres (B, H, W) -> the network's input (B, 1, H, W) in [0, 1] (missing stays 0)."""
    x = frames_mm.to(torch.float32).clamp(min=0) / float(max_range * MM_PER_M)
    return x.clamp_(0.0, 1.0)[:, None]


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(
    path: str | Path,
    model: ViTAutoencoder,
    max_range: float = DEFAULT_MAX_RANGE,
    train: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint (atomically: a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ckpt = {
        "schema": CHECKPOINT_SCHEMA,
        "schema_version": CHECKPOINT_VERSION,
        "config": model.config.to_dict(),
        "normalisation": {"max_range_m": float(max_range), "quantum_m": 1.0 / MM_PER_M},
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "train": train or {},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(
    path: str | Path, expected_config: dict[str, Any] | None = None
) -> tuple[ViTAutoencoder, dict[str, Any]]:
    """Load a checkpoint into a model (eval mode) and return it with the checkpoint dict.

    Args:
        path: a file written by :func:`save_checkpoint`.
        expected_config: optional ViT settings the checkpoint must have (e.g. a GRU trained on
            128-d latents passes ``{"embed_dim": 128}``).

    Raises:
        ValueError: not a checkpoint, another schema or version, a config that is unknown,
            invalid, differs from ``expected_config`` or does not match the stored weights,
            or a bad normalisation — the message names which.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"encoder checkpoint {str(path)!r}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle errors of every kind: not ours, or not weights-only
        raise ValueError(
            f"encoder checkpoint {str(path)!r}: not a loadable weights-only checkpoint ({e})"
        ) from None
    if not isinstance(ckpt, dict):
        raise ValueError(f"encoder checkpoint {path}: expected a dict, got {type(ckpt).__name__}")
    if ckpt.get("schema") != CHECKPOINT_SCHEMA:
        raise ValueError(
            f"encoder checkpoint {path}: schema {ckpt.get('schema')!r}, expected "
            f"{CHECKPOINT_SCHEMA!r}"
        )
    if ckpt.get("schema_version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"encoder checkpoint {path}: schema version {ckpt.get('schema_version')!r}, this "
            f"version reads {CHECKPOINT_VERSION}: retrain or convert it"
        )
    missing = [k for k in _KEYS if k not in ckpt]
    if missing:
        raise ValueError(f"encoder checkpoint {path}: missing entries {missing}")
    raw = ckpt["config"]
    if not isinstance(raw, dict):
        raise ValueError(f"encoder checkpoint {path}: config is not a mapping")
    try:
        config = ViTConfig.from_dict(raw)
    except (TypeError, ValueError) as e:
        raise ValueError(f"encoder checkpoint {path}: bad config: {e}") from None
    if expected_config:
        diff = {k: (raw.get(k), v) for k, v in expected_config.items() if raw.get(k, object()) != v}
        if diff:
            detail = ", ".join(
                f"{k} {got!r} (expected {want!r})" for k, (got, want) in diff.items()
            )
            raise ValueError(f"encoder checkpoint {path}: config differs: {detail}")
    norm = ckpt["normalisation"]
    mr = norm.get("max_range_m") if isinstance(norm, dict) else None
    if not (isinstance(mr, float) and math.isfinite(mr) and 0 < mr <= 100):
        raise ValueError(f"encoder checkpoint {path}: bad normalisation {norm!r}")
    if norm.get("quantum_m") != 1.0 / MM_PER_M:
        raise ValueError(
            f"encoder checkpoint {path}: input quantum {norm.get('quantum_m')!r} m, this version "
            f"encodes whole millimetres ({1.0 / MM_PER_M} m)"
        )
    model = ViTAutoencoder(config)
    try:
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as e:
        first = str(e).strip().splitlines()
        raise ValueError(
            f"encoder checkpoint {path}: its weights do not match its config {raw} "
            f"({' '.join(first[:3])[:400]})"
        ) from None
    model.eval()
    return model, ckpt


class DepthEncoder:
    """Frames → latents with a trained ViT (eval mode, no gradients, CPU).

    Attributes:
        latent_dim: D (128 for the paper's ViT).
        max_range: metres mapped to 1.0.
        nonfinite_pixels: pixels seen non-finite or negative and treated as missing.
        path, sha256: the checkpoint file and its hash (None for an in-memory model).
        precision: ``"fp32"`` or ``"bf16"``, resolved from the ``precision`` argument
            (``"auto"``: bf16 where the CPU has native bfloat16, see :mod:`.fast`).
        meta: the checkpoint's schema, schema_version, config and normalisation, and the
            precision.
    """

    def __init__(
        self,
        model: ViTAutoencoder,
        max_range: float = DEFAULT_MAX_RANGE,
        path: str | Path | None = None,
        meta: dict[str, Any] | None = None,
        precision: str = "auto",
    ) -> None:
        self.model = model.eval()
        self.precision = resolve_precision(precision)
        self._fast = BF16Encoder(self.model) if self.precision == "bf16" else None
        self.max_range = float(max_range)
        self.latent_dim = int(model.latent_dim)
        self.frame_shape = (model.config.img_size, model.config.img_size)
        self.path = None if path is None else Path(path)
        self.sha256 = None if path is None else file_sha256(path)
        self.meta = meta or {
            "schema": CHECKPOINT_SCHEMA,
            "schema_version": CHECKPOINT_VERSION,
            "config": model.config.to_dict(),
            "normalisation": {"max_range_m": self.max_range, "quantum_m": 1.0 / MM_PER_M},
        }
        self.meta = {**self.meta, "precision": self.precision}
        self.nonfinite_pixels = 0

    def _check_shape(self, shape: tuple[int, ...]) -> None:
        if len(shape) != 3 or tuple(shape[1:]) != self.frame_shape:
            raise ValueError(
                f"depth frames: expected (B, {self.frame_shape[0]}, {self.frame_shape[1]}), "
                f"got {tuple(shape)}"
            )

    def _run(self, mm: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            x = normalise_mm(mm, self.max_range)
            if self._fast is None:
                return self.model.encode(x)
            # one frame at a time: a frame's latent never depends on its batch
            return torch.cat([self._fast(x[i : i + 1]) for i in range(x.shape[0])])

    def encode_batch(self, frames: np.ndarray | torch.Tensor) -> np.ndarray:
        """Depth frames in metres (B, H, W) (0 = missing) -> latents (B, D) float32."""
        x = torch.as_tensor(np.asarray(frames) if not torch.is_tensor(frames) else frames)
        self._check_shape(tuple(x.shape))
        mm, bad = metres_to_mm(x)
        self.nonfinite_pixels += bad
        return self._run(mm).numpy().astype(np.float32, copy=False)

    def encode_mm_batch(self, frames_mm: np.ndarray | torch.Tensor) -> np.ndarray:
        """Frames in whole millimetres (B, H, W), e.g. a dataset's int16 ``depth_mm`` -> (B, D)."""
        x = torch.as_tensor(np.asarray(frames_mm) if not torch.is_tensor(frames_mm) else frames_mm)
        self._check_shape(tuple(x.shape))
        if x.is_floating_point():
            raise ValueError("encode_mm_batch: expected integer millimetres (e.g. int16)")
        return self._run(x).numpy().astype(np.float32, copy=False)

    def encode(self, frame: np.ndarray) -> np.ndarray:
        """One frame in metres (H, W) float32 (0 = missing) -> latent (D,) float32."""
        f = np.asarray(frame)
        if f.ndim != 2:
            raise ValueError(f"depth frame: expected (H, W), got shape {f.shape}")
        return self.encode_batch(f[None])[0]


def load_encoder(
    path: str | Path, expected_config: dict[str, Any] | None = None, precision: str = "auto"
) -> DepthEncoder:
    """The encoder of a ViT autoencoder checkpoint (refusals: see :func:`load_checkpoint`;
    ``precision``: ``"auto"``, ``"fp32"`` or ``"bf16"``, see :class:`DepthEncoder`)."""
    precision = resolve_precision(precision)  # refuse a bad value before reading the file
    model, ckpt = load_checkpoint(path, expected_config)
    meta = {k: ckpt[k] for k in ("schema", "schema_version", "config", "normalisation")}
    return DepthEncoder(
        model, ckpt["normalisation"]["max_range_m"], path=path, meta=meta, precision=precision
    )
