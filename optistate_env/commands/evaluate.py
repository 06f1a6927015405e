"""``optistate evaluate`` on fresh runs: every estimator on every terrain, offline on the same
truth-fed logged run and (``closed_loop=true``) feeding the MPC; writes ``report.md``,
``metrics.json`` and the plots to ``cfg["out"]``. (Held-out mode, ``dataset=``, is
:func:`optistate_env.study.heldout.evaluate_heldout`.)"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from optistate_env.control.trial import run_walk
from optistate_env.estimation.evaluate import (
    offline_metrics,
    paper_command,
    plot_estimates,
    record_runs,
    write_report,
)
from optistate_env.estimators import attach_truth, parse_specs
from optistate_env.metrics import per_component
from optistate_env.robots import load_robot
from optistate_env.sim.terrain import terrain_list
from optistate_env.sim.world import World

__all__ = ["evaluate_terrains"]


def evaluate_terrains(cfg: dict[str, Any]) -> dict[str, Any]:
    """Score ``cfg["estimators"]`` on ``cfg["terrain"]``; returns the metrics
    (``{"offline": ..., "closed_loop": {label: {terrain: ...}}}``) written to ``metrics.json``.

    Raises:
        ValueError: an unknown estimator (listing the registry) or terrain.
    """
    terrains = terrain_list(cfg["terrain"])
    names = parse_specs(cfg["estimators"])  # refuses unknown names, listing available()
    robot = load_robot(cfg["robot"])
    out = Path(cfg["out"])
    seconds, seed = float(cfg["seconds"]), int(cfg["seed"])
    logs = record_runs(robot, terrains, seconds, seed)
    offline, estimates = offline_metrics(robot, logs, names)
    metrics: dict[str, Any] = {"offline": offline}
    if cfg["closed_loop"]:
        cl: dict[str, Any] = {}
        jobs = [(e, t) for e in names for t in terrains]
        for spec, terrain in tqdm(jobs, desc="closed loop", unit="run", file=sys.stderr):
            world = World(robot=robot, terrain=terrain, seed=seed)  # as run_walk makes it
            estimator = spec.make(robot)
            attach_truth(estimator, world.true_state)  # a reference that reads the truth
            r = run_walk(
                robot,
                terrain,
                seconds=seconds,
                command=paper_command(terrain),
                seed=seed,
                world=world,
                estimator=estimator,
            )
            est = per_component(r.est_rmse or [float("nan")] * 12)
            cl.setdefault(spec.label, {})[terrain] = {
                "fell": r.fell,
                "seconds": r.seconds,
                "vel_rmse": list(r.vel_rmse),
                "est_rmse": est,
                "rejected": r.rejected,
                "mpc_fallbacks": r.mpc_fallbacks,
                "substituted_ticks": r.substituted_ticks,
                # every tick the estimator could not feed the MPC is its failure, as a fall is
                "failures": int(r.fell) + r.substituted_ticks,
            }
        metrics["closed_loop"] = cl
    plots = []
    if cfg["plots"]:
        out.mkdir(parents=True, exist_ok=True)
        plots = [plot_estimates(out, logs, estimates, t) for t in terrains]
    write_report(out, metrics, cfg, plots)
    return metrics
