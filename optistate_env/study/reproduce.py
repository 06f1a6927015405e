"""``optistate reproduce``: the paper's study in simulation, in one resumable folder.

Stages, in order (each records itself in ``study.json`` when done; a rerun skips done stages):

1. ``collect``     TorchRL collectors write the training dataset (depth frames, KF and baseline
                   estimates): trajectories from the origin, the paper's commands
2. ``collect_heldout`` the held-out dataset ``heldout/`` (one trajectory per terrain and held-out
                   seed): longer than the training ones, from random start poses and headings,
                   random commands, seeds no training trajectory has (so that no model is
                   scored on trajectories it could have memorised, docs/study.md)
   ``collect_validation`` (profiles with a ``validation`` section: ``standard``) the GRUs'
                   validation dataset ``validation/``: drawn as the held-out trajectories are,
                   from seeds of its own; then every training trajectory trains
3. ``train_vit``   the ViT depth autoencoder (on the training dataset)
4. ``encode``      latents for every depth frame of the datasets
5. ``choose_base`` the best classical filter (``optistate_kf``, ``linear_kf``, ``inekf``: the
                   lowest mean RMSE over the 12 components) on the GRUs' training split only
6. ``train_gru``   the GRU variants over the paper's KF: full, no_kf, no_vision (the paper's
                   ablation), and the best-base model: the profile's ``best_base`` variant over
                   the chosen filter (``model.base``; not trained again when that filter is the
                   paper's KF: the paper model of that variant is it). Each is validated on a
                   split of the training dataset (one trajectory per terrain), or on the
                   validation dataset where the profile has one, stops when that loss stops
                   falling (``patience``) and is scored as its best checkpoint (``best.pt``):
                   the validation split is not the held-out dataset
7. ``dagger``      (profiles with a ``dagger`` section: ``standard``) closed-loop data aggregation,
                   :func:`~optistate_env.study.dagger.dagger` in ``dagger/``: rounds of
                   ``ClosedLoop-v0`` collection with the latest no-vision GRU feeding the MPC
                   (mixed with the truth by β), each retraining on the aggregate; its last
                   round's model is scored as ``gru_dagger`` in the stages below
8. ``evaluate``    the held-out dataset: RMSE per component for every estimator, % improvement
                   over the KF and the baseline KF, ATE, RPE (1 m), drift and velocity RMSE per
                   terrain, μ calibration, plots
9. ``closed_loop`` each estimator (the filters, ``choose_base``'s among them, and the learned
                   models) feeding the MPC on each terrain and seed
10. ``video``      a GIF per terrain
11. ``report``     ``report.md`` (tables and figures inline) and ``metrics.json``

Profiles: ``tiny`` (CI smoke test, about two minutes), ``quick`` (minutes on 2 cores),
``standard`` (the learned estimator's targets: about an hour on 2 cores, DAgger included), ``paper``
(20 training trajectories of 90 s across the four terrains, 4 of them the validation split;
random commands except straight runs on slippery and incline; 4 held-out trajectories of 180 s).

A folder given to resume must be a study folder of the same profile and settings; anything else
is refused with the reason and nothing is overwritten.

**Engines** (``engine=local|ray``, ``address``: how the study runs, not part of its settings,
so a study begun with one engine resumes with the other). ``local``: every stage in this
process (and the collectors' worker processes). ``ray``: one Ray session for the whole run (the
cluster at ``address``, else ``RAY_ADDRESS``, else a local Ray with a CPU per core): ``collect``
runs ``optistate collect engine=ray`` (one task per trajectory, as many at once as the
cluster has CPUs), ``train_gru`` trains each GRU as a Ray task, and
``closed_loop`` fans its trials out as Ray tasks; the other stages run in this process. The
results (``study.json``, ``report.md``, ``metrics.json``) are gathered as with ``local``; the
study folder must be one every node can write at the same path. The closed loop's finished
trials are kept in ``closed_loop_trials/`` (:func:`~optistate_env.study.closed_loop.run_trials`),
so an interrupted ``closed_loop`` stage resumes with the trials it had not finished.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import hashlib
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

from optistate_env.data.collect import collect
from optistate_env.data.dataset import open_dataset
from optistate_env.data.encode import encode_dataset
from optistate_env.data.fanout import check_engine, fan_out, ray_session
from optistate_env.estimators import EstimatorSpec
from optistate_env.metrics import per_component, state_rmse
from optistate_env.sim.terrain import terrain_list
from optistate_env.study.closed_loop import run_trials, write_trials
from optistate_env.study.dagger import dagger
from optistate_env.study.heldout import evaluate_heldout, features_over
from optistate_env.study.report import write_report
from optistate_env.study.video import record_gif
from optistate_env.versions import warn_if_untested
from trainers import train_gru, train_vit
from trainers.config import config_path

__all__ = [
    "BASE_CANDIDATES",
    "PROFILES",
    "STAGES",
    "STUDY_SCHEMA",
    "choose_base",
    "reproduce",
    "study_models",
]

log = logging.getLogger(__name__)

STUDY_SCHEMA = "optistate-study/1"
VARIANTS = ("full", "no_kf", "no_vision")
PAPER_BASE = "optistate_kf"  # the paper's KF: the base of the three paper variants
BASE_CANDIDATES = ("optistate_kf", "linear_kf", "inekf")  # the classical filters compared
BEST_BASE_LABEL = "gru_best_base"

# s: the learned models' position corrections low-passed in the evaluation (learning/smoothing.py;
# on the standard study's held-out trajectories it took their RPE back to the filter's,
# docs/learning.md)
POSITION_TAU = 10.0

# how the held-out trajectories are drawn: random start poses and headings, random commands
HELDOUT_COLLECT = {"command": "random", "start_pose": "random"}

PROFILES: dict[str, dict[str, Any]] = {
    "tiny": {
        "collect": {
            "terrains": "flat,rough",
            "trajectories": 2,
            "seconds": 1.0,
            "workers": 1,
            "frames_per_batch": 100,
        },
        "heldout": {"trajectories": 1, "seconds": 2.0},
        "validation": {"trajectories": 1, "seconds": 2.0},  # as the standard profile's
        "train_vit": {"epochs": 1, "max_steps": 2, "batch_size": 8},
        "train_gru": {
            "steps": 30,
            "batch_size": 16,
            "eval_every": 30,
            "lr": 1e-3,
            "patience": None,
        },
        "dagger": {"rounds": 1, "trajectories": 2, "seconds": 1.0, "steps": 30, "eval_every": 30},
        "best_base": {"variant": "no_vision"},
        "evaluate": {"position_tau": POSITION_TAU},
        "closed_loop": {"seconds": 1.0, "seeds": [0]},
        "video": {"terrains": ["flat"], "seconds": 0.5},
    },
    "quick": {
        "collect": {
            "terrains": "all",
            "trajectories": 3,  # 2 train, 1 the validation split
            "seconds": 8.0,
            "workers": 2,
            "frames_per_batch": 400,
        },
        "heldout": {"trajectories": 1, "seconds": 16.0},
        "train_vit": {"epochs": 1, "max_steps": 60, "batch_size": 16},
        # 1,200 steps and 5 s trials (1,500 and 8 s before the friction cone became elliptic):
        # the study took 11 min 26 s at 44bf818, against 9 min 52 s at af0b413
        "train_gru": {
            "steps": 1200,
            "batch_size": 64,
            "eval_every": 200,
            "lr": 1e-3,
            "patience": None,
        },
        "best_base": {"variant": "full"},
        "evaluate": {"position_tau": POSITION_TAU},
        "closed_loop": {"seconds": 5.0, "seeds": [0, 1]},
        "video": {"terrains": ["flat", "slippery", "incline", "rough"], "seconds": 2.0},
    },
    # the learned estimator's targets (docs/study.md): 20 s training trajectories, 60 s held-out
    # ones (two a terrain), validation-stopped training, DAgger rounds, 4 seeds × 20 s closed loop
    "standard": {
        "collect": {
            "terrains": "all",
            "trajectories": 6,  # all train (the validation trajectories are a dataset of their own)
            "seconds": 20.0,
            "workers": 2,
            "frames_per_batch": 1000,
            # drawn as the held-out trajectories are (other seeds, a third of their length)
            **HELDOUT_COLLECT,
        },
        "heldout": {"trajectories": 2, "seconds": 60.0},
        # the GRUs' validation split: trajectories drawn as the held-out ones (their 60 s), not
        # a split of the 20 s training ones: calibrated on 60 s trajectories, μ put 56-59 % of the
        # held-out errors within in every group (30 % of the positions' before), docs/study.md
        "validation": {"trajectories": 2, "seconds": 60.0},
        "train_vit": {"epochs": 1, "max_steps": 300, "batch_size": 32},
        "train_gru": {
            "steps": 6000,
            "batch_size": 64,
            "eval_every": 500,
            "lr": 1e-3,
            "patience": 3,
        },
        "dagger": {
            # 5, not 3: rounds 3 and 4 took the DAgger model's closed-loop vx tracking from
            # 1.00–1.20× the truth-fed MPC's to 1.06–1.11× (docs/study.md, f653d24)
            "rounds": 5,
            "trajectories": 3,
            "seconds": 20.0,
            "start_pose": "random",
            "steps": 3000,
            "eval_every": 500,
        },
        "best_base": {"variant": "full"},
        "evaluate": {"position_tau": POSITION_TAU},
        "closed_loop": {"seconds": 20.0, "seeds": [0, 1, 2, 3]},
        "video": {"terrains": ["flat", "slippery", "incline", "rough"], "seconds": 4.0},
    },
    "paper": {
        "collect": {
            "terrains": "all",
            "trajectories": 5,
            "seconds": 90.0,
            "workers": 2,
            "frames_per_batch": 1000,
        },
        "heldout": {"trajectories": 1, "seconds": 180.0},
        "train_vit": {"epochs": 10, "max_steps": None, "batch_size": 32},
        "train_gru": {
            "steps": 20000,
            "batch_size": 64,
            "eval_every": 1000,
            "lr": 1e-3,
            "patience": 4,
        },
        "best_base": {"variant": "full"},
        "evaluate": {"position_tau": POSITION_TAU},
        "closed_loop": {"seconds": 30.0, "seeds": [0, 1, 2]},
        "video": {"terrains": ["flat", "slippery", "incline", "rough"], "seconds": 4.0},
    },
}

# the held-out trajectories: seeds from seed + HELDOUT_SEED_OFFSET (a training trajectory's is
# seed + 1000·terrain + k, k < the profile's trajectories), drawn as HELDOUT_COLLECT says
HELDOUT_SEED_OFFSET = 500
# the validation trajectories (profiles with a ``validation`` section): seeds from seed + 700,
# drawn as the held-out ones are, so training stops and μ is calibrated on held-out-like data
VALIDATION_SEED_OFFSET = 700

REPRODUCE_DEFAULTS: dict[str, Any] = {
    "profile": "quick",
    "out": "runs/study",
    "seed": 0,
    "engine": "local",  # local | ray: how it runs, not part of the study's settings
    "address": None,  # engine=ray: the cluster (None: RAY_ADDRESS; neither: a local Ray)
}
LOCAL_RUN: dict[str, Any] = {"engine": "local", "address": None, "workers": 1}


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Study:
    """The study folder: ``study.json`` records the profile, the settings and done stages.
    ``run``: how this run's stages run (``engine``, ``address``, ``workers``: the Ray tasks at
    once), not recorded with the settings."""

    def __init__(
        self, out: Path, profile: str, settings: dict[str, Any], run: dict[str, Any] | None = None
    ) -> None:
        self.out = out
        self.run = dict(LOCAL_RUN if run is None else run)
        self.path = out / "study.json"
        key = _hash(settings)
        if self.path.exists():
            try:
                doc = json.loads(self.path.read_text())
            except json.JSONDecodeError as e:
                raise ValueError(
                    f"{out}: study.json is not valid JSON ({e}); refusing to resume"
                ) from None
            if doc.get("schema") != STUDY_SCHEMA:
                raise ValueError(
                    f"{out}: study.json has schema {doc.get('schema')!r}, expected "
                    f"{STUDY_SCHEMA!r}; refusing to resume"
                )
            if doc.get("profile") != profile or doc.get("settings_hash") != key:
                raise ValueError(
                    f"{out} holds a study of profile {doc.get('profile')!r} with other settings "
                    f"(hash {doc.get('settings_hash')}, this run {key}); use another out= "
                    "or the same settings"
                )
            self.doc = doc
        else:
            if out.exists() and any(out.iterdir()):
                raise ValueError(
                    f"{out} is not empty and is not a study folder (no study.json); refusing "
                    "to write into it"
                )
            out.mkdir(parents=True, exist_ok=True)
            self.doc = {
                "schema": STUDY_SCHEMA,
                "profile": profile,
                "settings_hash": key,
                "settings": settings,
                "stages": {},
            }
            self._save()

    def _save(self) -> None:
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.doc, indent=1, default=str))
        os.replace(tmp, self.path)

    def done(self, stage: str) -> bool:
        return stage in self.doc["stages"]

    def result(self, stage: str) -> Any:
        return self.doc["stages"][stage]["result"]

    def record(self, stage: str, result: Any, seconds: float) -> None:
        self.doc["stages"][stage] = {"result": result, "seconds": seconds}
        self._save()


# -- stages -----------------------------------------------------------------------------------
def _collect_into(study: Study, name: str, cfg: dict[str, Any]) -> Any:
    cfg = {**cfg, "out": str(study.out / name), "depth": True, "baseline": True, "progress": True}
    if study.run["engine"] == "ray":  # the same data, one Ray task per trajectory
        cfg |= {"engine": "ray", "address": study.run["address"], "workers": study.run["workers"]}
    ds = study.out / name
    if (ds / "meta.json").exists():  # an interrupted collection: start it again, cleanly
        shutil.rmtree(ds)
    return collect(cfg)


def _stage_collect(study: Study, s: dict[str, Any]) -> Any:
    return _collect_into(study, "dataset", {**s["collect"], "seed": s["seed"]})


def _stage_collect_heldout(study: Study, s: dict[str, Any]) -> Any:
    h = s["heldout"]
    cfg = {
        **s["collect"],
        **HELDOUT_COLLECT,
        "trajectories": h["trajectories"],
        "seconds": h["seconds"],
        "seed": s["seed"] + HELDOUT_SEED_OFFSET,
    }
    return _collect_into(study, "heldout", cfg)


def _stage_collect_validation(study: Study, s: dict[str, Any]) -> Any:
    """The GRUs' validation dataset ``validation/`` (profiles with a ``validation`` section):
    drawn as the held-out trajectories are (their length, random poses, headings and
    commands), from seeds of its own; none: the GRUs validate on a split of the training
    dataset."""
    v = s.get("validation")
    if not v:
        return {"skipped": "the profile validates on a split of the training dataset"}
    cfg = {
        **s["collect"],
        **HELDOUT_COLLECT,
        "trajectories": v["trajectories"],
        "seconds": v["seconds"],
        "seed": s["seed"] + VALIDATION_SEED_OFFSET,
    }
    return _collect_into(study, "validation", cfg)


def _validation(study: Study, s: dict[str, Any]) -> str | None:
    """The GRUs' validation dataset (``data.validation``), or None where the profile has none."""
    return str(study.out / "validation") if s.get("validation") else None


