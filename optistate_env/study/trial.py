"""One trial on the one loop: an estimator instance, a terrain, a seed, the env's ``step``.

Every command that walks the robot runs :func:`run_trial`: ``optistate walk``, ``evaluate``
(its recorded runs and its in-the-loop trials), ``closed-loop``, ``fit-noise`` and the benches.
It builds ``OptiState/ClosedLoop-v0``, resets it with ``reset(seed=seed)`` and steps it until
the episode ends, so the sense → estimate → act → physics sequence is the env core's and "seed
0" is the same trial in every command (tested bit for bit against a hand-written ``env.step``
loop).

**Feedback** (what the MPC acts on), the env's ``feedback``:

- ``"action"``: the action, the Gymnasium way (float32, inside the action ``Box``): ``truth``
  acts with the true state, ``gru`` with its checkpoint's estimate on the observation of an env
  whose own filter is the checkpoint's base (``model.base``: the filter its training windows'
  x̂ came from, so the windows are that filter's; it also stands in for a substituted tick),
  every other estimator is the env's own (``estimator=``) and acts with ``obs["kf_state"]``;
- ``"kf"``: the env's own estimator feeds the MPC in float64 (``truth`` through the registry's
  truth attachment, ``gru`` as its per-tick estimator: variants without vision only);
- ``"truth"``: the true state feeds the MPC; the estimator runs beside it (a truth-fed run).

**Measured**: whether and when it fell (``fall``: time, position and cause, from
:class:`~optistate_env.study.falls.FallWatch`), whether it left the simulated ground
(``left_terrain``, never a fall), the times of the trunk pushes begun (``pushes``, with
``env_options={"disturbances": ...}``), the velocity-tracking RMSE (true body-frame vx, vy and
yaw rate against the controller's ramped command, after the first command starts), the
estimation RMSE of the estimate the trial acts with (angles wrapped, every tick before the end),
the ticks whose action the env replaced (``substituted_ticks``, failures of the estimator), MPC
fallbacks and solves, the largest tilt, the distance walked, the wall time and a digest of the
true trajectory (``trajectory``: 16 hex digits of the SHA-256 of the true states, float64). With
``record=True`` the result also holds the trial's
:class:`~optistate_env.estimation.recording.Recording` (every tick's ``info["inputs"]``, the
truth and the command), the format a dataset stores.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

import optistate_env.envs  # noqa: F401  (registers the env ids)
from optistate_env.data.policies import learned_policy
from optistate_env.envs.base import FEEDBACKS
from optistate_env.estimation.recording import Recording
from optistate_env.estimators import EstimatorSpec, parse_specs
from optistate_env.learning.checkpoint import load_checkpoint
from optistate_env.learning.gru import GRUConfig
from optistate_env.metrics import per_component, rmse, state_error, velocity_tracking_error
from optistate_env.sim.commands import paper_command_mode
from optistate_env.study.falls import FallWatch

__all__ = ["check_learned", "gru_checkpoint", "run_trial", "trajectory_digest"]

Policy = Callable[[dict[str, np.ndarray], dict[str, Any]], np.ndarray]


def trajectory_digest(true_states: np.ndarray) -> str:
    """16 hex digits of the SHA-256 of the true states (N, 12) as float64: equal digests, the
    same trajectory bit for bit."""
    a = np.ascontiguousarray(np.asarray(true_states, dtype=np.float64))
    return hashlib.sha256(a.tobytes()).hexdigest()[:16]


def gru_checkpoint(spec: EstimatorSpec, checkpoint: str | None) -> str:
    """A ``gru`` instance's checkpoint: its option, else the trials' ``checkpoint``."""
    ckpt = spec.options.get("checkpoint") or checkpoint
    if not ckpt:
        raise ValueError(
            f"estimator {spec.label!r} (gru): expected a GRU checkpoint "
            "(gru:LABEL:checkpoint=PATH, or checkpoint=PATH)"
        )
    return str(ckpt)


def _gru_policy(checkpoint: str, base: str) -> Policy:
    """The GRU checkpoint acting on the observation's window (and depth latents) of an env whose
    estimator is ``base``."""
    module = learned_policy(checkpoint, base)
    keys = [k for k in module.in_keys if isinstance(k, str)]

    def act(obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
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
    doc = load_checkpoint(checkpoint)
    if GRUConfig.from_dict(doc["model_config"]).uses_vision and not encoder:
        raise ValueError(_missing_inputs(checkpoint, ["depth_latent"], doc))
    if encoder and not Path(encoder).is_file():
        raise ValueError(f"encoder: expected a ViT checkpoint file, got {str(encoder)!r}")


def _missing_inputs(checkpoint: str, missing: list[str], doc: dict | None = None) -> str:
    if "depth_latent" not in missing:
        return f"GRU checkpoint {checkpoint}: the observation lacks its input(s) {missing}"
    if doc is None:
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


def _setup(spec: EstimatorSpec, feedback: str, checkpoint: str | None) -> tuple[Any, Policy]:
    """(the env's ``estimator=``, the policy that gives each tick's action)."""
    if feedback != "action":
        est: Any = spec
        if spec.name == "gru":
            est = EstimatorSpec(
                "gru", spec.label, {**spec.options, "checkpoint": gru_checkpoint(spec, checkpoint)}
            )
        return est, lambda obs, info: info["kf_state"]
    if spec.name == "truth":
        return "optistate_kf", lambda obs, info: np.asarray(info["true_state"], dtype=np.float32)
    if spec.name == "gru":
        # acts from the observation of an env whose own filter is the checkpoint's base (the
        # estimator whose x̂ its training windows held): its windows are that filter's
        ckpt = gru_checkpoint(spec, checkpoint)
        base = GRUConfig.from_dict(load_checkpoint(ckpt)["model_config"]).base
        return base, _gru_policy(ckpt, base)
    return (spec if spec.options else spec.name), lambda obs, info: obs["kf_state"]


def run_trial(
    estimator: str | EstimatorSpec = "optistate_kf",
    terrain: str = "flat",
    seed: int = 0,
    seconds: float = 30.0,
    *,
    command: Any = "paper",
    feedback: str = "action",
    checkpoint: str | None = None,
    encoder: str | None = None,
    robot: Any = None,
    record: bool = False,
    env_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One trial (see the module docstring); returns its row (JSON-ready), with the
    ``recording`` under that key when ``record``.

    ``command``: ``"paper"`` (straight runs on slippery and incline, random elsewhere),
    ``"random"``, ``"straight"`` or a fixed ``(vx, vy, yaw_rate)``; ``robot``: None (built-in),
    an MJCF path or a :class:`~optistate_env.robots.robot.Robot`; ``env_options``: more keyword
    arguments of ``gym.make`` (``disturbances=``, ``faults=``, ...), beside the ones the trial
    sets itself.

    Raises:
        ValueError: an unknown estimator (listing the registry), feedback or terrain; a ``gru``
            instance without a checkpoint; an ``env_options`` key the trial sets itself.
    """
    (spec,) = parse_specs([estimator])
    if feedback not in FEEDBACKS:
        raise ValueError(f"feedback: expected one of {list(FEEDBACKS)}, got {feedback!r}")
    env_estimator, policy = _setup(spec, feedback, checkpoint)
    if isinstance(command, str) and command == "paper":
        command = paper_command_mode(terrain)
    kwargs: dict[str, Any] = {
        "terrain": terrain,
        "robot": robot,
        "episode_seconds": float(seconds),
        "command": command,
        "feedback": feedback,
        "estimator": env_estimator,
    }
    if spec.name in ("gru", "gru_gated") and encoder:  # a vision model's latents
        kwargs["encoder"] = encoder
    clash = sorted(set(env_options or {}) & {*kwargs, "encoder"})
    if clash:
        raise ValueError(
            f"env_options: {clash} are set by run_trial's own arguments; expected other env "
            "keywords (disturbances, faults, ...)"
        )
    kwargs.update(env_options or {})
    env = gym.make("OptiState/ClosedLoop-v0", **kwargs)
    core = env.unwrapped
    ctl = core.controller
    start_delay = core.command_config.start_delay
    t0 = time.perf_counter()
    obs, info = env.reset(seed=int(seed))
    watch = FallWatch(core)
    xy0 = info["true_state"][3:5].copy()
    truths, inputs = [info["true_state"]], [info["inputs"]]
    times, commands = [info["time"]], [info["command"]]
    est_err, vel_err = [], []
    tilt, solves = 0.0, 0
    while True:
        a = policy(obs, info)
        est_err.append(state_error(a, info["true_state"]))
        before = ctl.last_solve
        obs, _, term, trunc, info = env.step(a)
        solves += ctl.last_solve is not before
        watch.record()
        x = info["true_state"]
        truths.append(x)
        if record:
            inputs.append(info["inputs"])
            times.append(info["time"])
            commands.append(info["command"])
        if info["time"] >= start_delay:
            vel_err.append(velocity_tracking_error(x, ctl.commanded_velocity))
        if term or trunc:
            break
        tilt = max(tilt, float(np.max(np.abs(x[:2]))))
    wall = time.perf_counter() - t0
    env.close()
    truth = np.asarray(truths)
    vel = rmse(vel_err) if vel_err else np.full(3, np.nan)
    row: dict[str, Any] = {
        "estimator": spec.label,
        "terrain": terrain,
        "seed": int(seed),
        "feedback": feedback,
        "fell": bool(info["fell"]),
        "left_terrain": bool(info["left_terrain"]),
        "seconds": float(info["time"]),
        "vel_rmse": vel.tolist(),
        "vel_ticks": len(vel_err),
        "est_rmse": per_component(rmse(est_err)),
        # ticks whose action the env replaced by its filter's estimate: each one a failure
        "substituted_ticks": int(info["action_fallbacks"]),
        "mpc_fallbacks": int(info["mpc_fallbacks"]),
        "mpc_solves": solves,
        "rejected": int(info["rejected_measurements"]),
        "max_tilt": tilt,
        "distance": float(np.linalg.norm(truth[-1, 3:5] - xy0)),
        "wall_seconds": wall,
        "trajectory": trajectory_digest(truth),
    }
    if hasattr(core.kf, "gated_fraction"):  # gru_gated: the share of ticks it gave its base
        row["gated_fraction"] = float(core.kf.gated_fraction)
    run = core.disturbance_run
    row["pushes"] = [float(p.time) for p in run.pushes] if run is not None else []
    if row["fell"]:
        row["fall"] = {"time": float(info["time"]),
                       "position": [float(v) for v in truth[-1, 3:6]],
                       **watch.cause(truth[-1])}  # fmt: skip
    if record:
        row["recording"] = Recording.from_rows(
            np.asarray(times, dtype=np.float64),
            np.asarray(inputs),
            truth,
            np.asarray(commands, dtype=np.float64),
            {
                "robot": core.robot.name,
                "terrain": terrain,
                "seed": int(seed),
                "dt": core.dt,
                "feedback": feedback,
                "estimator": spec.label,
                "fell": row["fell"],
            },
        )
    return row
