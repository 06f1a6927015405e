"""Endurance: long closed-loop walks per terrain × feedback × robot, with every fall explained.

Each cell walks ``seconds`` of simulated time as consecutive :func:`~optistate_env.study.trial.
run_trial` episodes of at most ``episode_seconds`` (the one loop): episode ``k`` of a cell is
seed ``seed + k``, so a fall ends its episode, the next one starts from a reset with the next
seed, and the run goes on. A cell reports falls per simulated hour, each fall's cell, seed,
episode time, position and cause (:mod:`optistate_env.study.falls`: slip, stumble, tilt or
low, and which leg), the episodes that left the simulated ground (recorded apart, never falls),
the velocity-tracking RMSE over all its ticks, and the estimator's failures (substituted ticks,
MPC fallbacks). An episode that raises is recorded with its error (its time is not counted) and
the cell goes on with the next seed; :data:`MAX_ERRORS` in a row end the cell, said in
``aborted``.

Feedback: ``truth`` (the true state feeds the MPC, the OptiState KF running beside it) or any
registered estimator (its estimate, as the env's action, feeds the MPC). Commands are the paper's
random ones on every terrain (vx −0.3…0.8 m/s, vy ±0.3, yaw rate ±0.5, held 2–5 s), scaled for
another robot at equal Froude number (:meth:`~optistate_env.sim.commands.CommandConfig.
froude_scaled`).

>>> from optistate_env.study.endurance import endurance_cell
>>> cell = endurance_cell("rough", "optistate_kf", seconds=600.0)   # ~2 min wall
>>> cell["falls_per_hour"], cell["vel_rmse"], [f["cause"] for f in cell["falls"]]

:func:`endurance` runs a grid of cells over worker processes; ``optistate bench only=endurance``
runs it (:mod:`optistate_env.bench.endurance`). With ``cells_dir``, each cell is written there as
one JSON file the moment it ends (``<robot>__<terrain>__<feedback>.json``), so a grid stopped
after hours keeps every finished cell, and a grid started again with the same ``cells_dir``
takes the cells already there whose settings match (seconds, seed, episode length, env options)
instead of walking them again.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env import estimators
from optistate_env.robots.robot import load_robot
from optistate_env.robots.scale import length_ratio
from optistate_env.sim.commands import CommandConfig
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.leaderboard import code_version
from optistate_env.study.trial import run_trial

__all__ = ["endurance", "endurance_cell"]

log = logging.getLogger(__name__)

MAX_ERRORS = 3  # episodes in a row that raise end a cell (recorded in "aborted")


def _command(robot: Any) -> CommandConfig:
    cmd = CommandConfig(mode="random")
    if robot is None:
        return cmd
    return cmd.froude_scaled(math.sqrt(length_ratio(load_robot(robot))))


def endurance_cell(
    terrain: str,
    feedback: str = "truth",
    robot: str | None = None,
    seconds: float = 3600.0,
    seed: int = 0,
    episode_seconds: float = 600.0,
    env_options: dict[str, Any] | None = None,
    recovery_seconds: float = 2.0,
) -> dict[str, Any]:
    """One cell: ``seconds`` of walking on ``terrain`` with ``feedback`` (``truth`` or an
    estimator instance) on ``robot`` (None: built-in, or an MJCF/URDF path); see the module
    docstring. ``env_options``: more env keywords (``disturbances=``, ``faults=``); with
    pushes, a push is recovered unless the robot falls within ``recovery_seconds`` of its
    start (``pushes``, ``pushes_failed``, ``push_recovery``). Returns a JSON-ready dict.

    Raises:
        ValueError: non-positive seconds or episode_seconds, an unknown terrain or estimator.
    """
    for name, v in (("seconds", seconds), ("episode_seconds", episode_seconds)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"endurance {name}: expected a positive number of seconds, got {v!r}")
    terrain_list([terrain])
    if feedback == "truth":
        estimator, fb = "optistate_kf", "truth"
    else:
        estimators.parse_specs([feedback])  # unknown names: listing the registry
        estimator, fb = feedback, "action"
    command = _command(robot)
    t0 = time.perf_counter()
    done, k = 0.0, 0
    falls, left, errors, episodes = [], [], [], []
    aborted, in_a_row = None, 0
    n_pushes, pushes_failed = 0, 0
    sq, ticks = np.zeros(3), 0
    counters = {"substituted_ticks": 0, "mpc_fallbacks": 0}
    while seconds - done > 1e-6:
        length = min(episode_seconds, seconds - done)
        ep_seed = seed + k
        try:
            row = run_trial(estimator, terrain, ep_seed, length, command=command, feedback=fb,
                            robot=robot, env_options=env_options)  # fmt: skip
        except Exception as exc:  # recorded, and the cell goes on with the next seed
            log.warning("endurance %s/%s seed %d: %s", terrain, feedback, ep_seed, exc)
            errors.append({"seed": ep_seed, "error": f"{type(exc).__name__}: {exc}"})
            k += 1
            in_a_row += 1
            if in_a_row >= MAX_ERRORS:
                aborted = f"{MAX_ERRORS} episodes in a row raised"
                break
            continue
        in_a_row = 0
        t = row["seconds"]
        episodes.append({"seed": ep_seed, "seconds": t, "fell": row["fell"]})
        n_pushes += len(row["pushes"])
        if row["fell"]:
            falls.append({"seed": ep_seed, "time": done + t, "episode_time": t, **row["fall"]})
            after = [p for p in row["pushes"] if 0.0 <= t - p <= recovery_seconds]
            if after:
                falls[-1]["after_push"] = t - max(after)
                pushes_failed += 1
        if row["left_terrain"]:
            left.append({"seed": ep_seed, "time": done + t, "episode_time": t})
        n = row["vel_ticks"]
        if n:
            sq += n * np.square(row["vel_rmse"])
            ticks += n
        for c in counters:
            counters[c] += row[c]
        done += t
        k += 1
        log.info("endurance %s/%s: %.0f of %.0f s, %d falls", terrain, feedback, done, seconds,
                 len(falls))  # fmt: skip
    vel = np.sqrt(sq / ticks) if ticks else np.full(3, np.nan)
    hours = done / 3600.0
    return {
        "terrain": terrain,
        "feedback": feedback,
        "robot": robot or "builtin",
        "seed": seed,
        "simulated_seconds": done,
        "episodes": len(episodes),
        "falls": falls,
        "n_falls": len(falls),
        "falls_per_hour": len(falls) / hours if hours > 0 else float("nan"),
        "left_terrain": left,
        "errors": errors,
        "aborted": aborted,
        "pushes": n_pushes,
        "pushes_failed": pushes_failed,
        "push_recovery": 1.0 - pushes_failed / n_pushes if n_pushes else float("nan"),
        "vel_rmse": vel.tolist(),
        "vel_rmse_mean": float(np.mean(vel)),
        **counters,
        "command": {
            "mode": command.mode,
            "vx_range": list(command.vx_range),
            "vy_max": command.vy_max,
            "yaw_rate_max": command.yaw_rate_max,
            "hold_range": list(command.hold_range),
        },
        "episode_seeds": [e["seed"] for e in episodes],
        "wall_seconds": time.perf_counter() - t0,
    }


def _run_cell(args: tuple) -> dict[str, Any]:
    *cell, options = args
    out = endurance_cell(*cell, env_options=options)
    out["settings"] = _cell_settings(args)
    return out


def _cell_settings(job: tuple) -> dict[str, Any]:
    """What a cell's result depends on, as written in its file (and compared on resume)."""
    terrain, feedback, robot, seconds, seed, episode_seconds, options = job
    return {"terrain": terrain, "feedback": feedback, "robot": robot or "builtin",
            "seconds": float(seconds), "seed": int(seed),
            "episode_seconds": float(episode_seconds), "env_options": options}  # fmt: skip