def _stage_train_vit(study: Study, s: dict[str, Any]) -> Any:
    v = s["train_vit"]
    over = {
        "data.dataset": str(study.out / "dataset"),
        "out": str(study.out / "vit"),
        "seed": s["seed"],
        "threads": 1,  # two torch threads beside other work are slower than one
        "optim.epochs": v["epochs"],
        "data.batch_size": v["batch_size"],
    }
    if v.get("max_steps") is not None:
        over["optim.max_steps"] = v["max_steps"]
    return train_vit.train(train_vit.make_config(over))


def _vit_checkpoint(study: Study) -> str:
    return str(study.out / "vit" / "best.pt")


def _stage_encode(study: Study, s: dict[str, Any]) -> Any:
    return {
        name: encode_dataset(
            {
                "dataset": str(study.out / name),
                "checkpoint": _vit_checkpoint(study),
                "batch_size": 32,
            }
        )
        for name in ("dataset", "heldout", *(["validation"] if _validation(study, s) else []))
    }


def choose_base(
    dataset: str | Path, traj_ids: list[int], bases: tuple[str, ...] = BASE_CANDIDATES
) -> dict[str, Any]:
    """The filter of ``bases`` with the lowest mean RMSE over the 12 components on the
    trajectories ``traj_ids`` of ``dataset`` (every tick; each filter replayed on the recorded
    inputs from the first true state, :func:`~optistate_env.study.heldout.features_over`, or
    its stored rows). Returns ``{"base", "rmse": {filter: {component, "mean"}},
    "trajectories", "ticks"}``; a tie goes to the first of ``bases``."""
    ds = open_dataset(dataset)
    mask = torch.isin(ds.ticks["traj_id"], torch.tensor([int(i) for i in traj_ids]))
    ticks = ds.ticks[mask].to_tensordict()
    truth = ticks["true_state"].numpy()
    rmse = {}
    for b in bases:
        x = features_over(ds, ticks, b)[:, :12].numpy().astype(np.float64)
        rmse[b] = per_component(state_rmse(x, truth))
    best = min(bases, key=lambda b: rmse[b]["mean"])
    return {"base": best, "rmse": rmse, "trajectories": sorted(int(i) for i in traj_ids),
            "ticks": len(truth)}  # fmt: skip


