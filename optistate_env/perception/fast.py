"""A lean bfloat16 inference path for the ViT encoder (the same network, fewer and cheaper ops).

:class:`BF16Encoder` holds a copy of a trained :class:`~optistate_env.perception.vit.ViTAutoencoder`
encoder's weights in bfloat16, pre-transposed for ``addmm``, and runs one frame at a time:

- the stride-16 patch convolution as one (196, 256) × (256, 128) matrix product, with the
  convolution's bias and the fixed position embeddings folded into one additive term;
- per block: LayerNorm, the fused q/k/v product (the 1/√head_dim attention scale folded into the
  q weights), attention as two batched matrix products and a softmax over the 4 heads, the
  projection and the MLP with their residual adds done in place;
- the final LayerNorm in bfloat16, the token mean and the latent LayerNorm in float32.

On CPUs with native bfloat16 dot products (AVX512-BF16 or AMX) the matrix products run about
twice as fast as float32; elsewhere bfloat16 is emulated and slower, which is why
:func:`resolve_precision` picks ``"bf16"`` for ``"auto"`` only where the CPU has them. The
latents differ from the float32 model's by the rounding of bfloat16 (relative L2 error about
5e-3, see ``docs/perception.md``); they are deterministic, and the same frame gives the same
latent whatever batch it comes in, because frames always go through one at a time.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from optistate_env.perception.vit import ViTAutoencoder

__all__ = ["PRECISIONS", "BF16Encoder", "bf16_native", "resolve_precision"]

PRECISIONS = ("auto", "fp32", "bf16")


def bf16_native() -> bool:
    """Whether this CPU has native bfloat16 dot products (AVX512-BF16 or AMX tiles)."""
    cpu = getattr(torch, "cpu", None)
    for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        check = getattr(cpu, name, None)
        if check is not None and check():
            return True
    return False


def resolve_precision(precision: str) -> str:
    """``"auto"`` -> ``"bf16"`` on a CPU with native bfloat16, else ``"fp32"``; ``"fp32"`` and
    ``"bf16"`` as given. Raises ``ValueError`` for anything else."""
    if precision not in PRECISIONS:
        raise ValueError(f"encoder precision: expected one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bf16" if bf16_native() else "fp32"
    return precision


def _w(t: torch.Tensor, dtype: torch.dtype = torch.bfloat16) -> torch.Tensor:
    return t.detach().to(torch.float32).clone().to(dtype).contiguous()


class BF16Encoder(nn.Module):
    """Frame (1, C, H, W) float32 -> latent (1, D) float32, in bfloat16 (see the module's doc).

    Args:
        model: the trained autoencoder (its weights are copied; later changes to it are not
            seen).
    """

    def __init__(self, model: ViTAutoencoder) -> None:
        super().__init__()
        c = model.config
        self.grid, self.patch, self.chans = c.grid, c.patch_size, c.in_chans
        self.dim, self.heads = c.embed_dim, c.num_heads
        hd = c.embed_dim // c.num_heads
        pe = model.patch_embed
        # conv weight (D, C, p, p) -> (C·p·p, D) for patches flattened as (C, p, p)
        self.register_buffer("pe_w", _w(pe.weight.reshape(c.embed_dim, -1).t()))
        self.register_buffer("pe_b", _w(pe.bias[None] + model.pos_embed[0]))
        self._blocks: list[dict[str, torch.Tensor]] = []
        for i, blk in enumerate(model.blocks):
            qkv_w = blk.attn.qkv.weight.detach().clone().float()
            qkv_b = blk.attn.qkv.bias.detach().clone().float()
            qkv_w[: c.embed_dim] *= hd**-0.5
            qkv_b[: c.embed_dim] *= hd**-0.5
            tensors = {
                "n1_w": _w(blk.norm1.weight),
                "n1_b": _w(blk.norm1.bias),
                "qkv_w": _w(qkv_w.t()),
                "qkv_b": _w(qkv_b),
                "proj_w": _w(blk.attn.proj.weight.t()),
                "proj_b": _w(blk.attn.proj.bias),
                "n2_w": _w(blk.norm2.weight),
                "n2_b": _w(blk.norm2.bias),
                "fc1_w": _w(blk.mlp[0].weight.t()),
                "fc1_b": _w(blk.mlp[0].bias),
                "fc2_w": _w(blk.mlp[2].weight.t()),
                "fc2_b": _w(blk.mlp[2].bias),
            }
            for k, v in tensors.items():
                self.register_buffer(f"b{i}_{k}", v)
            self._blocks.append({k: getattr(self, f"b{i}_{k}") for k in tensors})
        self.register_buffer("norm_w", _w(model.norm.weight))
        self.register_buffer("norm_b", _w(model.norm.bias))
        self.register_buffer("lat_w", _w(model.latent_norm.weight, torch.float32))
        self.register_buffer("lat_b", _w(model.latent_norm.bias, torch.float32))
        self.eps = (model.norm.eps, model.latent_norm.eps, model.blocks[0].norm1.eps)

    @torch.inference_mode()
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g, p, ch, d, h = self.grid, self.patch, self.chans, self.dim, self.heads
        if x.ndim != 4 or x.shape[0] != 1 or x.shape[1] != ch or x.shape[2:] != (g * p, g * p):
            raise ValueError(
                f"BF16Encoder: expected one frame (1, {ch}, {g * p}, {g * p}), got {tuple(x.shape)}"
            )
        n, hd = g * g, d // h
        eps_norm, eps_lat, eps_blk = self.eps
        # (1, C, g·p, g·p) -> (g², C·p·p), each patch flattened as (C, p, p) like the conv weight
        patches = x.reshape(ch, g, p, g, p).permute(1, 3, 0, 2, 4).reshape(n, ch * p * p)
        t = torch.addmm(self.pe_b, patches.to(torch.bfloat16), self.pe_w)
        for b in self._blocks:
            y = F.layer_norm(t, (d,), b["n1_w"], b["n1_b"], eps_blk)
            qkv = torch.addmm(b["qkv_b"], y, b["qkv_w"]).view(n, 3, h, hd).permute(1, 2, 0, 3)
            att = torch.bmm(qkv[0], qkv[1].transpose(1, 2)).softmax(-1)
            y = torch.bmm(att, qkv[2]).transpose(0, 1).reshape(n, d)
            t = torch.addmm(b["proj_b"], y, b["proj_w"]).add_(t)
            y = F.layer_norm(t, (d,), b["n2_w"], b["n2_b"], eps_blk)
            y = F.gelu(torch.addmm(b["fc1_b"], y, b["fc1_w"]))
            t = torch.addmm(b["fc2_b"], y, b["fc2_w"]).add_(t)
        t = F.layer_norm(t, (d,), self.norm_w, self.norm_b, eps_norm)
        pooled = t.to(torch.float32).mean(dim=0, keepdim=True)
        return F.layer_norm(pooled, (d,), self.lat_w, self.lat_b, eps_lat)
