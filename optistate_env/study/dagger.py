"""Closed-loop data aggregation (DAgger) for the learned estimator: ``optistate dagger``.

Round ``k`` (0, 1, ...) of ``rounds``:

1. **collect** ``trajectories`` × ``seconds`` per terrain in ``OptiState/ClosedLoop-v0`` into the
   aggregated dataset ``{out}/dataset`` (a new shard; seeds ``seed + k·trajectories`` onwards,
   so no round repeats another's), the MPC fed each tick with ``est + β_k·(truth − est)``
   (:class:`~optistate_env.data.collect.MixedWithTruth`, angle differences wrapped), ``est``
   the current estimator: the base filter's estimate in round 0 (``base``: the GRU's base
   filter, the recipe's ``model.base`` by default; the rounds' envs run it, so the GRU that
   feeds the MPC reads windows of its own base; the truth alone where β_0 = 1, the
   default), the GRU of round ``k − 1`` after. Every tick is labelled with the
   truth (``true_state``); the stored ``action`` is what the MPC got.
2. **train** the GRU (``trainers.train_gru``, the recipe file ``recipe`` with ``steps``, no
   vision) **from scratch** on the whole aggregate, validated on its own split (one trajectory
   per terrain of the aggregate), or on the dataset ``validation`` (then the whole aggregate
   trains); the round's model is the checkpoint of the lowest validation loss (``best.pt``).
3. **evaluate** it on the held-out dataset ``{out}/heldout``, collected once before round 0
   (``heldout_*`` settings: other seeds, start poses, commands and length than the rounds', the
   MPC fed by the OptiState KF): RMSE per component (``evaluate_heldout``, split ``all``), and
   per trajectory ATE and RPE over 1 m (its ``trajectory`` table, averaged), beside the
   OptiState KF, the linear KF and the base filter on the same ticks.
4. write ``{out}/round_{k}/metrics.json`` (beside its ``best.pt``, ``last.pt``, ``train/`` and
   ``heldout/``), then ``{out}/rounds.json`` (atomically): the round is complete.

β schedule: ``betas`` (one per round) or ``β_k = beta**k`` (1 in round 0, as DAgger's first
iteration, which is the expert's). **Weight sync**: each round builds a fresh collector (per
terrain, as ``optistate collect`` does) from the new checkpoint, so the workers get the new
weights when they start; the checkpoint's digest is in the trajectories' settings key.

**Falls** end a trajectory at the fall (``fell`` on its last tick, as every collection does);
the round goes on with the next seed. ``rounds.json`` counts them per round, with the time.

**Failures.** A round that raises leaves the complete rounds, their files and the data already
written; ``resume=true`` (same settings; ``rounds`` may grow) continues after the last complete
round: trajectories of the failed round already in the dataset are kept, not collected again
(``optistate collect resume=true``), and its training starts again from scratch.

**Engines** (``engine=local|ray``, ``address``): where the collections run. ``ray``: the
held-out collection and every round's run as ``optistate collect engine=ray`` (one Ray task
per trajectory, ``workers`` at once; the same trajectories) on one Ray session for the whole
run (the cluster at ``address``, else ``RAY_ADDRESS``, else a local Ray with ``workers``
CPUs); the training and the evaluation run in this process. The engine and the address are not
among the settings ``rounds.json`` records, so a run resumes with either engine.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from optistate_env import estimators
from optistate_env.data.collect import collect, collect_settings
from optistate_env.data.dataset import open_dataset, settings_key
from optistate_env.data.fanout import check_engine, ray_session
from optistate_env.data.rebase import check_base
from optistate_env.envs.base import ENV_KWARGS
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.heldout import evaluate_heldout
from trainers.train_gru import check_config, make_config, train

__all__ = ["DAGGER_DEFAULTS", "DAGGER_TYPES", "beta_schedule", "dagger"]

log = logging.getLogger(__name__)

DAGGER_DEFAULTS: dict[str, Any] = {
    "out": "runs/dagger",
    "rounds": 3,
    "beta": 0.5,  # β_k = beta**k (round 0: 1, the truth alone)
    "betas": None,  # or one β per round, in [0, 1]
    "terrains": "all",
    "trajectories": 2,  # per terrain and round (the aggregate needs 2 per terrain to validate)
    "seconds": 8.0,
    "command": "paper",
    "start_pose": "origin",
    "seed": 0,  # round k: seed + k·trajectories (collection's trajectory_seed)
    "workers": 1,  # local: collector workers per terrain; ray: trajectories at once
    "engine": "local",  # local | ray (the collections; docs/scale.md)
    "address": None,  # engine=ray: the cluster (None: RAY_ADDRESS; neither: a local Ray)
    "recipe": "configs/train_gru_tuned.yaml",  # train-gru settings (no vision)
    # the GRU's base filter, which the rounds' envs run (estimator=); None: the recipe's
    "base": None,
    # a dataset whose trajectories validate every round's GRU (train-gru's data.validation);
    # None: a split of the round's aggregate (one trajectory per terrain)
    "validation": None,
    "steps": 1500,
    "eval_every": 500,
    "train_seed": 0,
    "heldout_trajectories": 1,  # per terrain
    "heldout_seconds": 16.0,
    "heldout_seed": 500,
    "heldout_start_pose": "random",
    "heldout_command": "random",
    "resume": False,
    "progress": True,
    "_on_stage": None,  # a callable(round, stage) before each stage (tests: fault injection)
}
DAGGER_TYPES: dict[str, Any] = {
    "betas": list[float] | None,
    "terrains": str | list[str],
    "command": str | list[float],
    "start_pose": str | list[float],
    "heldout_start_pose": str | list[float],
    "heldout_command": str | list[float],
    "address": str | None,
    "base": str | None,
    "validation": str | None,
    "_on_stage": Any,
}
# settings that do not change what a run computes (a resume may change them)
_RUN_ONLY = ("out", "resume", "progress", "workers", "engine", "address", "rounds", "beta",
             "betas")  # fmt: skip


def beta_schedule(rounds: int, beta: float = 0.5, betas: list[float] | None = None) -> list[float]:
    """β of each round: ``betas`` as given (one per round), else ``beta**k`` for round ``k``.

    Raises:
        ValueError: ``rounds`` below 1, a β outside [0, 1], ``betas`` of another length.
    """
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ValueError(f"rounds: expected an integer ≥ 1, got {rounds!r}")
    if betas is None:
        _check_beta("beta", beta)
        return [float(beta) ** k for k in range(rounds)]
    if len(betas) != rounds:
        raise ValueError(f"betas: expected {rounds} values (one per round), got {len(betas)}")
    for k, b in enumerate(betas):
        _check_beta(f"betas[{k}]", b)
    return [float(b) for b in betas]


def _check_beta(key: str, value: Any) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not 0.0 <= float(value) <= 1.0:
        raise ValueError(
            f"{key}: expected a number in [0, 1] (the truth's share of what feeds the MPC), "
            f"got {value!r}"
        )


def _train_config(cfg: dict[str, Any], dataset: Path, round_dir: Path) -> dict[str, Any]:
    """The train-gru settings of a round (refused before any work where they cannot run)."""
    steps = int(cfg["steps"])
    tcfg = make_config(
        {
            "config": str(cfg["recipe"]),
            "seed": int(cfg["train_seed"]),
            "data.dataset": str(dataset),
            "model.variant": "no_vision",
            **({"model.base": cfg["base"]} if cfg["base"] is not None else {}),
            **({"data.validation": str(cfg["validation"])} if cfg["validation"] else {}),
            "optim.steps": steps,
            "checkpoint.eval_every": max(1, min(int(cfg["eval_every"]), steps)),
            "checkpoint.dir": str(round_dir),
            "checkpoint.resume": None,
            "logger.out": str(round_dir / "train"),
            "logger.progress": bool(cfg["progress"]),
        }
    )
    check_config(tcfg)
    check_base(tcfg["model"]["base"])
    return tcfg


def _base(cfg: dict[str, Any]) -> str:
    """The recipe's base filter: the rounds' collection envs run it (``estimator=``), so the GRU
    feeding the MPC reads windows of its own base."""
    return estimators.canonical(str(_train_config(cfg, Path("."), Path("."))["model"]["base"]))


def _check(cfg: dict[str, Any]) -> list[float]:
    unknown = sorted(set(cfg) - set(DAGGER_DEFAULTS))
    if unknown:
        raise ValueError(
            f"dagger: unknown setting(s) {unknown}: expected {sorted(DAGGER_DEFAULTS)}"
        )
    betas = beta_schedule(cfg["rounds"], cfg["beta"], cfg["betas"])
    terrain_list(cfg["terrains"])
    check_engine(cfg["engine"])
    for key, least in (("trajectories", 2), ("heldout_trajectories", 1), ("workers", 1),
                       ("steps", 1), ("eval_every", 1)):  # fmt: skip
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            why = " (train-gru validates on one trajectory per terrain)" if least == 2 else ""
            raise ValueError(f"{key}: expected an integer ≥ {least}{why}, got {v!r}")
    for key in ("seconds", "heldout_seconds"):
        if not float(cfg[key]) > 0.0:
            raise ValueError(f"{key}: expected a positive number of seconds, got {cfg[key]!r}")
    seed, held = int(cfg["seed"]), int(cfg["heldout_seed"])
    if seed < 0 or held < 0:
        raise ValueError(f"seed, heldout_seed: expected integers ≥ 0, got {seed} and {held}")
    train_seeds = range(seed, seed + len(betas) * int(cfg["trajectories"]))
    held_seeds = range(held, held + int(cfg["heldout_trajectories"]))
    if set(train_seeds) & set(held_seeds):
        raise ValueError(
            f"heldout_seed: the rounds' seeds {train_seeds.start}..{train_seeds.stop - 1} and the "
            f"held-out seeds {held_seeds.start}..{held_seeds.stop - 1} overlap: held-out data "
            f"must be new, choose heldout_seed ≥ {train_seeds.stop}"
        )
    return betas


def _write_json_atomic(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def _recorded(cfg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cfg.items() if not k.startswith("_") and k not in _RUN_ONLY}


def _start(cfg: dict[str, Any], out: Path, betas: list[float]) -> dict[str, Any]:
    """The run's ``rounds.json`` document: a new one, or the one to resume (checked)."""
    path = out / "rounds.json"
    if not cfg["resume"]:
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise ValueError(
                f"dagger: {out} is not empty: pass resume=true to continue the run there, or "
                "choose a new or empty folder"
            )
        out.mkdir(parents=True, exist_ok=True)
        doc = {"settings": _recorded(cfg), "betas": betas, "rounds": []}
        _write_json_atomic(path, doc)
        return doc
    if not path.is_file():
        raise ValueError(f"dagger resume=true: {out} holds no rounds.json: nothing to resume")
    doc = json.loads(path.read_text())
    old, new = doc["settings"], _recorded(cfg)
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if diff:
        parts = ", ".join(f"{k}: {old.get(k)!r} there, {new.get(k)!r} here" for k in diff)
        raise ValueError(f"dagger resume=true: the settings differ from the run in {out} ({parts})")
    done = [r["beta"] for r in doc["rounds"]]
    if len(betas) < len(done) or betas[: len(done)] != done:
        raise ValueError(
            f"dagger resume=true: the complete rounds of {out} ran with β {done}; this schedule "
            f"gives {betas[: len(done)]} for them (rounds={len(betas)})"
        )
    doc["betas"] = betas
    return doc