def _stage_choose_base(study: Study, s: dict[str, Any]) -> Any:
    """The best classical filter on the GRUs' training split (neither the validation split nor
    the held-out dataset), and the model trained over it."""
    ds = open_dataset(study.out / "dataset")
    train_ids, _ = train_gru.make_splits(_gru_cfg(study, s, "full"), ds)
    doc = choose_base(ds.root, train_ids)
    variant = s["best_base"]["variant"]
    if doc["base"] == PAPER_BASE:  # the paper's model of that variant is the best-base one
        doc |= {"variant": variant, "trained": False, "label": _label(variant), "gru": variant}
    else:
        doc |= {"variant": variant, "trained": True, "label": BEST_BASE_LABEL,
                "gru": f"{variant}_{doc['base']}"}  # fmt: skip
    log.info("choose_base: %s (training-split mean RMSE %s)", doc["base"],
             {b: round(r["mean"], 5) for b, r in doc["rmse"].items()})  # fmt: skip
    return doc


def _label(variant: str) -> str:
    """A paper variant's label: the full one is "gru", as in the closed-loop table."""
    return "gru" if variant == "full" else f"gru_{variant}"


def _gru_cfg(
    study: Study, s: dict[str, Any], variant: str, base: str = PAPER_BASE
) -> dict[str, Any]:
    """The tuned recipe, ``configs/train_gru_tuned.yaml`` (docs/learning.md), with what the study
    sets: its dataset and folders (``gru/<variant>``, ``gru/<variant>_<base>`` over another
    base than the paper's KF), seed, one thread, the profile's steps, batch, lr and validation
    interval, the variant and the base filter."""
    g = s["train_gru"]
    name = variant if base == PAPER_BASE else f"{variant}_{base}"
    over: dict[str, Any] = {
        "config": str(config_path("train_gru_tuned.yaml")),
        "seed": s["seed"],
        "threads": 1,
        "data.dataset": str(study.out / "dataset"),
        "logger.out": str(study.out / "gru" / name),
        "model.variant": variant,
        "model.base": base,
        "optim.steps": g["steps"],
        "optim.batch_size": g["batch_size"],
        "optim.lr": g["lr"],
        "checkpoint.eval_every": g["eval_every"],
        "checkpoint.patience": g["patience"],
        "data.validation": _validation(study, s),
    }
    if variant == "no_kf":
        # without x̂ there is nothing to add a residual to, nor a KF pose to make relative
        over.update({"model.residual": "none", "model.relative_pose": False})
    return train_gru.make_config(over)


