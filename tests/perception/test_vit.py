"""The ViT autoencoder: shapes, configuration checks, eval-mode determinism, normalisation,
augmentation, and a few optimiser steps lowering the loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optistate_env.perception import AugmentConfig, DepthEncoder, ViTAutoencoder, ViTConfig
from optistate_env.perception.encoder import metres_to_mm, normalise_mm
from optistate_env.perception.vit import augment, patchify, unpatchify


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return ViTAutoencoder().eval()


def _frames(b: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.2, 1.2, (b, 224, 224)).astype(np.float32)
    f[rng.random(f.shape) < 0.05] = 0.0
    return f


def test_paper_config_and_shapes(model):
    c = model.config
    assert (c.patch_size, c.embed_dim, c.depth, c.num_heads, c.mlp_ratio) == (16, 128, 4, 4, 4.0)
    assert (c.decoder_embed_dim, c.decoder_depth, c.decoder_num_heads) == (128, 4, 4)
    assert c.in_chans == 1 and c.num_patches == 196
    x = torch.rand(2, 1, 224, 224)
    with torch.no_grad():
        recon, latent = model(x)
        assert model.tokens(x).shape == (2, 196, 128)
    assert recon.shape == (2, 1, 224, 224) and latent.shape == (2, 128)
    assert model.latent_dim == 128
    assert torch.equal(unpatchify(patchify(x, 16), 16, 1, 14), x)
    with pytest.raises(ValueError, match=r"expected \(B, 1, 224, 224\)"):
        model(torch.rand(2, 1, 64, 64))


def test_config_is_validated():
    with pytest.raises(ValueError, match="not divisible by its 3 heads"):
        ViTConfig(num_heads=3)
    with pytest.raises(ValueError, match="not a multiple of patch_size"):
        ViTConfig(img_size=200)
    with pytest.raises(ValueError, match=r"unknown keys \['width'\]"):
        ViTConfig.from_dict({**ViTConfig().to_dict(), "width": 3})


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_latent_is_deterministic_in_eval_mode_and_batch_invariant(model, precision):
    enc = DepthEncoder(model, precision=precision)
    assert enc.precision == enc.meta["precision"] == precision
    frames = _frames(3)
    a = enc.encode(frames[1])
    assert a.shape == (128,) and a.dtype == np.float32
    np.testing.assert_array_equal(a, enc.encode(frames[1]))
    # a frame's latent does not depend on its batch (the dataset path encodes in batches)
    np.testing.assert_array_equal(enc.encode_batch(frames)[1], a)
    # the stored-millimetre path gives the same input, hence the same latent
    mm = np.clip(np.rint(frames * 1000.0), 0, 32767).astype(np.int16)
    np.testing.assert_array_equal(enc.encode_mm_batch(mm), enc.encode_batch(frames))
    np.testing.assert_array_equal(enc.encode(mm[1].astype(np.float32) / 1000.0), a)
    with pytest.raises(ValueError, match="expected \\(H, W\\)"):
        enc.encode(frames)
    with pytest.raises(ValueError, match="integer millimetres"):
        enc.encode_mm_batch(frames)


def test_normalisation_rounds_to_mm_keeps_missing_and_clips():
    f = torch.tensor([[[0.0, 0.0004, 0.0006, 1.2344, 7.0, float("nan"), -1.0, float("inf")]]])
    mm, bad = metres_to_mm(f)
    assert mm.tolist() == [[[0, 0, 1, 1234, 7000, 0, 0, 0]]] and bad == 3
    x = normalise_mm(mm, max_range=5.0)
    assert x.shape == (1, 1, 1, 8)
    np.testing.assert_allclose(x.reshape(-1).numpy(), [0, 0, 0.0002, 0.2468, 1, 0, 0, 0], atol=1e-7)


def test_augmentation_keeps_shapes_and_is_seeded():
    x = torch.rand(4, 1, 224, 224)
    a = augment(x, torch.Generator().manual_seed(3))
    b = augment(x, torch.Generator().manual_seed(3))
    c = augment(x, torch.Generator().manual_seed(4))
    assert a.shape == x.shape and a.dtype == x.dtype
    assert torch.equal(a, b) and not torch.equal(a, c)
    # nearest-neighbour: no new values (missing pixels are never blended into depths)
    assert torch.isin(a[a != 0], x).all()
    none = AugmentConfig(rotation_deg=0.0, flip_p=0.0, zoom=(1.0, 1.0))
    assert torch.equal(augment(x, torch.Generator().manual_seed(0), none), x)
    flip = AugmentConfig(rotation_deg=0.0, flip_p=1.0, zoom=(1.0, 1.0))
    assert torch.equal(augment(x, torch.Generator().manual_seed(0), flip), x.flip(-1))
    zoom_out = AugmentConfig(rotation_deg=0.0, flip_p=0.0, zoom=(0.5, 0.5))
    z = augment(x + 1.0, torch.Generator().manual_seed(0), zoom_out)
    assert z[..., 0, 0].eq(0).all() and z[..., 112, 112].gt(0).all()  # borders become missing
    with pytest.raises(ValueError, match="zoom"):
        AugmentConfig(zoom=(1.2, 0.8))


def test_a_few_steps_on_one_batch_lower_the_loss():
    torch.manual_seed(0)
    m = ViTAutoencoder().train()
    opt = torch.optim.AdamW(m.parameters(), lr=4e-4, betas=(0.9, 0.95), weight_decay=0.1)
    x = normalise_mm(torch.from_numpy(np.rint(_frames(2, seed=1) * 1000)), 5.0)
    losses = []
    for _ in range(4):
        recon, _ = m(x)
        loss = torch.nn.functional.mse_loss(recon, x)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]