def _collect_config(
    cfg: dict[str, Any], k: int, beta: float, previous: Path | None, base: str
) -> dict:
    c = {
        "out": str(Path(cfg["out"]) / "dataset"),
        "env": "OptiState/ClosedLoop-v0",
        "terrains": cfg["terrains"],
        "trajectories": int(cfg["trajectories"]),
        "seconds": float(cfg["seconds"]),
        "command": cfg["command"],
        "start_pose": cfg["start_pose"],
        "depth": False,
        "baseline": True,
        "seed": int(cfg["seed"]) + k * int(cfg["trajectories"]),
        "workers": int(cfg["workers"]),
        "engine": cfg["engine"],
        "address": cfg["address"],
        "progress": bool(cfg["progress"]),
    }
    if base != ENV_KWARGS["estimator"]:  # only then: the settings keys of earlier runs stay
        c["estimator"] = base
    if previous is None:  # round 0: the base filter's estimate, or the truth alone
        c |= {"policy": "truth"} if beta == 1.0 else {"policy": base, "beta": beta}
    else:
        c |= {"policy": "gru", "checkpoint": str(previous), "beta": beta}
    return c


def _collect_into(ccfg: dict[str, Any]) -> dict[str, Any]:
    """Collect the round's target into the aggregate: a new shard, or, where some of the target
    is there already (a failed round resumed), only what is missing."""
    out = Path(ccfg["out"])
    if (out / "meta.json").exists():
        key, policy = settings_key(collect_settings(ccfg)), ccfg["policy"]
        records = open_dataset(out).trajectory_records().values()
        have = any(
            r["settings_key"] == key and estimators.canonical(r["policy"]) == policy
            for r in records
        )
        ccfg = {**ccfg, "append": True, "resume": have}
    return collect(ccfg)


