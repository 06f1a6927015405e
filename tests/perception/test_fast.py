"""The bfloat16 encoder path: the same network as the float32 model to bfloat16's rounding, the
precision setting resolved and refused as documented, and recorded where latents are stored."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optistate_env.perception import DepthEncoder, ViTAutoencoder, load_encoder
from optistate_env.perception.fast import BF16Encoder, bf16_native, resolve_precision

# bfloat16 keeps 8 significant bits (relative rounding 2⁻⁹ ≈ 2e-3 per operation); through
# 4 blocks the latent (unit variance per entry) moves by about 5e-3 relative, 2e-2 at most per
# entry. A wrong fold (scale, bias, position embedding, patch order) moves it by O(1).
REL_L2_TOL = 2e-2
MAX_ABS_TOL = 0.1


@pytest.fixture(scope="module")
def model():
    """The paper's ViT with weights away from their init (non-zero biases, LayerNorm affine)."""
    torch.manual_seed(1)
    m = ViTAutoencoder().eval()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return m


def _frames(b: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = np.linspace(0.25, 1.4, 224, dtype=np.float32)[:, None]  # a ground-plane-like ramp
    f = rows + rng.normal(0.0, 0.05, (b, 224, 224)).astype(np.float32)
    f[rng.random(f.shape) < 0.03] = 0.0
    return np.clip(f, 0.0, None)


def test_bf16_latent_agrees_with_fp32(model):
    frames = _frames(6)
    ref = DepthEncoder(model, precision="fp32").encode_batch(frames).astype(np.float64)
    got = DepthEncoder(model, precision="bf16").encode_batch(frames).astype(np.float64)
    rel = np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert rel.max() < REL_L2_TOL, rel
    assert np.abs(got - ref).max() < MAX_ABS_TOL
    assert not np.array_equal(got, ref)  # it really ran in bfloat16


def test_bf16_module_matches_the_models_layers(model):
    """Tokens fed by one patch: the folded patch embedding, per token, against the conv."""
    x = torch.rand(1, 1, 224, 224) * 0.3
    fast = BF16Encoder(model)
    patches = (
        x.reshape(1, 14, 16, 14, 16).permute(1, 3, 0, 2, 4).reshape(196, 256).to(torch.bfloat16)
    )
    emb = torch.addmm(fast.pe_b, patches, fast.pe_w).float()
    with torch.no_grad():
        ref = model.patch_embed(x).flatten(2).transpose(1, 2)[0] + model.pos_embed[0]
    assert torch.allclose(emb, ref, atol=5e-2, rtol=2e-2)
    with pytest.raises(ValueError, match=r"expected one frame \(1, 1, 224, 224\)"):
        fast(torch.rand(2, 1, 224, 224))


def test_precision_is_resolved_and_refused():
    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    assert resolve_precision("auto") == ("bf16" if bf16_native() else "fp32")
    with pytest.raises(ValueError, match="expected one of"):
        resolve_precision("fp16")


def test_load_encoder_takes_a_precision(checkpoint):
    assert load_encoder(checkpoint).precision == resolve_precision("auto")
    enc = load_encoder(checkpoint, precision="fp32")
    assert enc.precision == enc.meta["precision"] == "fp32"
    with pytest.raises(ValueError, match="precision: expected one of"):
        load_encoder(checkpoint, precision="int8")
