"""Controllers: convex MPC of the trunk (:mod:`optistate_env.control.mpc`)."""

from __future__ import annotations

from optistate_env.control.mpc import (
    LEG_NAMES,
    ConvexMPC,
    MPCConfig,
    MPCSolution,
    discrete_dynamics_function,
    solve_reference_opti,
)

__all__ = [
    "LEG_NAMES",
    "ConvexMPC",
    "MPCConfig",
    "MPCSolution",
    "discrete_dynamics_function",
    "solve_reference_opti",
]