def _round_trajectories(ccfg: dict[str, Any]) -> tuple[list[int], list[str]]:
    """The ids of the round's trajectories in the aggregate, and the shards holding them."""
    ds = open_dataset(ccfg["out"])
    key, policy = settings_key(collect_settings(ccfg)), ccfg["policy"]
    ids = [
        tid
        for tid, r in ds.trajectory_records().items()
        if r["settings_key"] == key and estimators.canonical(r["policy"]) == policy
    ]
    shards, first = [], 0
    for s in ds.meta["shards"]:
        if any(first <= t < first + s["n_traj"] for t in ids):
            shards.append(s["name"])
        first += s["n_traj"]
    return ids, shards


def _falls(dataset: str | Path, ids: list[int]) -> list[dict[str, Any]]:
    """Every trajectory of ``ids`` that ended in a fall: id, terrain, seed, time of the fall."""
    ds = open_dataset(dataset)
    ticks = ds.ticks.to_tensordict()
    records = ds.trajectory_records()
    out = []
    for tid in ids:
        rows = torch.nonzero(ticks["traj_id"] == tid).reshape(-1)
        last = int(rows[-1])
        if bool(ticks["fell"][last]):
            r = records[tid]
            out.append({"traj_id": tid, "terrain": r["terrain"], "seed": r["seed"],
                        "time_s": float(ticks["time"][last])})  # fmt: skip
    return out


