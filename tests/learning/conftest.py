"""Small collected datasets shared by the learning tests (collected once per session)."""

from __future__ import annotations

import pytest

SMALL = {
    "terrains": "flat,rough",
    "seconds": 1.0,
    "trajectories": 2,
    "workers": 1,
    "depth": False,
    "progress": False,
    "seed": 3,
}


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """4 trajectories (2 flat, 2 rough) of 200 ticks, no depth."""
    from optistate_env.data.collect import collect

    out = tmp_path_factory.mktemp("gru") / "ds"
    collect({**SMALL, "out": str(out)})
    return out


@pytest.fixture(scope="session")
def depth_dataset(tmp_path_factory):
    """2 flat trajectories of 100 ticks with depth frames (for attaching latents)."""
    from optistate_env.data.collect import collect

    out = tmp_path_factory.mktemp("gru_depth") / "ds"
    collect({**SMALL, "terrains": "flat", "seconds": 0.5, "depth": True, "out": str(out)})
    return out
