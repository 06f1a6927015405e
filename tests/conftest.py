"""Shared fixtures. MUJOCO_GL must be chosen before mujoco is first imported."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import pytest
from hypothesis import settings

from optistate_env.robots import Robot, load_robot

ASSETS = Path(__file__).parent / "assets"
SECOND_ROBOT = ASSETS / "anymal_like.xml"
ROBOT_PATHS = {"builtin": None, "anymal_like": SECOND_ROBOT}

# No per-example deadline: the first example of a test may include compiling a numba kernel
# (seconds on a fresh clone), and speed is the benchmarks' business, not the tests'.
settings.register_profile("optistate", deadline=None)
settings.load_profile("optistate")


@pytest.fixture(scope="session")
def builtin_robot() -> Robot:
    return load_robot()


@pytest.fixture(scope="session")
def second_robot() -> Robot:
    return load_robot(SECOND_ROBOT)


@pytest.fixture(scope="session", params=sorted(ROBOT_PATHS))
def any_robot(request: pytest.FixtureRequest) -> Robot:
    return load_robot(ROBOT_PATHS[request.param])
