"""The endurance section of ``optistate bench`` (opt-in: ``only=endurance``): falls per
simulated hour and velocity tracking per terrain × feedback × robot, every fall with its cause
(:mod:`optistate_env.study.endurance`).

The defaults are the endurance issue's cells for the built-in robot: one simulated hour on each
of the four terrains with the truth, the linear KF, the OptiState KF and the InEKF feeding the
MPC (16 simulated hours: about an hour and a half on two cores). ``endurance.seconds=``,
``endurance.terrains=``, ``endurance.feedbacks=``, ``endurance.robots=`` and
``endurance.workers=`` change them.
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
}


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
    from optistate_env.study.endurance import endurance

    s = ENDURANCE_DEFAULTS | settings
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
    )
