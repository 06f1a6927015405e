"""``optistate walk``: trot under the convex MPC fed by the ground truth on each terrain;
velocity-tracking RMSE, tilt, distance and MPC fallbacks per terrain."""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm

from optistate_env.robots import load_robot
from optistate_env.sim import TERRAINS
from optistate_env.study.trial import run_trial

__all__ = ["walk"]


def walk(cfg: dict[str, Any]) -> tuple[list[str], list[dict[str, Any]]]:
    """Walk ``cfg["seconds"]`` on ``cfg["terrain"]`` (or every terrain) under ``cfg["command"]``
    (random, straight, or a fixed ``[vx, vy, yaw_rate]``); returns (the table's lines, one row
    per terrain)."""
    terrains = list(TERRAINS) if cfg["terrain"] == "all" else [cfg["terrain"]]
    if isinstance(cfg["command"], list):
        command: str | tuple[float, ...] = tuple(float(v) for v in cfg["command"])
        mode = "fixed"
    else:
        command = mode = str(cfg["command"])
    robot = load_robot(cfg["robot"])
    rows = []
    for terrain in tqdm(terrains, desc="walk", unit="terrain", file=sys.stderr):
        # the one loop, truth-fed (the env's optistate_kf runs beside it)
        r = run_trial(
            "optistate_kf", terrain, int(cfg["seed"]), float(cfg["seconds"]), command=command,
            feedback="truth", robot=robot,
        )  # fmt: skip
        rows.append(r)
    lines = [
        f"robot {robot.name}, trot under convex MPC fed by ground truth, {mode} "
        f"commands, seed {cfg['seed']}:",
        f"{'terrain':<9} {'time':>6} {'fell':>5} {'vx_rmse':>8} {'vy_rmse':>8} {'wz_rmse':>8} "
        f"{'tilt':>6} {'dist':>6} {'fallbk':>6} {'RTF':>5}",
    ]
    for r in rows:
        lines.append(
            f"{r['terrain']:<9} {r['seconds']:6.1f} {r['fell']!s:>5} {r['vel_rmse'][0]:8.3f} "
            f"{r['vel_rmse'][1]:8.3f} {r['vel_rmse'][2]:8.3f} {r['max_tilt']:6.3f} "
            f"{r['distance']:6.2f} {r['mpc_fallbacks']:6d} {r['seconds'] / r['wall_seconds']:5.2f}"
        )
    return lines, rows
