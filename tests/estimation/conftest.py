"""Fixtures of the estimation tests: short logged trots (truth-fed, recorded per tick)."""

from __future__ import annotations

import pytest

from optistate_env.control.trial import run_walk
from optistate_env.estimation.runlog import RunLog


@pytest.fixture(scope="session")
def flat_log(builtin_robot) -> RunLog:
    res = run_walk(builtin_robot, "flat", seconds=4.0, seed=0, record=True)
    assert res.log is not None and not res.fell
    return res.log
