"""Simulation timings for ``optistate bench``: physics steps per second of the bare world, depth
frames per rendering path, and the real-time factor of the robot trotting under the controller."""

from __future__ import annotations

import time
from typing import Any

import mujoco
import numpy as np

from optistate_env.control.pd import JointPD
from optistate_env.robots import load_robot
from optistate_env.sim import DepthConfig, World, WorldConfig
from optistate_env.study.trial import run_trial

__all__ = ["bench_closed_loop", "bench_depth", "bench_physics"]


def bench_physics(
    steps: int = 2000, repeats: int = 5, terrains: tuple[str, ...] = ("flat", "rough")
) -> dict[str, Any]:
    """Physics steps per second (median over ``repeats`` runs of ``steps`` steps) per terrain."""
    out: dict[str, Any] = {}
    for terrain in terrains:
        world = World(terrain=terrain, seed=0)
        robot = world.robot
        pd = JointPD(60.0, 2.0, robot.torque_limit)
        qa, va, act = world.index.joint_qpos, world.index.joint_dof, world.index.actuators
        rates, pd_rates = [], []
        for _ in range(repeats):
            # a reset rebuilds the rough world: its model and data are new ones
            world.reset(seed=0)
            m, d = world.model, world.data
            t0 = time.perf_counter()
            for _ in range(steps):
                mujoco.mj_step(m, d)
            rates.append(steps / (time.perf_counter() - t0))
            world.reset(seed=0)
            m, d = world.model, world.data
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


def bench_closed_loop(seconds: float = 5.0) -> dict[str, Any]:
    """Real-time factor of sim + controller (trot, random commands, ground-truth feedback):
    simulated seconds per wall second, per terrain."""
    robot = load_robot()
    out: dict[str, Any] = {"seconds_simulated": seconds}
    for terrain in ("flat", "rough"):
        # the one loop: the env's step, truth-fed, random commands
        r = run_trial("optistate_kf", terrain, 0, seconds, command="random", feedback="truth",
                      robot=robot)  # fmt: skip
        out[terrain] = {
            "real_time_factor": r["seconds"] / r["wall_seconds"],
            "fell": r["fell"],
            "mpc_solves": r["mpc_solves"],
            "mpc_fallbacks": r["mpc_fallbacks"],
        }
    return out