def _evaluate(heldout: Path, checkpoint: Path, round_dir: Path, base: str) -> dict[str, Any]:
    """The round's model on the held-out set, beside the filters there and its base filter."""
    extra = None if base in ("optistate_kf", "linear_kf") else [base]
    m = evaluate_heldout(heldout, {"gru": str(checkpoint)}, round_dir / "heldout", split="all",
                         estimators=extra)  # fmt: skip
    rmse = {label: by["all"] for label, by in m["rmse"].items()}
    vel = ("v_x", "v_y", "v_z")
    return {
        "rmse_mean": {label: r["mean"] for label, r in rmse.items()},
        "velocity_rmse": {label: float(np.mean([r[c] for c in vel])) for label, r in rmse.items()},
        "rmse": rmse,
        "trajectory": {label: by["all"] for label, by in m["trajectory"].items()},
        "mu": m["mu"].get("gru"),
    }


def _stage(cfg: dict[str, Any], k: int, stage: str) -> None:
    hook: Callable[[int, str], None] | None = cfg["_on_stage"]
    if hook is not None:
        hook(k, stage)


def dagger(cfg: dict[str, Any]) -> dict[str, Any]:
    """Run (or, with ``resume=true``, continue) the DAgger rounds of ``cfg`` (keys of
    :data:`DAGGER_DEFAULTS`); returns the ``rounds.json`` document.

    Raises:
        ValueError: bad settings (before any work), a folder that is not this run's.
    """
    cfg = {**DAGGER_DEFAULTS, **cfg}
    betas = _check(cfg)
    out = Path(cfg["out"])
    _train_config(cfg, out / "dataset", out / "round_0")  # refuses a recipe that cannot run
    if cfg["engine"] == "ray":  # one session for every collection, joined before any write
        with ray_session(cfg["address"], int(cfg["workers"])) as session:
            # out: the path every node writes at (a Ray worker's working folder is its own)
            ray_cfg = {**cfg, "address": session.gcs_address, "out": str(out.absolute())}
            return _rounds(ray_cfg, betas)
    return _rounds(cfg, betas)


