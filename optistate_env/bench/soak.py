"""The soak section of ``optistate bench`` (opt-in: ``only=soak``): one simulated hour of
``ClosedLoop-v0`` through :func:`optistate_env.study.soak.soak`."""

from __future__ import annotations

from typing import Any

from optistate_env.study.soak import soak

__all__ = ["bench_soak"]


def bench_soak(seconds: float = 3600.0) -> dict[str, Any]:
    """One simulated hour on flat ground with the OptiState KF fed to the MPC: memory at minute
    5 and at the end (growth target: ≤ 10 %), falls, non-finite observations, steps/s. Memory
    samples are thinned to one a simulated minute."""
    out = soak(terrain="flat", estimator="optistate_kf", seconds=seconds, seed=0)
    mem = out["memory"]
    mem["samples"] = [s for s in mem["samples"] if round(s[0]) % 60 == 0]
    out["target_growth_percent"] = 10.0
    return out
