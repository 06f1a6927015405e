"""A ViT autoencoder for depth images, in plain torch (the paper's §II-E).

Encoder: the (1, 224, 224) normalised depth image is cut into 16×16 patches (a stride-16
convolution, 196 tokens of width 128), fixed 2-D sine-cosine position embeddings are added, and
4 pre-norm transformer blocks (4 heads, MLP ratio 4) follow. The latent ``L`` (128,) is the mean
of the encoder's output tokens, layer-normalised (see ``docs/perception.md`` for why pooling and
not a class token).

Decoder (MAE-like, the same hyperparameters): ``L`` is projected and broadcast to one token per
patch, the decoder's own position embeddings are added, 4 transformer blocks mix them, a linear
layer maps each token to its 16×16 patch pixels and the patches are put back together
(unpatchify). The decoder sees nothing but ``L``: the reconstruction loss trains exactly the
vector the estimator later consumes.

Augmentation (training only, :func:`augment`): random rotation, horizontal flip and zoom as one
affine warp (``affine_grid``/``grid_sample``, nearest neighbour so that missing pixels are not
blended into fake near depths), drawn from a ``torch.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "AugmentConfig",
    "ViTAutoencoder",
    "ViTConfig",
    "augment",
    "patchify",
    "unpatchify",
]


@dataclass(frozen=True)
class ViTConfig:
    """Architecture of :class:`ViTAutoencoder` (defaults: the paper's)."""

    img_size: int = 224
    patch_size: int = 16
    in_chans: int = 1  # grayscale depth
    embed_dim: int = 128  # = the latent's dimension
    depth: int = 4
    num_heads: int = 4
    mlp_ratio: float = 4.0
    decoder_embed_dim: int = 128
    decoder_depth: int = 4
    decoder_num_heads: int = 4

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "mlp_ratio":
                ok = isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 64
            else:
                ok = isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 4096
            if not ok:
                raise ValueError(f"ViT config {f.name}: expected a positive number, got {v!r}")
        if self.img_size % self.patch_size:
            raise ValueError(
                f"ViT config: img_size {self.img_size} is not a multiple of patch_size "
                f"{self.patch_size}"
            )
        for dim, heads, what in (
            (self.embed_dim, self.num_heads, "encoder"),
            (self.decoder_embed_dim, self.decoder_num_heads, "decoder"),
        ):
            if dim % heads:
                raise ValueError(
                    f"ViT config: {what} width {dim} is not divisible by its {heads} heads"
                )
        if self.embed_dim % 4 or self.decoder_embed_dim % 4:
            raise ValueError("ViT config: embedding widths must be multiples of 4 (2-D sin-cos)")

    @property
    def grid(self) -> int:
        """Patches per side (14 for 224 / 16)."""
        return self.img_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid**2

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ViTConfig:
        """Build from a mapping; unknown or missing keys raise ``ValueError`` naming them."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        missing = sorted(names - set(d))
        if unknown or missing:
            raise ValueError(
                f"ViT config: unknown keys {unknown}, missing keys {missing} "
                f"(expected exactly {sorted(names)})"
            )
        return cls(**d)


def sincos_pos_embed(dim: int, grid: int) -> torch.Tensor:
    """(grid², dim) fixed 2-D sine-cosine position embeddings (MAE's), row-major patch order."""

    def one_axis(d: int, pos: torch.Tensor) -> torch.Tensor:
        omega = 1.0 / 10000 ** (torch.arange(d // 2, dtype=torch.float64) / (d / 2))
        out = pos.reshape(-1, 1).double() * omega.reshape(1, -1)
        return torch.cat([torch.sin(out), torch.cos(out)], dim=1)

    ys, xs = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    emb = torch.cat([one_axis(dim // 2, ys), one_axis(dim // 2, xs)], dim=1)
    return emb.float()


def patchify(x: torch.Tensor, patch: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, (H/p)·(W/p), p·p·C), patches in row-major order."""
    b, c, h, w = x.shape
    gh, gw = h // patch, w // patch
    x = x.reshape(b, c, gh, patch, gw, patch)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(b, gh * gw, patch * patch * c)


def unpatchify(tokens: torch.Tensor, patch: int, channels: int, grid: int) -> torch.Tensor:
    """Inverse of :func:`patchify` for a square ``grid``: (B, grid², p·p·C) -> (B, C, H, W)."""
    b = tokens.shape[0]
    x = tokens.reshape(b, grid, grid, patch, patch, channels)
    return x.permute(0, 5, 1, 3, 2, 4).reshape(b, channels, grid * patch, grid * patch)


class Attention(nn.Module):
    """Multi-head self-attention (``scaled_dot_product_attention``)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class Block(nn.Module):
    """Pre-norm transformer block: x + MHSA(LN x), then x + MLP(LN x)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        hidden = int(dim * mlp_ratio)
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class ViTAutoencoder(nn.Module):
    """ViT encoder → latent (B, embed_dim) → MAE-like decoder → image (B, C, H, W).

    Inputs are normalised depth images in [0, 1] (see :mod:`optistate_env.perception.encoder`).
    """

    def __init__(self, config: ViTConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or ViTConfig()
        self.patch_embed = nn.Conv2d(
            c.in_chans, c.embed_dim, kernel_size=c.patch_size, stride=c.patch_size
        )
        self.register_buffer(
            "pos_embed", sincos_pos_embed(c.embed_dim, c.grid)[None], persistent=False
        )
        self.blocks = nn.ModuleList(
            [Block(c.embed_dim, c.num_heads, c.mlp_ratio) for _ in range(c.depth)]
        )
        self.norm = nn.LayerNorm(c.embed_dim)
        self.latent_norm = nn.LayerNorm(c.embed_dim)
        self.decoder_embed = nn.Linear(c.embed_dim, c.decoder_embed_dim)
        self.register_buffer(
            "decoder_pos_embed",
            sincos_pos_embed(c.decoder_embed_dim, c.grid)[None],
            persistent=False,
        )
        self.decoder_blocks = nn.ModuleList(
            [
                Block(c.decoder_embed_dim, c.decoder_num_heads, c.mlp_ratio)
                for _ in range(c.decoder_depth)
            ]
        )
        self.decoder_norm = nn.LayerNorm(c.decoder_embed_dim)
        self.decoder_pred = nn.Linear(c.decoder_embed_dim, c.patch_size**2 * c.in_chans)
        self.apply(self._init_weights)
        w = self.patch_embed.weight.data
        nn.init.xavier_uniform_(w.view(w.shape[0], -1))
        # The reconstruction starts at 0 (the inputs lie in [0, 0.2] for the simulated camera):
        # a Xavier-initialised output layer starts with a random image of variance ~0.7, and
        # the first tens of steps only undo it (30 steps: validation MSE 8e-3 against 7e-4).
        nn.init.zeros_(self.decoder_pred.weight)

    @staticmethod
    def _init_weights(m: nn.Module) -> None:
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)

    @property
    def latent_dim(self) -> int:
        return self.config.embed_dim

    def _check(self, x: torch.Tensor) -> None:
        c = self.config
        if x.ndim != 4 or tuple(x.shape[1:]) != (c.in_chans, c.img_size, c.img_size):
            raise ValueError(
                f"ViT input: expected (B, {c.in_chans}, {c.img_size}, {c.img_size}), "
                f"got {tuple(x.shape)}"
            )

    def tokens(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> encoder output tokens (B, num_patches, embed_dim)."""
        self._check(x)
        t = self.patch_embed(x).flatten(2).transpose(1, 2) + self.pos_embed
        for blk in self.blocks:
            t = blk(t)
        return self.norm(t)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> latent L (B, embed_dim): the tokens' mean, layer-normalised."""
        return self.latent_norm(self.tokens(x).mean(dim=1))

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """Latent (B, embed_dim) -> reconstruction (B, C, H, W)."""
        c = self.config
        t = self.decoder_embed(latent)[:, None, :] + self.decoder_pos_embed
        for blk in self.decoder_blocks:
            t = blk(t)
        patches = self.decoder_pred(self.decoder_norm(t))
        return unpatchify(patches, c.patch_size, c.in_chans, c.grid)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, H, W) -> (reconstruction (B, C, H, W), latent (B, embed_dim))."""
        latent = self.encode(x)
        return self.decode(latent), latent


@dataclass(frozen=True)
class AugmentConfig:
    """Random training-time warps: rotation in ±``rotation_deg``, horizontal flip with
    probability ``flip_p``, zoom by a factor drawn uniformly from ``zoom`` (>1 zooms in)."""

    rotation_deg: float = 10.0
    flip_p: float = 0.5
    zoom: tuple[float, float] = (0.9, 1.1)

    def __post_init__(self) -> None:
        if not (0.0 <= float(self.rotation_deg) <= 180.0):
            raise ValueError(f"augment rotation_deg: expected [0, 180], got {self.rotation_deg}")
        if not (0.0 <= float(self.flip_p) <= 1.0):
            raise ValueError(f"augment flip_p: expected [0, 1], got {self.flip_p}")
        z = tuple(float(v) for v in self.zoom)
        if len(z) != 2 or not (0 < z[0] <= z[1] <= 10):
            raise ValueError(f"augment zoom: expected (low, high) with 0 < low <= high, got {z}")
        object.__setattr__(self, "zoom", z)


def augment(
    x: torch.Tensor, generator: torch.Generator, config: AugmentConfig | None = None
) -> torch.Tensor:
    """Randomly rotate, flip and zoom a batch (B, C, H, W); the same shape comes back.

    One affine warp per image, parameters drawn from ``generator`` (on the CPU), sampled with
    nearest neighbour; pixels warped in from outside the frame are 0 (= missing, as in the
    camera's convention).
    """
    c = config or AugmentConfig()
    b = x.shape[0]
    u = torch.rand((b, 3), generator=generator, dtype=torch.float64)
    angle = (2.0 * u[:, 0] - 1.0) * math.radians(c.rotation_deg)
    flip = torch.where(u[:, 1] < c.flip_p, -1.0, 1.0).double()
    zoom = c.zoom[0] + (c.zoom[1] - c.zoom[0]) * u[:, 2]
    cos, sin = torch.cos(angle) / zoom, torch.sin(angle) / zoom
    # theta maps output coordinates to input ones: rotate and scale, then flip x
    theta = torch.zeros((b, 2, 3), dtype=torch.float64)
    theta[:, 0, 0], theta[:, 0, 1] = cos * flip, -sin * flip
    theta[:, 1, 0], theta[:, 1, 1] = sin, cos
    theta = theta.to(device=x.device, dtype=x.dtype)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="nearest", padding_mode="zeros", align_corners=False)