def _rounds(cfg: dict[str, Any], betas: list[float]) -> dict[str, Any]:
    """The held-out collection (once), then the rounds not complete yet."""
    out = Path(cfg["out"])
    dataset, heldout = out / "dataset", out / "heldout"
    doc = _start(cfg, out, betas)
    base = _base(cfg)
    held = {
        "out": str(heldout),
        "env": "OptiState/Estimation-v0",
        "terrains": cfg["terrains"],
        "trajectories": int(cfg["heldout_trajectories"]),
        "seconds": float(cfg["heldout_seconds"]),
        "command": cfg["heldout_command"],
        "start_pose": cfg["heldout_start_pose"],
        "seed": int(cfg["heldout_seed"]),
        "depth": False,
        "baseline": True,
        "workers": int(cfg["workers"]),
        "engine": cfg["engine"],
        "address": cfg["address"],
        "progress": bool(cfg["progress"]),
        "resume": (heldout / "meta.json").exists(),
    }
    _stage(cfg, -1, "heldout")
    collect(held)
    for k in range(len(doc["rounds"]), len(betas)):
        t0 = time.perf_counter()
        beta = betas[k]
        round_dir = out / f"round_{k}"
        previous = out / doc["rounds"][-1]["checkpoint"] if k else None
        ccfg = _collect_config(cfg, k, beta, previous, base)
        log.info("dagger round %d: β %.3g, policy %s", k, beta, ccfg["policy"])
        _stage(cfg, k, "collect")
        written = _collect_into(ccfg)
        ids, shards = _round_trajectories(ccfg)
        falls = _falls(dataset, ids)
        if round_dir.exists():  # a failed attempt at this round: its training starts again
            shutil.rmtree(round_dir)
        round_dir.mkdir(parents=True)
        _stage(cfg, k, "train")
        result = train(_train_config(cfg, dataset, round_dir))
        checkpoint = round_dir / "best.pt"
        if not checkpoint.exists():
            checkpoint = round_dir / "last.pt"
        _stage(cfg, k, "evaluate")
        held_metrics = _evaluate(heldout, checkpoint, round_dir, base)
        ds = open_dataset(dataset)
        record = {
            "round": k,
            "beta": beta,
            "policy": ccfg["policy"],
            # paths relative to out
            "fed_by": doc["rounds"][-1]["checkpoint"] if k else None,
            "checkpoint": str(checkpoint.relative_to(out)),
            "seeds_from": ccfg["seed"],
            "trajectories": ids,
            "shards": shards,
            "ticks": int(sum(int((ds.ticks["traj_id"] == t).sum()) for t in ids)),
            "collected_now": written["trajectories"],
            "falls": len(falls),
            "fall_times": falls,
            "aggregate": {"trajectories": ds.n_trajectories, "ticks": int(ds.ticks.shape[0])},
            "train": {
                key: result[key]
                for key in ("steps", "wall_seconds", "best_val_loss", "val_loss_last")
            },
            "validation": result["heldout_last"]["rmse_gru"]["mean"],
            "heldout": held_metrics,
            "wall_seconds": time.perf_counter() - t0,
        }
        _write_json_atomic(round_dir / "metrics.json", record)
        doc["rounds"].append(record)
        _write_json_atomic(out / "rounds.json", doc)  # the round is complete
        m = held_metrics["rmse_mean"]
        log.info(
            "dagger round %d complete: %d trajectories (%d falls); held-out mean RMSE GRU %.4f, "
            "OptiState KF %.4f", k, len(ids), len(falls), m["gru"], m["optistate_kf"],
        )  # fmt: skip
    return doc
