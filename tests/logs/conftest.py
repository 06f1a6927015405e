"""A short simulated trajectory (truth fed, 2 s on flat ground) and its robot, for the log tests."""

from __future__ import annotations

import pytest

from optistate_env.robots import load_robot_model


@pytest.fixture(scope="session")
def robot_model():
    return load_robot_model()


@pytest.fixture(scope="session")
def sim_recording(builtin_robot):
    from optistate_env.study.trial import run_trial

    res = run_trial(
        "optistate_kf", "flat", 0, 2.0, feedback="truth", robot=builtin_robot, record=True
    )
    return res["recording"]