def _gru_checkpoint(study: Study, name: str) -> str:
    # best.pt: chosen on the validation split of the training dataset, never on the held-out one
    return str(study.out / "gru" / name / "best.pt")


def _train_variant(train: Callable[[dict], Any], cfgs: dict[str, dict], variant: str) -> Any:
    """One GRU's training (a Ray task with ``engine=ray``)."""
    return train(cfgs[variant])


def _stage_train_gru(study: Study, s: dict[str, Any]) -> Any:
    cfgs = {v: _gru_cfg(study, s, v) for v in VARIANTS}
    best = study.result("choose_base")
    if best["trained"]:  # the best-base model: one more item of the same fan-out
        cfgs[best["gru"]] = _gru_cfg(study, s, best["variant"], best["base"])
    names = list(cfgs)
    if study.run["engine"] == "local":
        return {v: train_gru.train(cfgs[v]) for v in names}
    results: dict[str, Any] = {}
    runs = fan_out(functools.partial(_train_variant, train_gru.train, cfgs), names,
                   engine="ray", workers=study.run["workers"], address=study.run["address"],
                   out=study.out, desc="train_gru", unit="variant")  # fmt: skip
    with contextlib.closing(runs):
        for variant, result in runs:
            if isinstance(result, BaseException):
                result.add_note(f"reproduce stage train_gru: variant {variant}")
                raise result
            results[variant] = result
    return {v: results[v] for v in names}  # in the order engine=local gives


