"""Comparing estimators against ground truth on recorded runs and in the loop.

Offline (like with like): one truth-fed run per terrain is recorded through the one loop
(:func:`~optistate_env.study.trial.run_trial`, ``feedback="truth"``, ``record=True``), and every
estimator replays the same recording (:func:`~optistate_env.estimation.recording.replay`),
starting at the first true state. In the loop: each estimator feeds the MPC (the same
:func:`~optistate_env.study.trial.run_trial` as ``optistate closed-loop``, so the same seed is
the same trial) and reports falls and tracking error beside the estimation error.

Metrics (``metrics.json``, stable keys)::

    {"offline": {estimator: {terrain: {component: rmse, ..., "mean": ..., "rejected": int,
                                       "ate_m", "ate_aligned_m", "rpe_1m", "rpe_5m",
                                       "drift_h_pct", "drift_v_pct", "distance_h_m": float,
                                       "trajectory_notes": [str]}}},
     "closed_loop": {estimator: {terrain: {"fell": bool, "seconds": s, "vel_rmse": [3],
                                           "est_rmse": {component: rmse},
                                           "substituted_ticks": int, "failures": int,
                                           "trajectory": digest}}},
     "config": {...}}

In the loop, a tick whose action is non-finite or outside the action ``Box`` never reaches the
MPC (the env's own filter estimate stands in); ``substituted_ticks`` counts them and
``failures`` = fell + substituted ticks, so a broken estimator is never rescued silently.

Angles are compared wrapped to (−π, π]; components are named as in :data:`STATE_NAMES`. The
RMSE leaves out the first ``skip_seconds``; the trajectory measures
(:func:`~optistate_env.metrics.trajectory_metrics`, ``docs/metrics.md``) take the whole replay,
which starts at the true state. A measure a run is too short for is nan, and
``trajectory_notes`` says why.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from optistate_env.conventions import STATE_NAMES
from optistate_env.estimation.recording import Recording, replay
from optistate_env.estimators import EstimatorSpec, attach_truth, parse_specs
from optistate_env.metrics import (
    TRAJECTORY_COLUMNS,
    per_component,
    state_rmse,
    trajectory_metrics,
)
from optistate_env.robots.robot import Robot
from optistate_env.study.trial import run_trial

__all__ = [
    "offline_metrics",
    "plot_estimates",
    "record_runs",
    "rmse_per_component",
    "write_report",
]

log = logging.getLogger(__name__)


def rmse_per_component(estimate: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """RMSE (N, 12) → {component: value, "mean": mean over components}; angles wrapped
    (:func:`optistate_env.metrics.state_rmse`, :func:`~optistate_env.metrics.per_component`)."""
    return per_component(state_rmse(estimate, truth))


def record_runs(
    robot: Robot,
    terrains: list[str],
    seconds: float,
    seed: int,
    progress: bool = True,
) -> dict[str, Recording]:
    """One truth-fed, recorded run per terrain (paper commands, the env's ``optistate_kf``
    beside it); a fallen run is kept up to the fall and flagged in its meta (``fell``)."""
    recordings = {}
    for terrain in tqdm(terrains, desc="record", unit="run", disable=not progress):
        res = run_trial(
            "optistate_kf", terrain, seed, seconds, feedback="truth", robot=robot, record=True
        )
        if res["fell"]:
            log.warning(
                "truth-fed run on %s fell at %.1f s (kept up to the fall)", terrain, res["seconds"]
            )
        recordings[terrain] = res["recording"]
    return recordings


def offline_metrics(
    robot: Robot,
    logs: dict[str, Recording],
    estimators: str | list[str | dict | EstimatorSpec],
    skip_seconds: float = 0.5,
) -> tuple[dict, dict[str, dict[str, np.ndarray]]]:
    """Replay every recording (by terrain) through every estimator instance (registry names,
    the short form or :class:`~optistate_env.estimators.EstimatorSpec`, see
    :func:`~optistate_env.estimators.parse_specs`); returns (metrics, estimates), keyed by the
    instances' labels."""
    specs = parse_specs(estimators)
    metrics: dict = {}
    estimates: dict[str, dict[str, np.ndarray]] = {}
    for spec in specs:
        label = spec.label
        metrics[label], estimates[label] = {}, {}
        for terrain, run in logs.items():
            est = spec.make(robot)
            # an estimator that reads the truth gets the logged truth of each replayed tick
            # (replay steps it once a tick, in order)
            attach_truth(est, iter(run["true_state"]).__next__)
            x = replay(run, est)
            k0 = int(skip_seconds / run.meta.get("dt", 0.005))
            m = rmse_per_component(x[k0:], run["true_state"][k0:])
            m["rejected"] = _rejected(est)
            tm = trajectory_metrics(x, run["true_state"], run["time"])
            m |= {c: getattr(tm, c) for c in TRAJECTORY_COLUMNS}
            m["distance_h_m"] = tm.distance_h_m
            m["trajectory_notes"] = list(tm.notes)
            metrics[label][terrain] = m
            estimates[label][terrain] = x
    return metrics, estimates