def _cell_path(cells_dir: Path, job: tuple) -> Path:
    terrain, feedback, robot = job[:3]
    name = "builtin" if robot is None else Path(str(robot)).stem
    return cells_dir / f"{name}__{terrain}__{feedback}.json"


def _finished(cells_dir: Path | None, job: tuple, code: str) -> dict[str, Any] | None:
    """The cell already in ``cells_dir`` for ``job`` when its settings match; else None (a file
    with other settings, or one that does not parse, is logged and walked again). A cell made
    by other code (its ``code``, :func:`~optistate_env.study.leaderboard.code_version`) is taken
    with a warning: delete its file to walk it again."""
    if cells_dir is None:
        return None
    path = _cell_path(cells_dir, job)
    if not path.exists():
        return None
    try:
        cell = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        log.warning("endurance: %s does not parse (%s); walking the cell again", path, exc)
        return None
    # through JSON, so that tuples and lists in the env options compare alike
    if cell.get("settings") != json.loads(json.dumps(_cell_settings(job))):
        log.warning("endurance: %s has other settings; walking the cell again", path)
        return None
    if cell.get("code") != code:
        log.warning("endurance: %s was made by code %s, this is %s; taken (delete it to walk "
                    "the cell again)", path, cell.get("code"), code)  # fmt: skip
    log.info("endurance: %s taken from %s", "/".join(map(str, job[:2])), path)
    return cell


