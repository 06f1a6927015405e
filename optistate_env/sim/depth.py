"""Depth camera: offscreen OpenGL rendering (EGL) or ray casting, with a depth-sensor noise model.

Both back ends return **planar depth** (distance along the optical axis, m) as a float32
``(height, width)`` image, row 0 at the top, with ``0`` marking a missing pixel. The ray caster
shoots one ray per pixel centre through MuJoCo's ``mj_multiRay`` with the same pinhole model
(vertical ``fovy``) the renderer uses, so both see the same scene; a test checks they agree.

Noise (applied by :meth:`DepthCamera.render` from the caller's generator): Gaussian with
``σ(d) = noise_base + noise_coeff · d²`` (stereo-like growth with range), pixels beyond
``[min_range, max_range]`` dropped, and random missing pixels with probability
``dropout + dropout_far · (d / max_range)²``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["DEPTH_BACKENDS", "DepthCamera", "DepthConfig"]

log = logging.getLogger(__name__)

DEPTH_BACKENDS = ("auto", "egl", "raycast")


@dataclass(frozen=True)
class DepthConfig:
    """Depth camera settings (defaults: 224×224 at 60 Hz, a stereo depth module's noise)."""

    width: int = 224
    height: int = 224
    rate_hz: float = 60.0
    min_range: float = 0.1  # m
    max_range: float = 5.0  # m
    noise_base: float = 0.002  # m
    noise_coeff: float = 0.003  # 1/m (σ grows as d²)
    dropout: float = 0.01  # probability of a missing pixel, near
    dropout_far: float = 0.05  # extra probability at max range
    backend: str = "auto"
    multisample: int | None = None  # EGL samples per pixel; None = 0 (no MSAA, pixel centres)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 2048:
                raise ValueError(
                    f"depth camera {name}: expected an integer in [1, 2048], got {v!r}"
                )
        checks = {
            "rate_hz": (0.1, 1000.0),
            "min_range": (0.0, 100.0),
            "max_range": (0.01, 100.0),
            "noise_base": (0.0, 1.0),
            "noise_coeff": (0.0, 1.0),
            "dropout": (0.0, 1.0),
            "dropout_far": (0.0, 1.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(
                    f"depth camera {name}: expected a number in [{lo}, {hi}], got {v!r}"
                )
        if self.min_range >= self.max_range:
            raise ValueError(
                f"depth camera range: expected min_range < max_range, got {self.min_range} >= "
                f"{self.max_range}"
            )
        ms = self.multisample
        if ms is not None and (
            not isinstance(ms, int) or isinstance(ms, bool) or not 0 <= ms <= 16
        ):
            raise ValueError(
                f"depth multisample: expected None or an integer in [0, 16], got {ms!r}"
            )
        if self.backend not in DEPTH_BACKENDS:
            raise ValueError(
                f"depth backend: expected one of {DEPTH_BACKENDS}, got {self.backend!r}"
            )


class DepthCamera:
    """A depth camera bound to one MuJoCo camera of a compiled world.

    Args:
        model, data: the world.
        camera: camera id.
        config: settings; ``backend="auto"`` tries EGL and falls back to ray casting.
    """

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, camera: int, config: DepthConfig
    ) -> None:
        self.model, self.data, self.camera, self.config = model, data, camera, config
        self._renderer: mujoco.Renderer | None = None
        self._egl_error: str | None = None
        backend = config.backend
        if backend in ("auto", "egl"):
            try:
                self._renderer = self._make_renderer()
                backend = "egl"
            except Exception as exc:  # no GL context available
                self._egl_error = str(exc)
                if config.backend == "egl":
                    raise RuntimeError(f"EGL depth rendering unavailable: {exc}") from exc
                log.warning("EGL rendering unavailable (%s): using the ray-cast depth camera", exc)
                backend = "raycast"
        self.backend = backend
        self._rays_cam = self._pixel_rays()
        self._geomgroup = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)  # the renderer's default
        n = config.width * config.height
        self._dist = np.empty(n)
        self._geomid = np.empty(n, dtype=np.int32)
        self._alloc_noise((config.height, config.width))

    def _make_renderer(self) -> mujoco.Renderer:
        c, m = self.config, self.model
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), c.width)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), c.height)
        extent = float(m.stat.extent)
        m.vis.map.znear = min(float(m.vis.map.znear), 0.5 * max(c.min_range, 0.01) / extent)
        m.vis.map.zfar = max(float(m.vis.map.zfar), 4.0 * c.max_range / extent)
        # No multisampling for depth: the offscreen buffer's samples are only read back through a
        # resolve blit that keeps one sample per pixel, so 4 samples cost 4× the fragments and a
        # blit for nothing; with one sample the depth is the pixel centre's, which is what the
        # ray caster measures. The model's setting is restored (other renderers keep theirs).
        samples = int(m.vis.quality.offsamples)
        m.vis.quality.offsamples = 0 if c.multisample is None else int(c.multisample)
        try:
            r = mujoco.Renderer(m, height=c.height, width=c.width)
        finally:
            m.vis.quality.offsamples = samples
        r.enable_depth_rendering()
        return r

    def _pixel_rays(self) -> np.ndarray:
        """(H·W, 3) ray directions in the camera frame, z = -1 so ray length = planar depth."""
        c = self.config
        t = math.tan(math.radians(float(self.model.cam_fovy[self.camera])) / 2.0)
        u = (2.0 * (np.arange(c.width) + 0.5) / c.width - 1.0) * t * c.width / c.height
        v = (1.0 - 2.0 * (np.arange(c.height) + 0.5) / c.height) * t
        uu, vv = np.meshgrid(u, v)  # rows = image rows (top first)
        return np.stack([uu.ravel(), vv.ravel(), -np.ones(uu.size)], axis=1)

    # -- rendering ------------------------------------------------------------------------------
    def render_clean(self, backend: str | None = None) -> np.ndarray:
        """Noise-free planar depth (H, W) float32, m; 0 where nothing is within ``max_range``.

        ``backend`` forces ``"egl"`` or ``"raycast"`` for this call (default: the chosen one).
        The world's kinematics must be current (``mj_forward`` / ``mj_kinematics``).
        """
        backend = backend or self.backend
        c = self.config
        if backend == "egl":
            if self._egl_error is not None:
                raise RuntimeError(f"EGL depth rendering unavailable: {self._egl_error}")
            if self._renderer is None:
                self._renderer = self._make_renderer()
            self._renderer.update_scene(self.data, camera=self.camera)
            depth = np.asarray(self._renderer.render(), dtype=np.float32).copy()
        elif backend == "raycast":
            R = self.data.cam_xmat[self.camera].reshape(3, 3)
            vec = (self._rays_cam @ R.T).ravel()
            mujoco.mj_multiRay(
                self.model,
                self.data,
                self.data.cam_xpos[self.camera].copy(),
                vec,
                self._geomgroup,
                1,
                -1,
                self._geomid,
                self._dist,
                None,
                c.width * c.height,
                1e6,
            )
            depth = self._dist.reshape(c.height, c.width).astype(np.float32)
            depth[depth < 0] = 0.0
        else:
            raise ValueError(f"depth backend: expected 'egl' or 'raycast', got {backend!r}")
        depth[(depth > c.max_range) | (depth < c.min_range)] = 0.0
        return depth

    def upload_terrain(self) -> None:
        """Send the model's height fields to the GL renderer again (after the terrain's window
        moved: the ray caster reads the model directly)."""
        r = self._renderer
        if r is None:
            return
        gl = getattr(r, "_gl_context", None)
        if gl is not None:
            gl.make_current()
        for h in range(self.model.nhfield):
            mujoco.mjr_uploadHField(self.model, r._mjr_context, h)

    def render(self, rng: np.random.Generator, backend: str | None = None) -> np.ndarray:
        """Noisy planar depth (H, W) float32, m; 0 marks missing pixels.

        Per pixel: ``d + σ(d)·n`` with ``n`` standard normal, then dropped (0) with probability
        ``dropout + dropout_far·(d / max_range)²`` or when outside the range. The draws (one
        normal and one uniform per pixel, float64, in that order) and the float32 arithmetic
        are those of the plain formula, done in place in preallocated buffers.
        """
        c = self.config
        d = self.render_clean(backend)
        if d.shape != self._n64.shape:
            self._alloc_noise(d.shape)
        n64, u64, f32, keep = self._n64, self._u64, self._f32, self._keep
        rng.standard_normal(out=n64)
        noisy = n64.astype(np.float32)
        np.multiply(d, np.float32(c.noise_coeff), out=f32)  # σ = noise_base + noise_coeff·d·d
        f32 *= d
        f32 += np.float32(c.noise_base)
        noisy *= f32
        noisy += d
        np.divide(d, np.float32(c.max_range), out=f32)  # p_drop = dropout + dropout_far·(d/R)²
        np.square(f32, out=f32)
        f32 *= np.float32(c.dropout_far)
        f32 += np.float32(c.dropout)
        rng.random(out=u64)
        np.greater_equal(u64, f32, out=keep)
        keep &= d > 0
        keep &= noisy >= c.min_range
        keep &= noisy <= c.max_range
        noisy[~keep] = 0.0
        return noisy

    def _alloc_noise(self, shape: tuple[int, ...]) -> None:
        self._n64, self._u64 = np.empty(shape), np.empty(shape)
        self._f32, self._keep = np.empty(shape, np.float32), np.empty(shape, bool)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
