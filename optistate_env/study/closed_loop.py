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

from optistate_env.estimators import EstimatorSpec, parse_specs
from optistate_env.metrics import per_component, rmse, state_error, velocity_tracking_error
from optistate_env.sim.commands import paper_command_mode
from optistate_env.sim.terrain import terrain_list

__all__ = [
    "check_learned",
    "plot_trials",
    "run_trial",
    "run_trials",
    "write_trials",
]

log = logging.getLogger(__name__)


def _gru_checkpoint(spec: EstimatorSpec, checkpoint: str | None) -> str:
    """A ``gru`` instance's checkpoint: its option, else the trials' ``checkpoint``."""
    ckpt = spec.options.get("checkpoint") or checkpoint
    if not ckpt:
        raise ValueError(
            f"estimator {spec.label!r} (gru): expected a GRU checkpoint "
            "(gru:LABEL:checkpoint=PATH, or checkpoint=PATH)"
        )
    return str(ckpt)


def _policy(spec: EstimatorSpec, checkpoint: str | None):
    """A function (obs, info) -> action (12,): ``truth`` reads ``info["true_state"]``, ``gru``
    runs its checkpoint on the observation's window, every other estimator is the env's own
    (``estimator=``) and its estimate is ``obs["kf_state"]``."""
    if spec.name == "truth":
        return lambda obs, info: np.asarray(info["true_state"], dtype=np.float32)
    if spec.name != "gru":
        return lambda obs, info: obs["kf_state"]
    checkpoint = _gru_checkpoint(spec, checkpoint)
    import torch
    from tensordict import TensorDict

    from optistate_env.data.policies import learned_policy

    module = learned_policy(checkpoint)
    keys = [k for k in module.in_keys if isinstance(k, str)]

    def act(obs, info):
        missing = [k for k in keys if k not in obs]
        if missing:
            raise ValueError(_missing_inputs(checkpoint, missing))
        td = TensorDict({k: torch.from_numpy(np.asarray(obs[k])) for k in keys}, [])
        with torch.no_grad():
            return module(td)["action"].numpy()

    return act


def check_learned(checkpoint: str, encoder: str | None) -> None:
    """Refuse, before any trial runs, a vision GRU checkpoint given without ``encoder``.

    Raises:
        ValueError: an invalid checkpoint, a vision one without an encoder (the message names
            the encoder it was trained with where the checkpoint or its dataset records it), an
            encoder path that is not a file.
    """
    from optistate_env.learning.checkpoint import load_checkpoint
    from optistate_env.learning.gru import GRUConfig

    doc = load_checkpoint(checkpoint)
    if GRUConfig.from_dict(doc["model_config"]).uses_vision and not encoder:
        raise ValueError(_missing_inputs(checkpoint, ["depth_latent"], doc))
    if encoder and not Path(encoder).is_file():
        raise ValueError(f"encoder: expected a ViT checkpoint file, got {str(encoder)!r}")


def _missing_inputs(checkpoint: str, missing: list[str], doc: dict | None = None) -> str:
    if "depth_latent" not in missing:
        return f"GRU checkpoint {checkpoint}: the observation lacks its input(s) {missing}"
    if doc is None:
        from optistate_env.learning.checkpoint import load_checkpoint

        doc = load_checkpoint(checkpoint)
    variant = doc["model_config"].get("variant")
    return (
        f"GRU checkpoint {checkpoint} is a vision variant (model.variant={variant!r}) and reads "
        f"depth latents: give the ViT encoder it was trained with, encoder=PATH "
        f"({_trained_encoder(doc)})"
    )


def _trained_encoder(doc: dict[str, Any]) -> str:
    """Where the checkpoint (or its training dataset's meta.json) records the encoder."""
    rec = doc.get("encoder")
    if rec is None:
        dataset = (doc.get("config") or {}).get("data", {}).get("dataset")
        try:
            meta = json.loads((Path(str(dataset)) / "meta.json").read_text())
            rec = (meta.get("latents") or {}).get("encoder")
        except (OSError, ValueError, TypeError, AttributeError):
            rec = None
    if isinstance(rec, dict) and rec.get("checkpoint"):
        sha = f", sha256 {str(rec['sha256'])[:12]}" if rec.get("sha256") else ""
        return f"it was trained with {rec['checkpoint']}{sha}"
    return "the checkpoint does not record which encoder it was trained with"


def run_trial(
    estimator: str | EstimatorSpec,
    terrain: str,
    seed: int,
    seconds: float = 30.0,
    checkpoint: str | None = None,
    encoder: str | None = None,
    robot: str | None = None,
) -> dict[str, Any]:
    """One trial; see the module docstring for what is measured."""
    import gymnasium as gym

    import optistate_env  # noqa: F401

    (spec,) = parse_specs([estimator])
    kwargs: dict[str, Any] = {
        "terrain": terrain,
        "robot": robot,
        "episode_seconds": seconds,
        "command": paper_command_mode(terrain),
        "feedback": "action",
        # truth and gru act from the observation of the env's optistate_kf; every other
        # estimator is the env's own and its estimate is the action
        "estimator": "optistate_kf"
        if spec.name in ("truth", "gru")
        else (spec if spec.options else spec.name),
    }
    if spec.name == "gru" and encoder:
        kwargs["encoder"] = encoder
    policy = _policy(spec, checkpoint)
    env = gym.make("OptiState/ClosedLoop-v0", **kwargs)
    core = env.unwrapped
    obs, info = env.reset(seed=seed)
    est_err, vel_err = [], []
    start = core.command_config.start_delay
    fell = False
    while True:
        a = policy(obs, info)
        est_err.append(state_error(a, info["true_state"]))
        obs, _, term, trunc, info = env.step(a)
        x = info["true_state"]
        if info["time"] >= start:
            vel_err.append(velocity_tracking_error(x, core.controller.commanded_velocity))
        if term or trunc:
            fell = bool(info["fell"])
            break
    env.close()
    est = rmse(est_err)
    vel = rmse(vel_err) if vel_err else np.full(3, np.nan)
    return {
        "estimator": spec.label,
        "terrain": terrain,
        "seed": seed,
        "fell": fell,
        "seconds": float(info["time"]),
        "vel_rmse": vel.tolist(),
        "est_rmse": per_component(est),
        # ticks whose action the env replaced by its filter's estimate: each one a failure
        "substituted_ticks": int(info["action_fallbacks"]),
        "mpc_fallbacks": int(info["mpc_fallbacks"]),
    }


def run_trials(
    estimators: str | list[str | dict | EstimatorSpec],
    terrains: list[str],
    seeds: list[int],
    seconds: float = 30.0,
    checkpoint: str | None = None,
    encoder: str | None = None,
    robot: str | None = None,
    progress: bool = True,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Every estimator instance × terrain × seed; returns (aggregated metrics, per-trial rows),
    keyed by the instances' labels. ``estimators``: see
    :func:`~optistate_env.estimators.parse_specs`; a ``gru`` instance without its own
    ``checkpoint`` option uses ``checkpoint``. Every GRU checkpoint (and its need of an
    ``encoder``) is checked before any trial runs."""
    from tqdm import tqdm

    specs = parse_specs(estimators)
    for spec in specs:
        if spec.name == "gru":
            check_learned(_gru_checkpoint(spec, checkpoint), encoder)
    terrains = terrain_list(terrains)
    jobs = [(e, t, s) for e in specs for t in terrains for s in seeds]
    rows = [
        run_trial(e, t, s, seconds, checkpoint, encoder, robot)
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