def _write(cells_dir: Path | None, job: tuple, cell: dict[str, Any], code: str) -> None:
    if cells_dir is None:
        return
    cell["code"] = code
    path = _cell_path(cells_dir, job)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(cell, indent=1))
    tmp.replace(path)  # whole or not at all


def endurance(
    terrains: Any = "all",
    feedbacks: Any = ("truth", "linear_kf", "optistate_kf", "inekf"),
    robots: Any = (None,),
    seconds: float = 3600.0,
    seed: int = 0,
    episode_seconds: float = 600.0,
    workers: int | None = None,
    env_options: dict[str, Any] | None = None,
    cells_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Every cell of terrains × feedbacks × robots (see :func:`endurance_cell`), over
    ``workers`` processes (default: the machine's CPUs); ``cells_dir``: a folder each finished
    cell is written to, and taken back from on a second run (module docstring). Returns
    ``{"cells": [...], "table": [...], "settings": {...}}``, the table one row a cell: falls per
    hour, tracking RMSE, left the terrain, errors."""
    names = terrain_list(terrains)
    fbs = [feedbacks] if isinstance(feedbacks, str) else list(feedbacks)
    fbs = [f for item in fbs for f in str(item).split(",") if f]
    rbs = [robots] if isinstance(robots, str) or robots is None else list(robots)
    jobs = [(t, f, r, seconds, seed, episode_seconds, env_options)
            for r in rbs for t in names for f in fbs]  # fmt: skip
    folder = None if cells_dir is None else Path(cells_dir)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    code = code_version() if folder is not None else ""
    cells: list[dict[str, Any] | None] = [_finished(folder, j, code) for j in jobs]
    todo = [i for i, c in enumerate(cells) if c is None]
    n = max(1, min(len(todo), workers or os.cpu_count() or 1))
    t0 = time.perf_counter()
    if n == 1:
        for i in todo:
            cells[i] = _run_cell(jobs[i])
            _write(folder, jobs[i], cells[i], code)
    else:
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_run_cell, jobs[i]): i for i in todo}
            for fut in as_completed(futures):
                i = futures[fut]
                cells[i] = fut.result()
                _write(folder, jobs[i], cells[i], code)
    table = [{"robot": c["robot"], "terrain": c["terrain"], "feedback": c["feedback"],
              "hours": c["simulated_seconds"] / 3600.0, "falls": c["n_falls"],
              "falls_per_hour": c["falls_per_hour"], "vel_rmse_mean": c["vel_rmse_mean"],
              "left_terrain": len(c["left_terrain"]), "errors": len(c["errors"]),
              "pushes": c["pushes"], "push_recovery": c["push_recovery"],
              "causes": sorted(f"{f['cause']}:{f['leg']}" for f in c["falls"])}
             for c in cells]  # fmt: skip
    return {
        "settings": {
            "terrains": names,
            "feedbacks": fbs,
            "robots": [r or "builtin" for r in rbs],
            "seconds": seconds,
            "seed": seed,
            "episode_seconds": episode_seconds,
            "env_options": env_options,
            "workers": n,
            "cells_dir": None if folder is None else str(folder),
            "cells_taken": len(jobs) - len(todo),
        },
        "table": table,
        "cells": cells,
        "wall_seconds": time.perf_counter() - t0,
    }
