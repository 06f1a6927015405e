"""Benchmarks behind ``optistate bench``: JSON-ready dicts of medians measured in one run.

Sections (select with ``only=physics,depth``):

- ``physics``: MuJoCo steps per second of the bare world (robot held by joint PD, no sensors,
  no controller), per terrain, and the real-time factor at the physics rate.
- ``depth``: wall time of one 224×224 depth frame for each rendering path (EGL, ray cast), noise
  model included, on the rough terrain.
- ``mpc``: iteration time (median, p99) of the convex MPC that the locomotion controller
  builds (its configuration, the robot model's mass and inertia, the trot of
  :mod:`optistate_env.control.gait`), OSQP iterations, and the speed-up over the reference
  research code's way of solving the same QP (CasADi ``Opti`` + qpOASES).
- ``closed_loop``: real-time factor of the simulated robot trotting under the controller.
- ``env`` / ``pipeline``: env steps per second (with and without depth); collector frames per
  second with 1 and 2 workers against the bare env; window-sample latency.
- ``kf``: the OptiState KF's predict+update time, its full tick with leg odometry, and batched
  filter-steps per second.
- ``gru``: GRU estimator latency at batch 1, window 10 (median µs, Hz), streaming one-tick
  latency (both modes), the NumPy helper, windowed throughput at batch 64.
- ``vit``: the depth encoder's latency per frame (batch 1, median; target 5 ms) and per frame in
  a batch, and one autoencoder training step, on an untrained model with the paper's config.
- ``soak`` (opt-in, not in the default run: about 6-10 minutes): one simulated hour of
  ``ClosedLoop-v0`` on flat ground with the KF fed to the MPC; memory at minute 5 and 60 and its
  growth, falls, non-finite observations (:mod:`optistate_env.study.soak`).
- ``endurance`` (opt-in: 16 simulated hours by default, ``endurance.seconds=`` shortens each
  cell): falls per simulated hour, their causes and velocity tracking per terrain × feedback ×
  robot (:mod:`optistate_env.study.endurance`).
- ``scale`` (opt-in, needs the ``ray`` extra; about a minute): collection frames per second with
  ``engine=ray`` against ``engine=local``, 1 and 2 workers, in the same run (:mod:`.scale`).

The bench wing holds all the project's timing code, one module per subject: :mod:`.sim`
(physics, depth, closed loop), :mod:`.mpc`, :mod:`.kf`, :mod:`.env` (env and pipeline),
:mod:`.online`, :mod:`.gru`, :mod:`.vit` and :mod:`.soak`. :data:`SECTIONS` names each
section's function; a section's module is imported when the section runs, so that
``only=mpc`` does not load torch.
"""

from __future__ import annotations

import importlib
import logging
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import pinocchio

__all__ = ["OPT_IN", "SECTIONS", "machine_info", "run_bench"]

log = logging.getLogger(__name__)


def machine_info() -> dict[str, Any]:
    """What the figures were measured on."""
    return {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "pinocchio": pinocchio.__version__,
    }


class _Section:
    """A section's function, ``module:function`` in this package, imported on its first call."""

    def __init__(self, target: str) -> None:
        self.module, _, self.function = target.partition(":")

    def __call__(self, **settings: Any) -> dict[str, Any]:
        module = importlib.import_module(f"{__name__}.{self.module}")
        return getattr(module, self.function)(**settings)

    def __repr__(self) -> str:
        return f"{__name__}.{self.module}.{self.function}"


SECTIONS: dict[str, Callable[[], dict[str, Any]]] = {
    "physics": _Section("sim:bench_physics"),
    "depth": _Section("sim:bench_depth"),
    "mpc": _Section("mpc:bench_mpc"),
    "closed_loop": _Section("sim:bench_closed_loop"),
    "kf": _Section("kf:bench_kf"),
    "env": _Section("env:bench_env"),
    "pipeline": _Section("env:bench_pipeline"),
    "online": _Section("online:bench_online"),
    "gru": _Section("gru:bench_gru"),
    "vit": _Section("vit:bench_vit"),
    "soak": _Section("soak:bench_soak"),
    "endurance": _Section("endurance:bench_endurance"),
    "scale": _Section("scale:bench_scale"),
}
OPT_IN = ("soak", "endurance", "scale")  # run only when named in ``only=``


def run_bench(
    only: list[str] | None = None, settings: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Run the selected sections (default: all but :data:`OPT_IN`) and return one JSON-ready
    dict. ``settings``: keyword arguments by section (``{"endurance": {"seconds": 600}}``)."""
    names = [n for n in SECTIONS if n not in OPT_IN] if not only else only
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown bench section(s) {unknown}: expected some of {list(SECTIONS)}")
    result: dict[str, Any] = {"machine": machine_info()}
    for name in names:
        log.info("bench: %s", name)
        t0 = time.perf_counter()
        result[name] = SECTIONS[name](**(settings or {}).get(name, {}))
        result[name]["bench_seconds"] = time.perf_counter() - t0
    return result