DAGGER_LABEL = "gru_dagger"
DAGGER_SEED_OFFSET = 100  # the rounds' seeds: seed + 100 + k·trajectories (before the held-out's)


def _stage_dagger(study: Study, s: dict[str, Any]) -> Any:
    """The profile's DAgger rounds (none: skipped) over the best classical filter
    (``choose_base``), held out on the study's own held-out trajectories (the same seeds,
    poses, commands and length, collected without depth)."""
    d = s.get("dagger")
    if not d:
        return {"skipped": "the profile has no dagger rounds"}
    h = s["heldout"]
    cfg = {
        **d,
        "out": str(study.out / "dagger"),
        "terrains": s["collect"]["terrains"],
        "seed": s["seed"] + DAGGER_SEED_OFFSET,
        "train_seed": s["seed"],
        "workers": s["collect"]["workers"],
        "heldout_trajectories": h["trajectories"],
        "heldout_seconds": h["seconds"],
        "heldout_seed": s["seed"] + HELDOUT_SEED_OFFSET,
        "heldout_start_pose": HELDOUT_COLLECT["start_pose"],
        "heldout_command": HELDOUT_COLLECT["command"],
        "recipe": str(config_path("train_gru_tuned.yaml")),
        # over the best classical filter: the rounds' envs run it, the GRUs read its windows
        "base": study.result("choose_base")["base"],
        "validation": _validation(study, s),  # the rounds' GRUs validate where the study's do
        "resume": (study.out / "dagger" / "rounds.json").exists(),
    }
    if study.run["engine"] == "ray":
        cfg |= {"engine": "ray", "address": study.run["address"], "workers": study.run["workers"]}
    doc = dagger(cfg)
    last = doc["rounds"][-1]
    return {
        "label": DAGGER_LABEL,
        "checkpoint": str(Path("dagger") / last["checkpoint"]),
        "rounds": [
            {
                k: r[k]
                for k in (
                    "round",
                    "beta",
                    "policy",
                    "trajectories",
                    "falls",
                    "ticks",
                    "aggregate",
                    "wall_seconds",
                )
            }
            | {"heldout_rmse_mean": r["heldout"]["rmse_mean"]}
            for r in doc["rounds"]
        ],
    }


