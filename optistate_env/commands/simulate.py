"""``optistate simulate``: the robot standing under joint PD on each terrain, sensors at the
estimator rate (200 Hz), depth at the camera rate; what the simulation did, per terrain."""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from optistate_env.control.pd import JointPD
from optistate_env.robots import load_robot
from optistate_env.sim import TERRAINS, World

__all__ = ["simulate"]


def simulate(cfg: dict[str, Any]) -> tuple[list[str], list[dict[str, Any]]]:
    """Run ``cfg["seconds"]`` simulated seconds on ``cfg["terrain"]`` (or every terrain);
    returns (the table's lines, one row per terrain).

    Raises:
        ValueError: ``seconds`` outside (0, 3600], an unknown terrain or robot.
    """
    terrains = list(TERRAINS) if cfg["terrain"] == "all" else [cfg["terrain"]]
    seconds = float(cfg["seconds"])
    if not 0 < seconds <= 3600:
        raise ValueError(f"seconds: expected a number in (0, 3600], got {seconds}")
    robot = load_robot(cfg["robot"])
    rows = []
    for terrain in tqdm(terrains, desc="simulate", unit="terrain", file=sys.stderr):
        world = World(robot=robot, terrain=terrain, seed=int(cfg["seed"]))
        pd = JointPD(60.0, 2.0, robot.torque_limit)
        steps = round(seconds / world.dt)
        tick = round(0.005 / world.dt)  # sensors at the estimator rate (200 Hz)
        frame_every = 1.0 / world.config.depth.rate_hz
        next_frame, frames, valid, reads, heights, tilts = 0.0, 0, [], 0, [], []
        t0 = time.perf_counter()
        fell = False
        for k in range(steps):
            q, dq = world.joint_state()
            world.step(pd(robot.stand_pose, q, dq))
            if k % tick == tick - 1:
                world.read_sensors()
                reads += 1
                x = world.true_state()
                heights.append(x[5] - world.terrain.height(x[3], x[4]))
                tilts.append(float(np.max(np.abs(x[:2]))))
                fell = fell or world.fallen()
            if cfg["depth"] and world.time >= next_frame:
                img = world.render_depth()
                valid.append(float(np.mean(img > 0)))
                frames += 1
                next_frame += frame_every
        wall = time.perf_counter() - t0
        rows.append(
            {
                "terrain": terrain,
                "friction": world.terrain.config.friction,
                "sim_seconds": world.time,
                "wall_seconds": wall,
                "real_time_factor": world.time / wall,
                "physics_steps": steps,
                "sensor_reads": reads,
                "depth_frames": frames,
                "depth_backend": world.camera.backend if cfg["depth"] else None,
                "depth_valid_fraction": float(np.mean(valid)) if valid else None,
                "mean_height_m": float(np.mean(heights)),
                "max_tilt_rad": float(np.max(tilts)),
                "fell": bool(fell),
            }
        )
        world.close()
    lines = [
        f"robot {robot.name} ({robot.mass:.2f} kg), standing under joint PD for {seconds:g} s "
        "per terrain, sensors at 200 Hz, depth at 60 Hz:",
        f"{'terrain':<9} {'mu':>5} {'steps':>6} {'RTF':>6} {'height':>7} {'tilt':>6} "
        f"{'frames':>6} {'valid':>6} fell",
    ]
    for r in rows:
        valid_s = (
            f"{r['depth_valid_fraction']:.2f}" if r["depth_valid_fraction"] is not None else "-"
        )
        lines.append(
            f"{r['terrain']:<9} {r['friction']:5.2f} {r['physics_steps']:6d} "
            f"{r['real_time_factor']:6.1f} {r['mean_height_m']:7.3f} {r['max_tilt_rad']:6.3f} "
            f"{r['depth_frames']:6d} {valid_s:>6} {r['fell']}"
        )
    return lines, rows
