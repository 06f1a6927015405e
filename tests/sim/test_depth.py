"""Depth camera: EGL rendering and ray casting agree; the noise model does what it says."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.sim import DepthConfig, World, WorldConfig


def _scene(robot, backend="auto", **depth):
    w = World(
        robot=robot,
        terrain="rough",
        seed=4,
        config=WorldConfig(depth=DepthConfig(backend=backend, **depth)),
    )
    a = w.index.free_qpos
    w.data.qpos[a : a + 3] = [2.0, 1.5, 0.45]  # over the bumps, away from the levelled spawn
    yaw = 0.6
    w.data.qpos[a + 3 : a + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    return w


def test_egl_and_raycast_agree_within_noise(builtin_robot):
    w = _scene(builtin_robot)
    if w.camera.backend != "egl":
        pytest.skip("EGL not available here")
    egl = w.render_depth(noisy=False, backend="egl")
    ray = w.render_depth(noisy=False, backend="raycast")
    assert egl.shape == ray.shape == (224, 224)
    both = (egl > 0) & (ray > 0)
    assert both.mean() > 0.95
    c = w.config.depth
    sigma = c.noise_base + c.noise_coeff * ray[both] ** 2
    err = np.abs(egl[both] - ray[both])
    assert np.mean(err < sigma) > 0.99  # agree to within the sensor noise
    assert np.median(err) < 1e-4
    assert np.ptp(ray[both]) > 0.2  # a scene with real depth variation


def test_noise_model_statistics(builtin_robot):
    w = _scene(builtin_robot, backend="raycast", dropout=0.05, dropout_far=0.0)
    clean = w.render_depth(noisy=False)
    noisy = w.render_depth(noisy=True)
    valid = (clean > 0) & (noisy > 0)
    c = w.config.depth
    missing = 1.0 - valid.sum() / (clean > 0).sum()
    assert missing == pytest.approx(0.05, abs=0.01)
    z = (noisy[valid] - clean[valid]) / (c.noise_base + c.noise_coeff * clean[valid] ** 2)
    assert abs(z.mean()) < 0.05
    assert z.std() == pytest.approx(1.0, rel=0.05)


def test_range_limits(builtin_robot):
    w = _scene(builtin_robot, backend="raycast", max_range=0.6, min_range=0.1)
    d = w.render_depth(noisy=False)
    assert d.max() <= 0.6
    assert (d == 0).mean() > 0.05  # the far part of the view is dropped


def test_single_sample_depth_equals_the_multisampled_one(builtin_robot):
    """EGL renders depth with one sample per pixel (no MSAA, see ``DepthConfig.multisample``):
    the same image as 4× multisampling, and the model's own setting is left as it was."""
    w1 = _scene(builtin_robot)
    if w1.camera.backend != "egl":
        pytest.skip("EGL not available here")
    before = int(w1.model.vis.quality.offsamples)
    one = w1.render_depth(noisy=False)
    assert int(w1.model.vis.quality.offsamples) == before
    four = _scene(builtin_robot, multisample=4).render_depth(noisy=False)
    both = (one > 0) & (four > 0)
    assert ((one > 0) != (four > 0)).mean() < 1e-3  # at most a few edge pixels
    assert np.abs(one[both] - four[both]).max() < 1e-3


def _plain_noise(c, d, rng):
    """The noise model as the plain formula (the reference for the in-place version)."""
    valid = d > 0
    sigma = c.noise_base + c.noise_coeff * d * d
    noisy = d + sigma * rng.standard_normal(d.shape).astype(np.float32)
    p_drop = c.dropout + c.dropout_far * (d / c.max_range) ** 2
    keep = valid & (rng.random(d.shape) >= p_drop)
    keep &= (noisy >= c.min_range) & (noisy <= c.max_range)
    return np.where(keep, noisy, 0.0).astype(np.float32)


def test_noise_is_the_plain_formula_bit_for_bit(builtin_robot):
    w = _scene(builtin_robot, backend="raycast", dropout_far=0.5)
    cam = w.camera
    d = cam.render_clean()
    d[:4] = 0.0  # missing pixels
    d[4:8] = 0.98 * cam.config.max_range  # noise pushes some beyond the range
    cam.render_clean = lambda backend=None: d.copy()
    for seed in range(3):
        got = cam.render(np.random.default_rng(seed))
        want = _plain_noise(cam.config, d, np.random.default_rng(seed))
        assert got.dtype == np.float32 and got.shape == d.shape
        np.testing.assert_array_equal(got, want)