def _dagger_model(study: Study) -> dict[str, str]:
    """{label: checkpoint} of the DAgger model, where the profile has rounds."""
    r = study.result("dagger")
    return {} if "skipped" in r else {r["label"]: str(study.out / r["checkpoint"])}


def _stage_evaluate(study: Study, s: dict[str, Any]) -> Any:
    # the paper's three gru instances, the best-base one, the DAgger one, and the best filter
    ckpts = {_label(v): _gru_checkpoint(study, v) for v in VARIANTS}
    best = study.result("choose_base")
    ckpts[best["label"]] = _gru_checkpoint(study, best["gru"])
    ckpts |= _dagger_model(study)
    extra = _best_filter_trials(study) or None
    return evaluate_heldout(study.out / "heldout", ckpts, study.out, seed=s["seed"],
                            estimators=extra, split="all",
                            position_tau=s["evaluate"]["position_tau"])  # fmt: skip


def _stage_closed_loop(study: Study, s: dict[str, Any]) -> Any:
    c = s["closed_loop"]
    terrains = _terrains(s)
    metrics, rows = run_trials(
        [
            "truth",
            "optistate_kf",
            "linear_kf",
            *_best_filter_trials(study),
            "gru",
            *_best_base_trials(study),
            *(
                EstimatorSpec("gru", label, {"checkpoint": path})
                for label, path in _dagger_model(study).items()
            ),
        ],
        terrains,
        list(c["seeds"]),
        float(c["seconds"]),
        checkpoint=_gru_checkpoint(study, "full"),
        encoder=_vit_checkpoint(study),
        engine=study.run["engine"],
        workers=study.run["workers"],
        address=study.run["address"],
        cache=study.out / "closed_loop_trials",
    )
    write_trials(study.out, metrics, rows)
    return metrics


