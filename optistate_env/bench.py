"""Benchmarks behind ``optistate bench``: JSON-ready dicts of medians measured in one run.

Sections (select with ``only=physics,depth``):

- ``physics``: MuJoCo steps per second of the bare world (robot held by joint PD, no sensors,
  no controller), per terrain, and the real-time factor at the physics rate.
- ``depth``: wall time of one 224×224 depth frame for each rendering path (EGL, ray cast), noise
  model included, on the rough terrain.

- ``mpc``: convex-MPC iteration time (median, p99), OSQP iterations, and the speed-up over the
  reference research code's way of solving the same QP (CasADi ``Opti`` + qpOASES).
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

Later sections (KF, env, learning) register themselves in :data:`SECTIONS`.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from optistate_env.control.pd import JointPD
from optistate_env.sim import DepthConfig, World, WorldConfig

__all__ = ["SECTIONS", "bench_depth", "bench_physics", "machine_info", "run_bench"]

log = logging.getLogger(__name__)


def machine_info() -> dict[str, Any]:
    """What the figures were measured on."""
    import pinocchio

    return {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "pinocchio": pinocchio.__version__,
    }


def bench_physics(
    steps: int = 2000, repeats: int = 5, terrains: tuple[str, ...] = ("flat", "rough")
) -> dict[str, Any]:
    """Physics steps per second (median over ``repeats`` runs of ``steps`` steps) per terrain."""
    out: dict[str, Any] = {}
    for terrain in terrains:
        world = World(terrain=terrain, seed=0)
        robot, m, d = world.robot, world.model, world.data
        pd = JointPD(60.0, 2.0, robot.torque_limit)
        qa, va, act = world.index.joint_qpos, world.index.joint_dof, world.index.actuators
        rates, pd_rates = [], []
        for _ in range(repeats):
            world.reset(seed=0)
            t0 = time.perf_counter()
            for _ in range(steps):
                mujoco.mj_step(m, d)
            rates.append(steps / (time.perf_counter() - t0))
            world.reset(seed=0)
            t0 = time.perf_counter()
            for _ in range(steps):
                d.ctrl[act] = pd(robot.stand_pose, d.qpos[qa], d.qvel[va])
                mujoco.mj_step(m, d)
            pd_rates.append(steps / (time.perf_counter() - t0))
        med = float(np.median(rates))
        out[terrain] = {
            "mj_step_per_s": med,
            "with_joint_pd_steps_per_s": float(np.median(pd_rates)),
            "real_time_factor": med * world.dt,
        }
    return out


def bench_depth(frames: int = 20, width: int = 224, height: int = 224) -> dict[str, Any]:
    """Median milliseconds per depth frame for each rendering path (noise included)."""
    out: dict[str, Any] = {"width": width, "height": height}
    for backend in ("egl", "raycast"):
        cfg = WorldConfig(depth=DepthConfig(width=width, height=height, backend=backend))
        try:
            world = World(terrain="rough", seed=0, config=cfg)
            world.render_depth()  # warm-up: context creation, first upload
        except RuntimeError as exc:
            out[backend] = {"available": False, "reason": str(exc)}
            continue
        times = []
        for k in range(frames):
            world.step(np.zeros(12))
            world.data.qpos[world.index.free_qpos] += 0.01 * k  # a different view each frame
            t0 = time.perf_counter()
            world.render_depth()
            times.append(time.perf_counter() - t0)
        out[backend] = {
            "available": True,
            "frame_ms_median": 1e3 * float(np.median(times)),
            "frame_ms_p90": 1e3 * float(np.percentile(times, 90)),
        }
        world.close()
    if out.get("egl", {}).get("available") and out.get("raycast", {}).get("available"):
        out["raycast_over_egl"] = out["raycast"]["frame_ms_median"] / out["egl"]["frame_ms_median"]
    return out


def bench_mpc_section(n_iters: int = 200) -> dict[str, Any]:
    """MPC iteration time (QP data + OSQP solve) at horizon 10, OSQP iterations, and the same QP
    solved the reference research code's way (CasADi Opti + qpOASES, rebuilt each call)."""
    from optistate_env.control.mpc import bench_mpc

    return bench_mpc(n_iters=n_iters, seed=0)


def bench_closed_loop(seconds: float = 5.0) -> dict[str, Any]:
    """Real-time factor of sim + controller (trot, random commands, ground-truth feedback):
    simulated seconds per wall second, per terrain."""
    from optistate_env.control.trial import run_walk
    from optistate_env.robots import load_robot

    robot = load_robot()
    out: dict[str, Any] = {"seconds_simulated": seconds}
    for terrain in ("flat", "rough"):
        r = run_walk(robot, terrain, seconds=seconds, seed=0)
        out[terrain] = {
            "real_time_factor": r.seconds / r.wall_seconds,
            "fell": r.fell,
            "mpc_solves": r.mpc_solves,
            "mpc_fallbacks": r.mpc_fallbacks,
        }
    return out


def bench_kf_section() -> dict[str, Any]:
    """OptiState KF: predict+update time (one filter), the full per-tick step with leg odometry,
    and filter-steps per second of a batch of filters."""
    from optistate_env.estimation.bench import bench_kf

    return bench_kf()


def bench_env_section() -> dict[str, Any]:
    """Env steps per second, with and without depth."""
    from optistate_env.data.bench import bench_env

    return bench_env()


def bench_pipeline_section() -> dict[str, Any]:
    """Collector frames per second (1 and 2 workers) against the bare env; window sampling."""
    from optistate_env.data.bench import bench_pipeline

    return bench_pipeline()


def bench_vit_section() -> dict[str, Any]:
    """ViT depth encoder: latency per frame (batch 1 and batched) and a training step."""
    from optistate_env.perception.bench import bench_vit

    return bench_vit()


def bench_gru_section() -> dict[str, Any]:
    """GRU estimator latency at batch 1, window 10 (windowed and streaming), CPU."""
    from optistate_env.learning.bench import bench_gru

    return bench_gru()


def bench_online_section() -> dict[str, Any]:
    """The whole online pipeline (depth 60 Hz, ViT, KF, GRU, MPC) on one core: real-time factor."""
    from optistate_env.study.bench import bench_online

    return bench_online()


def bench_soak_section() -> dict[str, Any]:
    """One simulated hour of ClosedLoop-v0 (flat, KF feedback): memory growth, falls, finiteness."""
    from optistate_env.study.soak import bench_soak

    return bench_soak()


SECTIONS: dict[str, Callable[[], dict[str, Any]]] = {
    "physics": bench_physics,
    "depth": bench_depth,
    "mpc": bench_mpc_section,
    "closed_loop": bench_closed_loop,
    "kf": bench_kf_section,
    "env": bench_env_section,
    "pipeline": bench_pipeline_section,
    "online": bench_online_section,
    "gru": bench_gru_section,
    "vit": bench_vit_section,
    "soak": bench_soak_section,
}
OPT_IN = ("soak",)  # run only when named in ``only=``


def run_bench(only: list[str] | None = None) -> dict[str, Any]:
    """Run the selected sections (default: all but :data:`OPT_IN`) and return one JSON-ready
    dict."""
    names = [n for n in SECTIONS if n not in OPT_IN] if not only else only
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown bench section(s) {unknown}: expected some of {list(SECTIONS)}")
    result: dict[str, Any] = {"machine": machine_info()}
    for name in names:
        log.info("bench: %s", name)
        t0 = time.perf_counter()
        result[name] = SECTIONS[name]()
        result[name]["bench_seconds"] = time.perf_counter() - t0
    return result
