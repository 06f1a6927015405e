"""``optistate encode``: run a trained encoder over every frame of a dataset, attach the latents.

The stored int16 millimetre frames go to :meth:`DepthEncoder.encode_mm_batch` as they are, so a
frame's offline latent equals the env's online latent of the same frame (see
:mod:`optistate_env.perception.encoder`). The latents are attached with
:func:`optistate_env.data.dataset.write_latents`, with the checkpoint's path, sha256, config and
normalisation recorded in the dataset's ``meta.json``.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from optistate_env.data.dataset import open_dataset, write_latents
from optistate_env.perception.encoder import load_encoder

__all__ = ["ENCODE_DEFAULTS", "ENCODE_HELP", "encode_dataset"]

log = logging.getLogger(__name__)

ENCODE_DEFAULTS: dict[str, Any] = {
    "dataset": None,  # dataset folder (required)
    "checkpoint": None,  # ViT checkpoint (required), e.g. runs/vit/best.pt
    "batch_size": 64,  # frames per encoder call
    "precision": "auto",  # "auto" (bf16 on CPUs with native bfloat16), "fp32" or "bf16"
    "progress": True,
}

# One line per setting: `optistate encode --help` prints these beside the defaults.
ENCODE_HELP: dict[str, str] = {
    "dataset": "dataset folder with depth frames (optistate collect depth=true); required",
    "checkpoint": "ViT checkpoint (optistate train-vit), e.g. runs/vit/best.pt; required",
    "batch_size": "frames per encoder call",
    "precision": "auto (bf16 on CPUs with native bfloat16) | fp32 | bf16",
    "progress": "show a progress bar",
}


def encode_dataset(cfg: dict[str, Any]) -> dict[str, Any]:
    """Encode every frame of ``cfg["dataset"]`` with ``cfg["checkpoint"]`` and attach the
    latents. Returns a summary (frames, latent_dim, sha256).

    Raises:
        ValueError: a missing setting, an unknown one, a dataset without depth frames, or a
            dataset/checkpoint refused on load.
    """
    unknown = sorted(set(cfg) - set(ENCODE_DEFAULTS))
    if unknown:
        raise ValueError(
            f"encode: unknown setting(s) {unknown}: expected {sorted(ENCODE_DEFAULTS)}"
        )
    cfg = {**ENCODE_DEFAULTS, **cfg}
    for key in ("dataset", "checkpoint"):
        if not cfg[key]:
            raise ValueError(f"encode: {key}=... is required")
    bs = int(cfg["batch_size"])
    if bs < 1:
        raise ValueError(f"encode: batch_size: expected at least 1, got {bs}")
    ds = open_dataset(cfg["dataset"])
    if ds.frames.shape[0] == 0:
        raise ValueError(
            f"encode: dataset {ds.root} has no depth frames, nothing to encode: collect it with "
            "depth=true (optistate collect depth=true ...)"
        )
    ckpt_path = Path(cfg["checkpoint"]).resolve()
    encoder = load_encoder(ckpt_path, precision=str(cfg["precision"]))
    frames = ds.frames["depth_mm"]
    m = frames.shape[0]
    latents = torch.zeros((m, encoder.latent_dim), dtype=torch.float32)
    bar = tqdm(total=m, unit="frame", desc="encode", disable=not cfg["progress"], file=sys.stderr)
    for start in range(0, m, bs):
        stop = min(start + bs, m)
        latents[start:stop] = torch.from_numpy(encoder.encode_mm_batch(frames[start:stop]))
        bar.update(stop - start)
    bar.close()
    meta = {"checkpoint": str(ckpt_path), "sha256": encoder.sha256, **encoder.meta}
    write_latents(ds.root, latents, meta)
    log.info("encoded %d frames of %s with %s (sha256 %s)", m, ds.root, ckpt_path,
             encoder.sha256[:12])  # fmt: skip
    return {
        "dataset": str(ds.root),
        "frames": m,
        "latent_dim": encoder.latent_dim,
        "checkpoint": str(ckpt_path),
        "sha256": encoder.sha256,
        "precision": encoder.precision,
    }