def _best_filter_trials(study: Study) -> list[str]:
    """The best classical filter (``choose_base``) feeding the MPC, where it is not one of the
    two filters every study runs: the learned models' closed loop beside their base's."""
    base = study.result("choose_base")["base"]
    return [] if base in ("optistate_kf", "linear_kf") else [base]


def _best_base_trials(study: Study) -> list[EstimatorSpec]:
    """The best-base model in the closed loop, where it is not the full paper model."""
    best = study.result("choose_base")
    if best["label"] == "gru":
        return []
    return [
        EstimatorSpec("gru", best["label"], {"checkpoint": _gru_checkpoint(study, best["gru"])})
    ]


def _stage_video(study: Study, s: dict[str, Any]) -> Any:
    v = s["video"]
    return [
        record_gif(
            study.out / f"robot_{t}.gif", t, seconds=float(v["seconds"]), seed=s["seed"]
        ).name
        for t in v["terrains"]
    ]


def _stage_report(study: Study, s: dict[str, Any]) -> Any:
    return write_report(study)


def _terrains(s: dict[str, Any]) -> list[str]:
    return terrain_list(s["collect"]["terrains"])


STAGES: dict[str, Callable[[Study, dict[str, Any]], Any]] = {
    "collect": _stage_collect,
    "collect_heldout": _stage_collect_heldout,
    "collect_validation": _stage_collect_validation,
    "train_vit": _stage_train_vit,
    "encode": _stage_encode,
    "choose_base": _stage_choose_base,
    "train_gru": _stage_train_gru,
    "dagger": _stage_dagger,
    "evaluate": _stage_evaluate,
    "closed_loop": _stage_closed_loop,
    "video": _stage_video,
    "report": _stage_report,
}


