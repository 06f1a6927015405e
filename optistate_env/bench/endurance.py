"""The endurance section of ``optistate bench`` (opt-in: ``only=endurance``): falls per
simulated hour and velocity tracking per terrain × feedback × robot, every fall with its cause
(:mod:`optistate_env.study.endurance`).

The defaults are the endurance issue's cells for the built-in robot: one simulated hour on each
of the four terrains with the truth, the linear KF, the OptiState KF and the InEKF feeding the
MPC (16 simulated hours: about an hour and a half on two cores). ``endurance.seconds=``,
``endurance.terrains=``, ``endurance.feedbacks=``, ``endurance.robots=`` and
``endurance.workers=`` change them. ``endurance.pushes=0.3`` pushes the trunk in every cell: a
velocity change of that many m/s (impulse ``0.3 × m × 1 m/s`` for 0.3) over 0.1 s in a random
horizontal direction, every 3–5 s (:class:`~optistate_env.sim.disturbances.Disturbances`, whose
ranges it is checked against: ``push_speed`` in [0, 1] m/s); the table then counts the pushes and
those recovered (no fall within 2 s of a push's start). ``endurance.cells_dir=DIR`` writes each
cell to ``DIR`` as it ends, and a second run with the same folder takes the finished cells back
instead of walking them again.

>>> from optistate_env.bench.endurance import bench_endurance
>>> out = bench_endurance(seconds=60, terrains="flat", feedbacks="truth", pushes=0.3, workers=1)
>>> out["table"][0]["pushes"], out["table"][0]["push_recovery"]
"""

from __future__ import annotations

from typing import Any

__all__ = ["ENDURANCE_DEFAULTS", "bench_endurance"]

ENDURANCE_DEFAULTS: dict[str, Any] = {
    "seconds": 3600.0,
    "terrains": "all",
    "feedbacks": "truth,linear_kf,optistate_kf,inekf",
    "robots": None,
    "workers": None,
    "seed": 0,
    "episode_seconds": 600.0,
    "pushes": None,  # m/s: each push's velocity change, every 3-5 s over 0.1 s; None: none
    "cells_dir": None,  # a folder: each cell's JSON is written there as it ends, and reused
}

PUSH_EVERY = (3.0, 5.0)  # s, between the starts of two pushes
PUSH_DURATION = 0.1  # s


def bench_endurance(**settings: Any) -> dict[str, Any]:
    """:func:`~optistate_env.study.endurance.endurance` with :data:`ENDURANCE_DEFAULTS` and
    ``settings`` over them (``robots``: None, a path, or a comma-separated list of paths)."""
    unknown = set(settings) - set(ENDURANCE_DEFAULTS)
    if unknown:
        raise ValueError(
            f"bench endurance: unknown setting(s) {sorted(unknown)}: expected some of "
            f"{sorted(ENDURANCE_DEFAULTS)}"
        )
    # imported here: the CLI reads ENDURANCE_DEFAULTS for `optistate bench --help` without torch
    from optistate_env.sim.disturbances import Disturbances
    from optistate_env.study.endurance import endurance

    s = ENDURANCE_DEFAULTS | settings
    options = None
    if s["pushes"] is not None:
        push = {"push_every": PUSH_EVERY, "push_speed": s["pushes"], "push_duration": PUSH_DURATION}
        Disturbances.from_value(push)  # out of range: refused here, naming the range
        options = {"disturbances": push}
    robots = s["robots"]
    if isinstance(robots, str):
        robots = [r or None for r in robots.split(",")]
    elif robots is None:
        robots = [None]
    return endurance(
        terrains=s["terrains"],
        feedbacks=s["feedbacks"],
        robots=robots,
        seconds=float(s["seconds"]),
        seed=int(s["seed"]),
        episode_seconds=float(s["episode_seconds"]),
        workers=s["workers"],
        env_options=options,
        cells_dir=s["cells_dir"],
    )
