"""``optistate fit-noise``: fit the OptiState KF's process and measurement noise (Q, R) from
truth-fed runs (fresh ones through the one loop, or a dataset's trajectories), and check the
fit by the mean normalised innovation squared (NIS) per measurement block."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from optistate_env.conventions import STATE_NAMES
from optistate_env.data.dataset import open_dataset
from optistate_env.estimation.fit import fit_noise, innovation_stats
from optistate_env.robots import load_robot
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.evaluate import record_runs

__all__ = ["fit_noise_runs"]


def fit_noise_runs(cfg: dict[str, Any]) -> list[str]:
    """Fit Q, R on the trajectories of ``cfg["dataset"]`` or on fresh truth-fed runs (one per
    terrain, in memory: collect a dataset to keep them); writes ``noise_optistate_kf.json``
    and ``fit.json`` (the settings and each run's innovation statistics) to ``cfg["out"]``;
    returns the summary's lines."""
    robot = load_robot(cfg["robot"])
    out = Path(cfg["out"])
    if cfg["dataset"]:
        ds = open_dataset(cfg["dataset"])
        logs = [ds.recording(int(t)) for t in ds.trajectory_ids()]
    else:
        runs = record_runs(
            robot, terrain_list(cfg["terrain"]), float(cfg["seconds"]), int(cfg["seed"])
        )
        logs = list(runs.values())
    noise = fit_noise(robot, logs)
    path = noise.save(out / "noise_optistate_kf.json")
    stats = []
    for run in logs:
        nis, rmse = innovation_stats(robot, run, noise)
        rmse_named = dict(zip(STATE_NAMES, rmse.tolist(), strict=True))
        stats.append({"run": run.meta, "mean_nis": nis, "rmse": rmse_named})
    (out / "fit.json").write_text(json.dumps({"config": cfg, "innovations": stats}, indent=1))
    lines = [
        f"fitted Q, R from {len(logs)} run(s) -> {path}",
        "mean NIS per block (consistent filter: orientation 3, height 1, gyro 3, velocity 3):",
    ]
    for s in stats:
        nis = ", ".join(f"{k} {v:.2f}" for k, v in s["mean_nis"].items())
        lines.append(f"  {s['run'].get('terrain')}: {nis}")
    lines.append(
        f"use it with KFConfig(noise={str(path)!r}); the shipped default is "
        "optistate_env/data/noise_optistate_kf.json"
    )
    return lines
