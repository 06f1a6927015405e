"""Fixtures of the estimation tests: short recorded trots (truth-fed, through the env loop)."""

from __future__ import annotations

import pytest

from optistate_env.estimation.recording import Recording
from optistate_env.study.trial import run_trial


@pytest.fixture(scope="session")
def flat_log(builtin_robot) -> Recording:
    res = run_trial("optistate_kf", "flat", 0, 4.0, command="random", feedback="truth",
                    robot=builtin_robot, record=True)  # fmt: skip
    assert not res["fell"]
    return res["recording"]
