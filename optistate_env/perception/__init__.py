"""Perception: the ViT depth autoencoder (paper §II-E), its encoder for the env and datasets.

- :mod:`.vit` — the model (:class:`ViTAutoencoder`, :class:`ViTConfig`) and the training-time
  augmentation (:func:`augment`);
- :mod:`.encoder` — checkpoints (:func:`save_checkpoint`, :func:`load_checkpoint`) and
  :func:`load_encoder`, the frames → latents object the env and ``optistate encode`` use
  (:mod:`optistate_env.data.encode`: latents for every frame of a dataset).

See ``docs/perception.md``.
"""

from __future__ import annotations

from optistate_env.perception.encoder import (
    DepthEncoder,
    load_checkpoint,
    load_encoder,
    save_checkpoint,
)
from optistate_env.perception.vit import AugmentConfig, ViTAutoencoder, ViTConfig, augment

__all__ = [
    "AugmentConfig",
    "DepthEncoder",
    "ViTAutoencoder",
    "ViTConfig",
    "augment",
    "load_checkpoint",
    "load_encoder",
    "save_checkpoint",
]
