"""Closed-loop trials: each estimator feeds the MPC (``OptiState/ClosedLoop-v0``), per terrain and
seed; falls, velocity-tracking RMSE and estimation RMSE.

Estimators: instances of the registry (:mod:`optistate_env.estimators`, labelled; the tables
and keys show the labels): ``truth`` (a reference, it reads the truth), ``optistate_kf`` (the
paper's filter), ``linear_kf`` (the Cheetah-style baseline), ``gru`` (a GRU checkpoint; with a
vision variant the env also runs the ViT ``encoder``) and any plugin (the env's own estimator,
``estimator=``). Every trial uses the paper's commands (straight runs on slippery and incline,
random elsewhere) and the same seeds for every estimator.

Metrics (``closed_loop.json``)::

    {label: {terrain: {"falls": int, "trials": int, "seconds": [..], "vel_rmse": [vx, vy, wz],
                           "est_rmse": {component: rmse, "mean": ...},
                           "substituted_ticks": int, "failures": int}}}

A substituted tick is one whose action the env did not pass to the MPC (outside the action Box
or non-finite; the env's own filter estimate stood in, ``info["action_fallbacks"]``). Every such
tick counts as a failure of the estimator that produced it: ``failures`` = falls + substituted
ticks, so an estimator rescued by the env's filter never looks sound.

Velocity RMSE compares the true body-frame (vx, vy) and yaw rate with the controller's ramped
command after the first command starts; estimation RMSE compares the action with the true state
of the observation it estimates (angles wrapped), over the ticks before a fall.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from optistate_env.estimators import EstimatorSpec, parse_specs
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.trial import check_learned, gru_checkpoint, run_trial

__all__ = ["check_learned", "plot_trials", "run_trial", "run_trials", "write_trials"]

log = logging.getLogger(__name__)


def run_trials(
    estimators: str | list[str | dict | EstimatorSpec],
    terrains: list[str],
    seeds: list[int],
    seconds: float = 30.0,
    checkpoint: str | None = None,
    encoder: str | None = None,
    robot: str | None = None,
    progress: bool = True,
    feedback: str = "action",
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Every estimator instance × terrain × seed; returns (aggregated metrics, per-trial rows),
    keyed by the instances' labels. ``estimators``: see
    :func:`~optistate_env.estimators.parse_specs`; a ``gru`` instance without its own
    ``checkpoint`` option uses ``checkpoint``. Every GRU checkpoint (and its need of an
    ``encoder``) is checked before any trial runs. Each trial is
    :func:`~optistate_env.study.trial.run_trial` (``feedback``: its feedback)."""

    specs = parse_specs(estimators)
    for spec in specs:
        if spec.name == "gru":
            check_learned(gru_checkpoint(spec, checkpoint), encoder)
    terrains = terrain_list(terrains)
    jobs = [(e, t, s) for e in specs for t in terrains for s in seeds]
    options = {"checkpoint": checkpoint, "encoder": encoder, "robot": robot}
    rows = [
        run_trial(e, t, s, seconds, feedback=feedback, **options)
        for e, t, s in tqdm(jobs, desc="closed loop", unit="trial", disable=not progress)
    ]
    metrics: dict[str, Any] = {}
    for e in (spec.label for spec in specs):
        metrics[e] = {}
        for t in terrains:
            rs = [r for r in rows if r["estimator"] == e and r["terrain"] == t]
            est = {k: float(np.mean([r["est_rmse"][k] for r in rs])) for k in rs[0]["est_rmse"]}
            falls = sum(r["fell"] for r in rs)
            substituted = sum(r["substituted_ticks"] for r in rs)
            metrics[e][t] = {
                "falls": falls,
                "substituted_ticks": substituted,
                "failures": falls + substituted,
                "trials": len(rs),
                "seconds": [r["seconds"] for r in rs],
                "vel_rmse": np.mean([r["vel_rmse"] for r in rs], axis=0).tolist(),
                "est_rmse": est,
            }
    return metrics, rows


def write_trials(out: Path, metrics: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    """``closed_loop.json``, ``closed_loop.md`` (the table) and ``closed_loop.png``; returns the
    Markdown lines."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "closed_loop.json").write_text(
        json.dumps({"metrics": metrics, "trials": rows}, indent=1)
    )
    lines = [
        "| estimator | terrain | falls / trials | substituted ticks | failures | vx RMSE | vy RMSE "
        "| wz RMSE | est. mean RMSE |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e, by_t in metrics.items():
        for t, m in by_t.items():
            v = m["vel_rmse"]
            lines.append(
                f"| {e} | {t} | {m['falls']} / {m['trials']} | {m['substituted_ticks']} | "
                f"{m['failures']} | {v[0]:.3f} | {v[1]:.3f} | "
                f"{v[2]:.3f} | {m['est_rmse']['mean']:.4f} |"
            )
    (out / "closed_loop.md").write_text("\n".join(lines) + "\n")
    plot_trials(out / "closed_loop.png", metrics)
    return lines


def plot_trials(path: Path, metrics: dict[str, Any]) -> None:
    """Bars: velocity-tracking RMSE (vx) and estimation mean RMSE per estimator and terrain,
    falls written above the bars."""
    from optistate_env.plotting import pyplot

    plt = pyplot()

    estimators = list(metrics)
    terrains = list(next(iter(metrics.values())))
    width = 0.8 / max(len(estimators), 1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for j, (ax, what) in enumerate(zip(axes, ("vel", "est"), strict=True)):
        for i, e in enumerate(estimators):
            xs = np.arange(len(terrains)) + i * width
            if what == "vel":
                ys = [metrics[e][t]["vel_rmse"][0] for t in terrains]
            else:
                ys = [metrics[e][t]["est_rmse"]["mean"] for t in terrains]
            ax.bar(xs, ys, width, label=e)
            if j == 0:
                for x, t in zip(xs, terrains, strict=True):
                    f = metrics[e][t]["falls"]
                    if f:
                        ax.text(x, ax.get_ylim()[1] * 0.02, f"{f} fell", rotation=90, fontsize=7)
        ax.set_xticks(np.arange(len(terrains)) + 0.4 - width / 2, terrains)
        ax.set_title("velocity tracking RMSE, vx (m/s)" if what == "vel"
                     else "estimation RMSE, mean over 12 components")  # fmt: skip
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
