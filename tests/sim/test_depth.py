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
