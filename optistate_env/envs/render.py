"""What ``env.render()`` draws: a tracking camera offscreen (``"rgb_array"``), MuJoCo's passive
viewer on a display (``"human"``), or the depth camera's clean image (``"depth_array"``, in the
base env).

The tracking camera follows the trunk (``mjCAMERA_TRACKING`` on the base body: it keeps its
distance, azimuth and elevation and moves with the trunk's subtree centre of mass), as
Gymnasium's MuJoCo environments do. Both renderers are bound to the world's compiled model and
rebuild themselves when the world recompiles it (rough ground is redrawn at every reset).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from typing import Any

import mujoco
import numpy as np

__all__ = ["RENDER_MODES", "HumanViewer", "TrackingCamera", "display_available"]

log = logging.getLogger(__name__)

RENDER_MODES = ("rgb_array", "human", "depth_array")
# The tracking camera's view: from behind and to the left of the trunk, looking slightly down.
CAMERA_DISTANCE = 1.8  # m
CAMERA_AZIMUTH = 135.0  # deg
CAMERA_ELEVATION = -20.0  # deg


def display_available() -> bool:
    """Whether a window can be opened: on Linux, ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set;
    other platforms are assumed to have one (the viewer itself then says if it cannot start)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _tracking(cam: Any, body: int) -> None:
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = body
    cam.distance, cam.azimuth, cam.elevation = CAMERA_DISTANCE, CAMERA_AZIMUTH, CAMERA_ELEVATION


class TrackingCamera:
    """Offscreen RGB frames (height, width, 3) uint8 of a world from a camera tracking the trunk.

    Args:
        world: the :class:`~optistate_env.sim.world.World` to draw (its current model and data).
        width, height: image size, pixels.
    """

    def __init__(self, world: Any, width: int, height: int) -> None:
        self.world, self.width, self.height = world, width, height
        self._model: mujoco.MjModel | None = None
        self._renderer: mujoco.Renderer | None = None
        self.camera = mujoco.MjvCamera()
        _tracking(self.camera, world.index.base_body)

    def _bind(self) -> mujoco.Renderer:
        model = self.world.model
        if self._renderer is None or self._model is not model:
            self.close()
            model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), self.width)
            model.vis.global_.offheight = max(int(model.vis.global_.offheight), self.height)
            try:
                self._renderer = mujoco.Renderer(model, height=self.height, width=self.width)
            except Exception as exc:
                raise RuntimeError(
                    f"render_mode='rgb_array': expected an offscreen OpenGL context (MUJOCO_GL="
                    f"{os.environ.get('MUJOCO_GL')!r}), could not create one: {exc}"
                ) from exc
            self._model = model
            self.camera.trackbodyid = self.world.index.base_body
        return self._renderer

    def rgb(self) -> np.ndarray:
        """The frame now (the world's kinematics are current after every reset and step)."""
        r = self._bind()
        r.update_scene(self.world.data, camera=self.camera)
        return r.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer, self._model = None, None


class HumanViewer:
    """MuJoCo's passive viewer on the world, synced at every call of :meth:`show` and paced to
    real time (it sleeps while the simulation is ahead of the wall clock). Closing its window
    stops the drawing; the episode goes on."""

    def __init__(self, world: Any) -> None:
        self.world = world
        self._handle: Any = None
        self._model: mujoco.MjModel | None = None
        self._closed_by_user = False
        self._clock = (0.0, 0.0)  # (wall time, sim time) when pacing (re)started
        self._last_time = 0.0  # sim time of the last frame (it goes back at a reset)

    def show(self) -> None:
        model = self.world.model
        if self._handle is not None and self._model is not model:  # the world was recompiled
            self.close()
        if self._handle is None:
            if self._closed_by_user:
                return
            import mujoco.viewer  # the GLFW viewer: only where a display exists

            try:
                self._handle = mujoco.viewer.launch_passive(
                    model, self.world.data, show_left_ui=False, show_right_ui=False
                )
            except Exception as exc:
                raise RuntimeError(
                    f"render_mode='human': could not open MuJoCo's viewer ({exc}); on macOS run "
                    "the script with `mjpython`; offscreen frames: render_mode='rgb_array'"
                ) from exc
            self._model = model
            with self._handle.lock():
                _tracking(self._handle.cam, self.world.index.base_body)
            self._clock = (time.perf_counter(), self.world.time)
        if not self._handle.is_running():
            log.info("human render: the viewer window was closed; drawing stops")
            self._closed_by_user = True
            self.close()
            return
        self._handle.sync()
        wall0, sim0 = self._clock
        ahead = (self.world.time - sim0) - (time.perf_counter() - wall0)
        if self.world.time < self._last_time or ahead < -0.5:
            # a new episode, or far behind (a slow machine, a paused user): pace from now
            self._clock = (time.perf_counter(), self.world.time)
        elif ahead > 0:
            time.sleep(ahead)
        self._last_time = self.world.time

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
        self._handle, self._model = None, None
