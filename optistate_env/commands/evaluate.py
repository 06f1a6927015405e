"""``optistate evaluate`` on fresh runs: every estimator on every terrain, offline on the same
truth-fed recorded run and (``closed_loop=true``) feeding the MPC, each trial on the one loop
(:func:`~optistate_env.study.trial.run_trial`, as ``optistate closed-loop``); writes ``report.md``,
``metrics.json`` and the plots to ``cfg["out"]``. (Held-out mode, ``dataset=``, is
:func:`optistate_env.study.heldout.evaluate_heldout`.)"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from optistate_env.estimators import parse_specs
from optistate_env.robots import load_robot
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.evaluate import offline_metrics, plot_estimates, record_runs, write_report
from optistate_env.study.trial import run_trial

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
            r = run_trial(
                spec, terrain, seed, seconds, feedback=str(cfg["feedback"]), robot=robot,
                checkpoint=cfg.get("checkpoint"),
            )  # fmt: skip
            cl.setdefault(spec.label, {})[terrain] = {
                "fell": r["fell"],
                "seconds": r["seconds"],
                "vel_rmse": r["vel_rmse"],
                "est_rmse": r["est_rmse"],
                "rejected": r["rejected"],
                "mpc_fallbacks": r["mpc_fallbacks"],
                "substituted_ticks": r["substituted_ticks"],
                # every tick the estimator could not feed the MPC is its failure, as a fall is
                "failures": int(r["fell"]) + r["substituted_ticks"],
                "trajectory": r["trajectory"],
            }
        metrics["closed_loop"] = cl
    plots = []
    if cfg["plots"]:
        out.mkdir(parents=True, exist_ok=True)
        plots = [plot_estimates(out, logs, estimates, t) for t in terrains]
    write_report(out, metrics, cfg, plots)
    return metrics
