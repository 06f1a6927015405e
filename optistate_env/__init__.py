"""optistate-env: legged-robot state estimation in a MuJoCo world (OptiState, ICRA 2024).

Importing the package selects MuJoCo's EGL backend for offscreen depth rendering unless
``MUJOCO_GL`` is already set (the ray-cast camera needs no GL at all).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

__all__ = ["__version__"]
