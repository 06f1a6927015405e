"""Closed-loop trials: each estimator feeds the MPC (``OptiState/ClosedLoop-v0``), per terrain and
seed; falls, velocity-tracking RMSE and estimation RMSE.

Estimators: instances of the registry (:mod:`optistate_env.estimators`, labelled; the tables
and keys show the labels): ``truth`` (a reference, it reads the truth), ``optistate_kf`` (the
paper's filter), ``linear_kf`` (the Cheetah-style baseline), ``gru`` (a GRU checkpoint, over
any base filter: the env runs that filter, whose windows the model reads; with a vision variant
the env also runs the ViT ``encoder``) and any plugin (the env's own estimator,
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

**Running a sweep** (:func:`run_trials`): the trials fan out through
:func:`optistate_env.data.fanout.fan_out` (``engine="local"``: here, or in ``workers``
processes; ``engine="ray"``: Ray tasks, a trial whose worker was lost runs again). With a
``cache`` folder (``optistate closed-loop``: ``out/cache``) every finished trial's row is kept
there under :func:`trial_key`, so an interrupted sweep resumes with the trials it had not
finished; the metrics are those of the same trials run in one go.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.data.fanout import check_engine, fan_out
from optistate_env.estimators import EstimatorSpec, parse_specs
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.leaderboard import code_version, digest
from optistate_env.study.trial import check_learned, gru_checkpoint, run_trial

__all__ = ["check_learned", "plot_trials", "run_trial", "run_trials", "trial_key", "write_trials"]

log = logging.getLogger(__name__)

TRIALS_SCHEMA = 1  # the layout of a cached trial row


@dataclass(frozen=True)
class _Trial:
    """One trial of a sweep, as a fanned-out item (it pickles)."""

    spec: EstimatorSpec
    terrain: str
    seed: int
    seconds: float
    feedback: str
    checkpoint: str | None
    encoder: str | None
    robot: str | None

    def run(self) -> dict[str, Any]:
        return run_trial(self.spec, self.terrain, self.seed, self.seconds,
                         feedback=self.feedback, checkpoint=self.checkpoint,
                         encoder=self.encoder, robot=self.robot)  # fmt: skip


def _file_id(path: str | None) -> str | None:
    """A file's content digest (a checkpoint retrained in place is another key), else the
    path as given (None, a built-in name, a folder)."""
    if path is None:
        return None
    p = Path(str(path))
    if not p.is_file():
        return str(path)
    return "sha256:" + hashlib.sha256(p.read_bytes()).hexdigest()[:16]


def trial_key(trial: _Trial, code: str) -> str:
    """A trial's cache key: the estimator's name and options (not its label), terrain, seed,
    seconds, feedback, robot, the GRU and ViT checkpoints it reads (by content), and the code
    version (:func:`~optistate_env.study.leaderboard.code_version`)."""
    learned = trial.spec.name == "gru"
    return digest(
        {
            "schema": TRIALS_SCHEMA,
            "name": trial.spec.name,
            "options": trial.spec.options,
            "terrain": trial.terrain,
            "seed": int(trial.seed),
            "seconds": float(trial.seconds),
            "feedback": trial.feedback,
            "robot": _file_id(trial.robot),
            "checkpoint": _file_id(gru_checkpoint(trial.spec, trial.checkpoint))
            if learned
            else None,
            "encoder": _file_id(trial.encoder) if learned else None,
            "code": code,
        }
    )


def _cached(path: Path, label: str) -> dict[str, Any] | None:
    try:
        row = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return {**row, "estimator": label}  # the label is not part of the key


def _save(path: Path, row: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(row))
    os.replace(tmp, path)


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
    *,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    cache: str | Path | None = None,
    fresh: bool = False,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Every estimator instance × terrain × seed; returns (aggregated metrics, per-trial rows),
    keyed by the instances' labels. ``estimators``: see
    :func:`~optistate_env.estimators.parse_specs`; a ``gru`` instance without its own
    ``checkpoint`` option uses ``checkpoint``. Every GRU checkpoint (and its need of an
    ``encoder``) is checked before any trial runs. Each trial is
    :func:`~optistate_env.study.trial.run_trial` (``feedback``: its feedback).

    The trials fan out (:func:`~optistate_env.data.fanout.fan_out`): ``engine="local"`` with
    ``workers`` 1 runs them one after another here, more workers in that many processes;
    ``engine="ray"`` as Ray tasks, ``workers`` at once, on the cluster at ``address`` (the
    checkpoints at paths every node can read). With ``cache`` (a folder), each finished
    trial's row is written there (one JSON file a trial, :func:`trial_key`) as it arrives,
    and a trial found there is not run again (unless ``fresh``): an interrupted sweep resumes
    with the trials it had not finished. The rows are in the order estimator × terrain × seed
    whichever engine ran them.

    Raises:
        ValueError: an unknown estimator or terrain, a bad GRU checkpoint or engine; with
            ``engine="ray"``, an unreachable ``address`` or a node with other package
            versions (before any trial runs).
        Exception: a trial's own error (the trials finished before it are in the cache).
    """
    check_engine(engine)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer ≥ 1, got {workers!r}")
    specs = parse_specs(estimators)
    for spec in specs:
        if spec.name == "gru":
            check_learned(gru_checkpoint(spec, checkpoint), encoder)
    terrains = terrain_list(terrains)
    if engine == "ray":  # every node reads the files at the same path
        checkpoint, encoder, robot = (str(Path(p).absolute()) if p and Path(p).exists() else p
                                      for p in (checkpoint, encoder, robot))  # fmt: skip
    trials = [_Trial(e, t, int(s), float(seconds), feedback, checkpoint, encoder, robot)
              for e in specs for t in terrains for s in seeds]  # fmt: skip
    rows: list[dict[str, Any] | None] = [None] * len(trials)
    paths: list[Path | None] = [None] * len(trials)
    if cache is not None:
        code = code_version()
        for i, trial in enumerate(trials):
            paths[i] = Path(str(cache)) / f"{trial_key(trial, code)}.json"
            hit = None if fresh else _cached(paths[i], trial.spec.label)
            rows[i] = hit
    todo = [(i, trials[i]) for i in range(len(trials)) if rows[i] is None]
    if cache is not None:
        log.info("closed loop: %d trials cached in %s, %d to run", len(trials) - len(todo),
                 cache, len(todo))  # fmt: skip
    if todo:
        results = fan_out(_run_item, todo, engine=engine, workers=workers, address=address,
                          desc="closed loop", unit="trial", progress=progress)  # fmt: skip
        with closing(results):
            for (i, trial), row in results:
                if isinstance(row, BaseException):
                    row.add_note(
                        f"closed-loop trial: {trial.spec.label} on {trial.terrain}, seed "
                        f"{trial.seed}" + (f" (the finished trials are cached in {cache})"
                                           if cache is not None else "")
                    )  # fmt: skip
                    raise row
                rows[i] = row
                if paths[i] is not None:
                    _save(paths[i], row)
    return _aggregate(specs, terrains, rows), rows


def _run_item(item: tuple[int, _Trial]) -> dict[str, Any]:
    return item[1].run()


def _aggregate(
    specs: list[EstimatorSpec], terrains: list[str], rows: list[dict[str, Any]]
) -> dict[str, Any]:
    """The metrics of ``closed_loop.json`` (module docstring) from the trials' rows."""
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
    return metrics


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