def study_models(out: str | Path) -> dict[str, dict[str, Any]]:
    """The learned models of the finished study in ``out``: label → a dict of ``checkpoint``
    (an absolute path), ``variant``, ``base``, ``vision`` (whether it reads depth latents) and
    ``position_tau`` (the study's evaluation setting): the paper's three variants, the
    best-base model and the DAgger one (where the profile has rounds), as ``evaluate`` scored
    them.

    Raises:
        ValueError: ``out`` is not a study folder whose ``train_gru`` stage is done.
    """
    from optistate_env.learning.checkpoint import load_checkpoint
    from optistate_env.learning.gru import GRUConfig

    out = Path(out)
    try:
        doc = json.loads((out / "study.json").read_text())
        stages = doc["stages"]
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise ValueError(f"study {out}: expected a study folder with study.json ({e})") from None
    if "train_gru" not in stages:
        raise ValueError(f"study {out}: its train_gru stage is not done: no models yet")
    paths = {_label(v): out / "gru" / v / "best.pt" for v in VARIANTS}
    best = stages["choose_base"]["result"]
    paths[best["label"]] = out / "gru" / best["gru"] / "best.pt"
    dag = stages.get("dagger", {}).get("result") or {}
    if "label" in dag:
        paths[dag["label"]] = out / dag["checkpoint"]
    tau = float(doc.get("settings", {}).get("evaluate", {}).get("position_tau", 0.0))
    models = {}
    for label, path in paths.items():
        cfg = GRUConfig.from_dict(load_checkpoint(path)["model_config"])
        models[label] = {"checkpoint": str(path.absolute()), "variant": cfg.variant,
                         "base": cfg.base, "vision": bool(cfg.uses_vision),
                         "position_tau": tau}  # fmt: skip
    return models


def settings_for(profile: str, seed: int = 0) -> dict[str, Any]:
    """The profile's settings (a deep copy), with the seed."""
    if profile not in PROFILES:
        raise ValueError(f"profile: expected one of {list(PROFILES)}, got {profile!r}")
    return {**copy.deepcopy(PROFILES[profile]), "profile": profile, "seed": int(seed)}


def reproduce(cfg: dict[str, Any]) -> dict[str, Any]:
    """Run (or resume) the study; returns ``study.json``'s content."""
    unknown = sorted(set(cfg) - set(REPRODUCE_DEFAULTS))
    if unknown:
        raise ValueError(
            f"reproduce: unknown setting(s) {unknown}: expected {list(REPRODUCE_DEFAULTS)}"
        )
    cfg = {**REPRODUCE_DEFAULTS, **cfg}
    engine = check_engine(str(cfg["engine"]))
    settings = settings_for(str(cfg["profile"]), int(cfg["seed"]))
    with contextlib.ExitStack() as stack:
        run = None
        if engine == "ray":  # one session for every stage, joined before anything is written
            session = stack.enter_context(ray_session(cfg["address"], os.cpu_count() or 1))
            run = {"engine": "ray", "address": session.gcs_address, "workers": session.cpus()}
            log.info("reproduce engine=ray: %s, %d CPUs", session, run["workers"])
        out = Path(cfg["out"])
        # with Ray, the path every node writes at (a Ray worker's working folder is its own)
        study = Study(out if run is None else out.absolute(), settings["profile"], settings, run)
        warn_if_untested(f"reproduce profile={settings['profile']}")
        for name, fn in STAGES.items():
            if study.done(name):
                log.info("stage %s: done before, skipped", name)
                continue
            log.info("stage %s ...", name)
            t0 = time.perf_counter()
            result = fn(study, settings)
            study.record(name, result, time.perf_counter() - t0)
            log.info("stage %s: done in %.0f s", name, time.perf_counter() - t0)
    return study.doc