def _rejected(est: object) -> int:
    """Rejected measurements of an estimator (``rejected_total`` or the sum of ``rejections``;
    0 for one that counts none)."""
    total = getattr(est, "rejected_total", None)
    if total is None:
        total = sum((getattr(est, "rejections", None) or {}).values())
    return int(total)


def _table(metrics: dict, title: str, extra: tuple[str, ...] = ()) -> list[str]:
    """A markdown table, a row per estimator and terrain: the RMSE per component, their mean,
    then the ``extra`` columns (the trajectory measures)."""
    cols = [*list(STATE_NAMES), "mean", *extra]
    lines = [f"### {title}", "", "| estimator | terrain | " + " | ".join(cols) + " |"]
    lines.append("|" + "---|" * (len(cols) + 2))
    for est, by_terrain in metrics.items():
        for terrain, m in by_terrain.items():
            vals = " | ".join(f"{m[c]:.4f}" for c in cols)
            lines.append(f"| {est} | {terrain} | {vals} |")
    return lines


def write_report(out: Path, metrics: dict, config: dict, plots: list[str] | None = None) -> None:
    """``metrics.json`` and ``report.md`` (tables of RMSE per component, units SI / rad)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics | {"config": config}, indent=1))
    lines = ["# Estimator evaluation", "", f"Config: `{json.dumps(config)}`", ""]
    lines += [
        "RMSE against ground truth per state component (rad, m, rad/s, m/s; angles wrapped),",
        "after the first 0.5 s. Offline: every estimator replays the same recorded truth-fed run.",
        "",
    ]
    if metrics.get("offline"):
        lines += [
            "Offline, also the trajectory measures of the whole replay (docs/metrics.md): ATE",
            "unaligned (the ranking one; every replay starts at the true state) and SE(3)-aligned",
            "(m), RPE over 1 m and 5 m of true path (m), final drift horizontal and vertical",
            "(% of the horizontal distance). nan: the run is too short for that measure",
            "(`trajectory_notes` in metrics.json says why).",
            "",
        ]
        lines += [
            *_table(metrics["offline"], "Offline, same logged inputs", TRAJECTORY_COLUMNS),
            "",
        ]
    if metrics.get("closed_loop"):
        cl = metrics["closed_loop"]
        lines += ["### In the loop (the estimate feeds the MPC)", ""]
        lines += [
            "| estimator | terrain | fell | substituted ticks | failures | seconds | vx | vy | wz "
            "| est. mean RMSE |"
        ]
        lines += ["|---|---|---|---|---|---|---|---|---|---|"]
        for est, by_terrain in cl.items():
            for terrain, m in by_terrain.items():
                v = m["vel_rmse"]
                lines.append(
                    f"| {est} | {terrain} | {m['fell']} | {m.get('substituted_ticks', 0)} | "
                    f"{m.get('failures', int(m['fell']))} | {m['seconds']:.1f} | {v[0]:.3f} | "
                    f"{v[1]:.3f} | {v[2]:.3f} | {m['est_rmse']['mean']:.4f} |"
                )
        lines += [""]
        lines += _table(
            {e: {t: m["est_rmse"] for t, m in d.items()} for e, d in cl.items()},
            "In the loop: estimation RMSE",
        )
        lines += [""]
    for p in plots or []:
        lines += [f"![{p}]({p})", ""]
    (out / "report.md").write_text("\n".join(lines))


def plot_estimates(
    out: Path, logs: dict[str, Recording], estimates: dict[str, dict[str, np.ndarray]], terrain: str
) -> str:
    """Estimate vs truth over time for the 12 components on one terrain; returns the file name."""
    from optistate_env.plotting import pyplot

    plt = pyplot()

    run = logs[terrain]
    t = run["time"]
    fig, axes = plt.subplots(4, 3, figsize=(13, 10), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t, run["true_state"][:, j], "k", lw=1.2, label="truth")
        for name, by_t in estimates.items():
            ax.plot(t, by_t[terrain][:, j], lw=0.8, label=name)
        ax.set_title(STATE_NAMES[j], fontsize=9)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"estimates vs truth, {terrain}")
    fig.tight_layout()
    name = f"estimates_{terrain}.png"
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return name
