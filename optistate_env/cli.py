"""The ``optistate`` command line: sub-commands taking ``key=value`` overrides.

``optistate simulate``    a short simulated run on each terrain, and what it did
``optistate walk``        trot under the MPC on each terrain, velocity-tracking RMSE per terrain
``optistate robot-check`` what the loader made of a robot (legs, stand pose, derived gains); a trot
``optistate bench``       benchmarks, JSON on stdout
``optistate fit-noise``   fit the OptiState KF's Q and R from truth-fed runs or a dataset
``optistate evaluate``    every estimator on every terrain: RMSE tables (report.md, metrics.json)
``optistate collect``     TorchRL collectors run an env with a policy into a dataset on disk
``optistate train-gru``   train the GRU estimator (trainers/train_gru.py, configs/train_gru.yaml)
``optistate train-vit``   train the ViT depth autoencoder on a dataset's depth frames
``optistate encode``      attach a trained encoder's latents to every frame of a dataset
``optistate closed-loop`` estimators feeding the MPC: falls, tracking and estimation errors
``optistate reproduce``   the whole study in one command
``optistate dagger``      closed-loop data aggregation rounds for the GRU (collect, train, score)
``optistate leaderboard`` every estimator on the versioned scenario suite, open and closed loop
``optistate import``      a robot's log (benchmark CSV, ROS bag) into an imported-log folder
``optistate export``      a dataset trajectory or an imported log as the CSV layout or a bag

Every sub-command takes ``key=value`` settings and ``config=file.yaml`` (merged first), merged
over its defaults by OmegaConf and typed by a structured config (:mod:`optistate_env.overrides`:
made from the defaults and the ``*_TYPES`` below; the training recipes' in
:mod:`trainers.config`); ``optistate <command> --help`` lists the command's settings with their
defaults and meaning (:func:`command_settings`; :func:`resolve_config` gives the settings a
command line would run with, without running it). Bad input (a ``ValueError`` or a file-system
``OSError``) ends as one line on stderr and exit status 2; ``--debug`` (or
``OPTISTATE_DEBUG=1``) shows its traceback.
Genuine bugs keep their traceback.

The CLI parses, dispatches and prints: :data:`COMMANDS` maps each sub-command to its summary and
the function that runs it, :data:`SETTINGS` to its settings; what a sub-command runs lives in
the library (:mod:`optistate_env.commands`, :mod:`optistate_env.study`, :mod:`optistate_env.bench`,
...) and is imported when the sub-command runs (MuJoCo, torch and TorchRL take seconds to load,
and ``optistate --help`` loads none of them).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import textwrap
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from optistate_env.overrides import (
    flat_settings,
    make_settings,
    optional_examples,
    parse_overrides,
    settings_schema,
)

__all__ = ["COMMANDS", "SETTINGS", "command_schema", "command_settings", "main", "resolve_config"]

log = logging.getLogger("optistate")

SIMULATE_DEFAULTS: dict[str, Any] = {
    "terrain": "all",  # a terrain name, or "all"
    "robot": "builtin",  # or a path to an MJCF quadruped
    "seconds": 3.0,
    "seed": 0,
    "depth": True,
    "out": None,  # folder for simulate.json (optional)
}
SIMULATE_HELP: dict[str, str] = {
    "terrain": "a terrain (flat, slippery, incline, rough), or all",
    "robot": "builtin, or a path to an MJCF quadruped",
    "seconds": "simulated seconds per terrain, in (0, 3600]",
    "seed": "seed of the terrain and of every sensor's noise",
    "depth": "render the depth camera (60 Hz)",
    "out": "folder for simulate.json (null: none)",
}
# The type of each setting whose default does not give it (a null default, several kinds of
# value); the others are typed by their default (optistate_env.overrides.settings_schema).
SIMULATE_TYPES: dict[str, Any] = {"out": str | None}


def _report(lines: list[str], cfg: dict[str, Any], rows: list[dict], name: str) -> int:
    """Print the table, write ``{out}/{name}`` when ``out`` is set; exit 1 if any run fell."""
    sys.stdout.write("\n".join(lines) + "\n")
    if cfg["out"]:
        out = Path(cfg["out"])
        out.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(json.dumps({"config": cfg, "runs": rows}, indent=2))
        log.info("wrote %s", out / name)
    return 1 if any(r["fell"] for r in rows) else 0


# Each sub-command imports its module when it runs (the function-level imports below):
# `optistate --help`, `COMMAND --help` and a refused setting answer without loading MuJoCo,
# torch or torchrl, which take seconds.
def _cmd_simulate(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.simulate import simulate

    cfg = resolve_config("simulate", overrides)
    lines, rows = simulate(cfg)
    return _report(lines, cfg, rows, "simulate.json")


WALK_DEFAULTS: dict[str, Any] = {
    "terrain": "all",  # a terrain name, or "all"
    "robot": "builtin",
    "seconds": 30.0,
    "seed": 0,
    "command": "random",  # random | straight | [vx, vy, yaw_rate]
    "out": None,  # folder for walk.json (optional)
}
WALK_HELP: dict[str, str] = {
    "terrain": "a terrain (flat, slippery, incline, rough), or all",
    "robot": "builtin, or a path to an MJCF quadruped",
    "seconds": "simulated seconds per terrain",
    "seed": "seed of the terrain, the sensors and the random commands",
    "command": "random | straight | [vx, vy, yaw_rate] (m/s, m/s, rad/s)",
    "out": "folder for walk.json (null: none)",
}
WALK_TYPES: dict[str, Any] = {"command": str | list[float], "out": str | None}


def _cmd_walk(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.walk import walk

    cfg = resolve_config("walk", overrides)
    lines, rows = walk(cfg)
    return _report(lines, cfg, rows, "walk.json")


ROBOT_CHECK_DEFAULTS: dict[str, Any] = {
    "robot": "builtin",
    "seconds": 5.0,
    "seed": 0,
    "out": None,  # folder for robot_check.json (optional)
}
ROBOT_CHECK_HELP: dict[str, str] = {
    "robot": "builtin, or a path to a quadruped (MJCF or URDF)",
    "seconds": "simulated seconds of the trot on flat ground",
    "seed": "seed of the sensors and the random commands",
    "out": "folder for robot_check.json (null: none)",
}
ROBOT_CHECK_TYPES: dict[str, Any] = {"out": str | None}


def _cmd_robot_check(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.robot_check import robot_check

    cfg = resolve_config("robot-check", overrides)
    lines, doc = robot_check(cfg)
    return _report(lines, cfg, [doc], "robot_check.json")


FIT_NOISE_DEFAULTS: dict[str, Any] = {
    "robot": "builtin",
    "dataset": None,  # a dataset folder (its every trajectory); None: record fresh truth-fed runs
    "terrain": "all",
    "seconds": 30.0,
    "seed": 100,  # fitting seeds are kept apart from the evaluation seeds (0, 1, ...)
    "out": "runs/noise",  # folder: noise_optistate_kf.json, fit.json
}
FIT_NOISE_HELP: dict[str, str] = {
    "robot": "builtin, or a path to an MJCF quadruped",
    "dataset": "a dataset folder (fit on its every trajectory; truth-fed or not, the truth is "
    "there); null: record fresh truth-fed runs",
    "terrain": "terrains of the fresh runs: a name, a comma-separated list, or all",
    "seconds": "seconds per fresh run",
    "seed": "seed of the fresh runs (apart from the evaluation seeds 0, 1, ...)",
    "out": "folder: noise_optistate_kf.json and fit.json",
}
FIT_NOISE_TYPES: dict[str, Any] = {"dataset": str | None, "terrain": str | list[str]}


def _terrain_list(value: Any) -> list[str]:
    from optistate_env.sim.terrain import terrain_list

    return terrain_list(value)


def _cmd_fit_noise(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.fit_noise import fit_noise_runs

    lines = fit_noise_runs(resolve_config("fit-noise", overrides))
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


EVALUATE_DEFAULTS: dict[str, Any] = {
    "robot": "builtin",
    "terrain": "all",
    "estimators": "optistate_kf,linear_kf",
    "seconds": 30.0,
    "seed": 0,
    "closed_loop": True,  # also run each estimator feeding the MPC
    "feedback": "action",  # what the MPC acts on in the loop: action | kf | truth
    "plots": True,
    "out": "runs/evaluate",
    # Held-out mode: a dataset and GRU checkpoints "name=path,name=path" (or one path); then
    # the KF, the baseline and every checkpoint are scored on the held-out trajectories.
    "dataset": None,
    "checkpoints": None,
    "split": "heldout",  # heldout | all (the dataset's trajectories scored)
    "split_seed": 0,
}
EVALUATE_HELP: dict[str, str] = {
    "robot": "builtin, or a path to an MJCF quadruped",
    "terrain": "a terrain, a comma-separated list, or all",
    "estimators": "comma-separated estimator instances, name[:label][:key=value]... (names: "
    "optistate_env.estimators.available(); docs/estimators.md)",
    "seconds": "seconds per run",
    "seed": "seed of the runs",
    "closed_loop": "also run each estimator feeding the MPC",
    "feedback": "in the loop, what the MPC acts on: action (the estimate as the env's action, "
    "float32), kf (the env's own estimator, float64) or truth (docs/study.md)",
    "plots": "write the PNG plots",
    "out": "folder: report.md, metrics.json, plots",
    "dataset": "held-out mode: a dataset folder (then the KFs and checkpoints are scored on it), "
    "or an imported log (every estimator replayed on it; docs/logs.md)",
    "checkpoints": "held-out mode: GRU checkpoints, name=path,name=path (or one path)",
    "split": "dataset mode: heldout (one trajectory per terrain, the training split's) or all "
    "(every trajectory)",
    "split_seed": "held-out mode: seed of the train / held-out split",
}
EVALUATE_TYPES: dict[str, Any] = {
    "terrain": str | list[str],
    "estimators": str | list[Any],  # a config file's list of names or {name, label, options}
    "dataset": str | None,
    "checkpoints": str | None,
}


def _cmd_evaluate_heldout(cfg: dict[str, Any]) -> int:
    from optistate_env.study.heldout import evaluate_heldout
    from optistate_env.study.report import write_heldout_report

    ckpts: dict[str, str] = {}
    for i, item in enumerate(s for s in str(cfg["checkpoints"] or "").split(",") if s):
        name, _, path = item.rpartition("=")
        ckpts[name or f"gru_{i}"] = path
    out = Path(cfg["out"])
    metrics = evaluate_heldout(
        cfg["dataset"],
        ckpts,
        out,
        seed=int(cfg["split_seed"]),
        estimators=cfg["estimators"],
        split=str(cfg["split"]),
    )
    write_heldout_report(out, metrics, cfg)
    sys.stdout.write((out / "report.md").read_text() + "\n")
    log.info("wrote %s and %s", out / "report.md", out / "metrics.json")
    return 0


def _cmd_evaluate(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.evaluate import evaluate_terrains
    from optistate_env.logs.format import is_log

    cfg = resolve_config("evaluate", overrides)
    if cfg["dataset"] and is_log(cfg["dataset"]):  # an imported robot log (docs/logs.md)
        from optistate_env.commands.import_log import evaluate_log

        evaluate_log(cfg)
        out = Path(cfg["out"])
        sys.stdout.write((out / "report.md").read_text() + "\n")
        log.info("wrote %s and %s", out / "report.md", out / "metrics.json")
        return 0
    if cfg["dataset"]:
        return _cmd_evaluate_heldout(cfg)
    metrics = evaluate_terrains(cfg)
    out = Path(cfg["out"])
    sys.stdout.write((out / "report.md").read_text() + "\n")
    log.info("wrote %s and %s", out / "report.md", out / "metrics.json")
    fell = any(m["fell"] for d in metrics.get("closed_loop", {}).values() for m in d.values())
    return 1 if fell else 0


IMPORT_DEFAULTS: dict[str, Any] = {
    "format": "csv",  # csv | bag
    "path": None,  # the CSV folder (sensor_data.csv, groundtruth.csv) or the bag
    "robot": "builtin",  # the robot's URDF or MJCF
    "out": None,  # the imported-log folder (new or empty)
    "topics": None,  # bags: the YAML topic map
    "rate": 200.0,  # Hz, the estimator rate the log is resampled to
    "gt_velocity_frame": "world",  # world | body (CSV ground truth)
    "joints": None,  # CSV: the 12 model joint names in column order
    # the log IMU's pose in the trunk: quat_xyzw [4], translation [3] m; both null: at the site
    "imu_extrinsics": {"quat_xyzw": None, "translation": None},
    "progress": True,
}
IMPORT_HELP: dict[str, str] = {
    "format": "csv (the proprioceptive benchmark layout) or bag (ROS 1 or ROS 2, via rosbags)",
    "path": "csv: the folder with sensor_data.csv (and groundtruth.csv), or the sensor file; "
    "bag: the bag file or ROS 2 bag folder",
    "robot": "builtin, or the robot's URDF or MJCF (its kinematics and mass)",
    "out": "the imported-log folder to write (new or empty; nothing is left there on an error)",
    "topics": "bag: the YAML topic map (docs/logs.md)",
    "rate": "Hz, the estimator rate the log is resampled to (IMU and joints interpolated, "
    "contacts held)",
    "gt_velocity_frame": "csv: the frame of groundtruth.csv's velocity, world or body",
    "joints": "csv: the 12 model joint names in the file's column order (null: the model's "
    "order, or the header's q_<joint> names)",
    "imu_extrinsics.quat_xyzw": "the log IMU frame's orientation in the trunk (IMU-site) frame, "
    "[x, y, z, w] (docs/logs.md); both null: the IMU is at the IMU site",
    "imu_extrinsics.translation": "the IMU's position from the IMU site, trunk frame, [x, y, z] m "
    "(null: 0)",
    "progress": "show a progress bar",
}
IMPORT_TYPES: dict[str, Any] = {
    "path": str | None,
    "out": str | None,
    "topics": str | None,
    "joints": str | list[str] | None,
    "imu_extrinsics.quat_xyzw": list[float] | None,  # checked by logs.extrinsics
    "imu_extrinsics.translation": list[float] | None,
}


def _cmd_import(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.import_log import import_log

    meta = import_log(resolve_config("import", overrides))
    keys = ("n_ticks", "rate_hz", "duration_s", "forces", "lacks", "substitutions", "rows_read",
            "rows_per_s")  # fmt: skip
    sys.stdout.write(json.dumps({k: meta[k] for k in keys if k in meta}) + "\n")
    return 0


EXPORT_DEFAULTS: dict[str, Any] = {
    "format": "csv",  # csv | bag
    "dataset": None,  # a dataset folder or an imported log
    "traj": 0,  # the dataset's trajectory
    "out": None,
    "robot": "builtin",  # builtin: the robot the dataset or log records
    "ros": 2,  # bags: 1 (rosbag1 .bag) or 2 (rosbag2 folder)
}
EXPORT_HELP: dict[str, str] = {
    "format": "csv (sensor_data.csv, groundtruth.csv) or bag",
    "dataset": "a dataset folder or an imported log",
    "traj": "the dataset trajectory to write",
    "out": "csv: the folder for the two files; bag: the bag path",
    "robot": "builtin (the robot the dataset or log records) or a URDF/MJCF (its joint names)",
    "ros": "bags: 1 (a rosbag1 .bag file) or 2 (a rosbag2 folder)",
}
EXPORT_TYPES: dict[str, Any] = {"dataset": str | None, "out": str | None}


def _cmd_export(overrides: dict[str, Any]) -> int:
    from optistate_env.commands.import_log import export_recording

    path = export_recording(resolve_config("export", overrides))
    sys.stdout.write(json.dumps({"out": str(path)}) + "\n")
    return 0


def _cmd_collect(overrides: dict[str, Any]) -> int:
    """Exit status 0, or 128 + the signal (130 for Ctrl-C, 143 for SIGTERM) when interrupted:
    ``collect`` has then logged what it kept and how to resume; no traceback."""
    import signal

    from optistate_env.data.collect import CollectionInterrupted, collect

    cfg = resolve_config("collect", overrides)
    try:
        written = collect(cfg)
    except CollectionInterrupted as e:
        sys.stdout.write(json.dumps({"out": str(cfg["out"]), **e.written, "interrupted": True}))
        sys.stdout.write("\n")
        return 128 + int(e.signum)
    except KeyboardInterrupt:  # before the collection started: nothing written
        log.error("collect: interrupted before anything was written to %s", cfg["out"])
        return 128 + int(signal.SIGINT)
    sys.stdout.write(json.dumps({"out": str(cfg["out"]), **written}) + "\n")
    return 0


def _cmd_train_gru(overrides: dict[str, Any]) -> int:
    from trainers.train_gru import train

    cfg = resolve_config("train-gru", overrides)
    result = train(cfg)
    summary = {k: result[k] for k in ("steps", "wall_seconds", "train_loss_final", "best_val_loss")}
    sys.stdout.write(json.dumps({**summary, "heldout": result["heldout_last"]}) + "\n")
    return 0


def _cmd_train_vit(overrides: dict[str, Any]) -> int:
    from trainers.train_vit import train

    summary = train(resolve_config("train-vit", overrides))
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


def _cmd_encode(overrides: dict[str, Any]) -> int:
    from optistate_env.data.encode import encode_dataset

    summary = encode_dataset(resolve_config("encode", overrides))
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


CLOSED_LOOP_DEFAULTS: dict[str, Any] = {
    "estimators": "truth,optistate_kf,linear_kf",  # add "gru" with checkpoint=
    "terrain": "all",
    "seeds": [0, 1],
    "seconds": 30.0,
    "checkpoint": None,  # GRU checkpoint of a gru instance without its own checkpoint=
    "encoder": None,  # ViT checkpoint, for a vision GRU
    "robot": None,
    "feedback": "action",  # what the MPC acts on: action | kf | truth
    "out": "runs/closed_loop",
    "workers": 1,  # trials at once (1: one after another in this process)
    "engine": "local",  # local | ray
    "address": None,  # engine=ray: the cluster (None: RAY_ADDRESS; neither: a local Ray)
    "fresh": False,  # run again the trials out/cache holds
    "progress": True,
}
CLOSED_LOOP_HELP: dict[str, str] = {
    "estimators": "comma-separated estimator instances, name[:label][:key=value]... (truth, "
    "optistate_kf, linear_kf, gru:LABEL:checkpoint=PATH, plugins; docs/estimators.md)",
    "terrain": "a terrain, a comma-separated list, or all",
    "seeds": "seeds, comma-separated (every estimator runs the same ones)",
    "seconds": "seconds per trial",
    "checkpoint": "GRU checkpoint of a gru instance without its own checkpoint= option",
    "encoder": "ViT checkpoint for a vision GRU (the one it was trained with)",
    "robot": "null (the built-in robot), or a path to an MJCF quadruped",
    "feedback": "what the MPC acts on: action (the estimate as the env's action, float32), kf "
    "(the env's own estimator, float64) or truth (docs/study.md)",
    "out": "folder: closed_loop.json, closed_loop.md, closed_loop.png, and cache/ (one JSON a "
    "finished trial: a rerun does only the trials it lacks)",
    "workers": "trials at once (engine=local: 1 runs them one after another in this process, "
    "more in that many processes; engine=ray: Ray tasks in flight, and the CPUs of a local Ray)",
    "engine": "local (this machine) | ray (one Ray task per trial, the same metrics; "
    "docs/scale.md)",
    "address": "engine=ray: the Ray cluster, host:port (null: RAY_ADDRESS; neither: start a "
    "local Ray)",
    "fresh": "run again the trials that out/cache holds",
    "progress": "show a progress bar",
}
CLOSED_LOOP_TYPES: dict[str, Any] = {
    "estimators": str | list[Any],  # a config file's list of names or {name, label, options}
    "terrain": str | list[str],
    "checkpoint": str | None,
    "encoder": str | None,
    "robot": str | None,
    "address": str | None,
}


def _cmd_closed_loop(overrides: dict[str, Any]) -> int:
    from optistate_env.study.closed_loop import run_trials, write_trials

    cfg = resolve_config("closed-loop", overrides)
    seeds = list(cfg["seeds"])
    # run_trials refuses unknown names and bad GRU checkpoints before any trial runs
    out = Path(cfg["out"])
    metrics, rows = run_trials(
        cfg["estimators"], _terrain_list(cfg["terrain"]), seeds, float(cfg["seconds"]),
        cfg["checkpoint"], cfg["encoder"], cfg["robot"], bool(cfg["progress"]),
        feedback=str(cfg["feedback"]), engine=str(cfg["engine"]), workers=int(cfg["workers"]),
        address=cfg["address"], cache=out / "cache", fresh=bool(cfg["fresh"]),
    )  # fmt: skip
    lines = write_trials(out, metrics, rows)
    sys.stdout.write("\n".join(lines) + "\n")
    log.info("wrote %s", out / "closed_loop.json")
    return 0


DAGGER_HELP: dict[str, str] = {
    "out": "run folder: dataset/ (the aggregate), heldout/, round_K/, rounds.json; empty or "
    "missing, or a run to continue with resume=true",
    "rounds": "DAgger rounds (at least 1)",
    "beta": "β of round k is beta**k (round 0: 1, the truth alone): the MPC gets est + β·(truth "
    "− est) per tick, angles wrapped; in [0, 1]",
    "betas": "null, or one β per round in [0, 1] (instead of beta**k)",
    "terrains": "comma-separated terrains, or all",
    "trajectories": "trajectories per terrain and round (at least 2: train-gru validates on "
    "one per terrain)",
    "seconds": "seconds per trajectory (a fall ends it sooner)",
    "command": "the rounds' commands: paper | random | straight",
    "start_pose": "the rounds' start poses: origin | random | [x, y, yaw]",
    "seed": "seed of round 0's trajectories; round k starts at seed + k·trajectories",
    "workers": "collector workers per terrain (engine=ray: trajectories run at once, and the "
    "CPUs of a local Ray)",
    "engine": "local | ray: the collections as optistate collect engine=ray (the same data; "
    "training stays here; not a recorded setting, so a run resumes on either; docs/scale.md)",
    "address": "engine=ray: the Ray cluster, host:port (null: RAY_ADDRESS; neither: start a "
    "local Ray)",
    "recipe": "train-gru settings file (trained with model.variant=no_vision, from scratch "
    "each round)",
    "base": "the GRUs' base filter, which the rounds' envs run (null: the recipe's model.base)",
    "validation": "a dataset that validates every round's GRU (train-gru's data.validation; null: "
    "a split of the round's aggregate)",
    "steps": "training steps per round",
    "eval_every": "steps between validations (on the aggregate's own split) and checkpoints",
    "train_seed": "seed of each round's training",
    "heldout_trajectories": "held-out trajectories per terrain (collected once, KF-fed MPC)",
    "heldout_seconds": "seconds per held-out trajectory",
    "heldout_seed": "seed of the held-out trajectories (apart from every round's seeds)",
    "heldout_start_pose": "held-out start poses: origin | random | [x, y, yaw]",
    "heldout_command": "held-out commands: paper | random | straight",
    "resume": "continue the run in out after its last complete round (same settings)",
    "progress": "show progress bars",
}


def _dagger_settings() -> Spec:
    from optistate_env.study.dagger import DAGGER_DEFAULTS, DAGGER_TYPES

    return _spec("DaggerSettings", DAGGER_DEFAULTS, DAGGER_HELP, DAGGER_TYPES)


def _cmd_dagger(overrides: dict[str, Any]) -> int:
    """Exit status 0; 130 or 143 when interrupted (the complete rounds are kept)."""
    from optistate_env.data.collect import CollectionInterrupted
    from optistate_env.study.dagger import dagger

    cfg = resolve_config("dagger", overrides)
    try:
        doc = dagger(cfg)
    except CollectionInterrupted as e:
        log.error("dagger: interrupted; the complete rounds are kept in %s: run the same "
                  "command with resume=true to continue", cfg["out"])  # fmt: skip
        return 128 + int(e.signum)
    rows = [
        {k: r[k] for k in ("round", "beta", "policy", "falls", "checkpoint")}
        | {"heldout_rmse_mean": r["heldout"]["rmse_mean"]}
        for r in doc["rounds"]
    ]
    sys.stdout.write(json.dumps({"out": str(cfg["out"]), "rounds": rows}) + "\n")
    return 0


def _cmd_reproduce(overrides: dict[str, Any]) -> int:
    from optistate_env.study.reproduce import reproduce

    cfg = resolve_config("reproduce", overrides)
    doc = reproduce(cfg)
    out = Path(cfg["out"])
    sys.stdout.write((out / "report.md").read_text() + "\n")
    log.info("study %s (profile %s): %s", out, doc["profile"], ", ".join(doc["stages"]))
    return 0


LEADERBOARD_DEFAULTS: dict[str, Any] = {
    "suite": "configs/leaderboard",  # the suite folder (suite.yaml + one file a scenario)
    "estimators": "all",
    "out": "runs/leaderboard",
    "workers": 2,
    "scenarios": None,  # a subset, comma-separated
    "seeds": None,  # every scenario's seeds instead of its own (quick runs)
    "duration": None,  # s, the longest scenario (quick runs)
    "checkpoint": None,
    "study": None,  # a finished `optistate reproduce` folder: its learned models join
    "cache": None,
    "fresh": False,
    "plots": True,
    "progress": True,
    "engine": "local",  # local | ray
    "address": None,  # engine=ray: the cluster (None: RAY_ADDRESS; neither: a local Ray)
}
LEADERBOARD_HELP: dict[str, str] = {
    "suite": "the scenario suite: a folder with suite.yaml and one YAML a scenario "
    "(docs/leaderboard.md); relative paths also from the repository root",
    "estimators": "all (every registered estimator and plugin; gru with checkpoint=), or "
    "comma-separated instances name[:label][:key=value]...",
    "out": "folder: leaderboard.md, leaderboard.json, plots/ (results of another suite version "
    "there are refused)",
    "workers": "processes running the scenarios (null: one per CPU); engine=ray: Ray tasks in "
    "flight (and the CPUs of a local Ray)",
    "scenarios": "null (the whole suite) or comma-separated scenario names",
    "seeds": "null (each scenario's own) or comma-separated seeds for every scenario",
    "duration": "null (each scenario's own) or the longest scenario, s",
    "checkpoint": "GRU checkpoint for gru instances without their own checkpoint=",
    "study": "null, or a study folder (optistate reproduce): its learned models that read no "
    "depth join the estimators under their study labels (vision ones are listed as skipped)",
    "cache": "folder of the recorded inputs and results (null: out/cache)",
    "fresh": "re-run what the cache holds",
    "plots": "write plots/ (top-down trajectories, drift over distance, error over time)",
    "progress": "show a progress bar",
    "engine": "local (processes on this machine) | ray (one Ray task per job, the same "
    "results; the cache a folder every node can write; docs/scale.md)",
    "address": "engine=ray: the Ray cluster, host:port (null: RAY_ADDRESS; neither: start a "
    "local Ray)",
}
LEADERBOARD_TYPES: dict[str, Any] = {
    "estimators": str | list[Any],
    "workers": int | None,
    "scenarios": str | list[str] | None,
    "seeds": list[int] | None,
    "duration": float | None,
    "checkpoint": str | None,
    "study": str | None,
    "cache": str | None,
    "address": str | None,
}


def _cmd_leaderboard(overrides: dict[str, Any]) -> int:
    from optistate_env.study.leaderboard import learned_from_study, load_suite, run_leaderboard

    cfg = resolve_config("leaderboard", overrides)
    suite = load_suite(cfg["suite"]).select(cfg["scenarios"], cfg["seeds"], cfg["duration"])
    estimators: Any = cfg["estimators"]
    if cfg["study"]:
        estimators = learned_from_study(cfg["study"], estimators, cfg["checkpoint"])
    run_leaderboard(
        suite, estimators, cfg["out"], workers=cfg["workers"], cache=cfg["cache"],
        checkpoint=cfg["checkpoint"], fresh=cfg["fresh"], progress=cfg["progress"],
        plots=cfg["plots"], settings=cfg, engine=cfg["engine"], address=cfg["address"],
    )  # fmt: skip
    out = Path(cfg["out"])
    sys.stdout.write((out / "leaderboard.md").read_text())
    log.info("wrote %s", out / "leaderboard.json")
    return 0


BENCH_HELP: dict[str, str] = {
    "only": "comma-separated sections (physics,depth,mpc,closed_loop,kf,env,pipeline,vit,gru,"
    "online; soak, endurance and scale run only when named); null: all but those three",
    "endurance.seconds": "simulated seconds per endurance cell (terrain x feedback x robot)",
    "endurance.terrains": "endurance terrains: comma-separated, or all",
    "endurance.feedbacks": "what feeds the MPC in each cell: truth and estimator instances",
    "endurance.robots": "null (the built-in robot) or comma-separated MJCF/URDF paths",
    "endurance.workers": "processes for the cells (null: one per CPU)",
    "endurance.seed": "seed of each cell's first episode (episode k: seed + k)",
    "endurance.episode_seconds": "longest episode; a fall ends one sooner",
    "endurance.pushes": "null, or each push's velocity change in m/s (in [0, 1]; 0.1 s, random "
    "horizontal direction, every 3-5 s)",
    "endurance.cells_dir": "null, or a folder: each cell's JSON written as it ends; a cell "
    "already there with the same settings is taken, not walked again",
}
BENCH_TYPES: dict[str, Any] = {
    "only": str | list[str] | None,
    "endurance.robots": str | None,
    "endurance.workers": int | None,
    "endurance.terrains": str | list[str],
    "endurance.feedbacks": str | list[str],
    "endurance.pushes": float | None,
    "endurance.cells_dir": str | None,
}


def _bench_settings() -> Spec:
    from optistate_env.bench.endurance import ENDURANCE_DEFAULTS

    defaults = {"only": None, "endurance": dict(ENDURANCE_DEFAULTS)}
    return _spec("BenchSettings", defaults, BENCH_HELP, BENCH_TYPES)


def _cmd_bench(overrides: dict[str, Any]) -> int:
    from optistate_env.bench import run_bench

    cfg = resolve_config("bench", overrides)
    only = cfg["only"]
    if isinstance(only, str):
        only = [s for s in only.split(",") if s]
    settings = {"endurance": dict(cfg["endurance"])} if "endurance" in (only or []) else None
    sys.stdout.write(json.dumps(run_bench(only, settings), indent=2) + "\n")
    return 0


# What `optistate collect --help` and `optistate reproduce --help` say about each setting (their
# defaults live in optistate_env/data/collect.py and optistate_env/study/reproduce.py).
COLLECT_HELP: dict[str, str] = {
    "out": "dataset folder",
    "env": "env id: OptiState/Estimation-v0 or OptiState/ClosedLoop-v0",
    "terrains": "comma-separated terrains, or all",
    "trajectories": "trajectories per terrain",
    "seconds": "seconds per trajectory (the episode length)",
    "policy": "optistate_kf | truth | gru (with checkpoint=)",
    "checkpoint": "GRU checkpoint for policy=gru",
    "estimator": "the env's filter, whose x̂ the features store (null: optistate_kf; e.g. "
    "inekf, then policy=inekf feeds its estimate)",
    "beta": "null, or β in [0, 1]: the MPC gets est + β·(truth − est) per tick, angles wrapped "
    "(DAgger's mixture; needs feedback=action, ClosedLoop-v0's default)",
    "feedback": "what the MPC sees: truth | kf | action (null: the env's default)",
    "command": "paper (straight on slippery and incline, random elsewhere) | random | straight",
    "depth": "store depth frames (60 Hz)",
    "baseline": "also run the baseline filter and store its estimate (baseline_state)",
    "workers": "collector workers per terrain (engine=ray: trajectories run at once, and the "
    "CPUs of a local Ray)",
    "frames_per_batch": "frames per collector batch, per worker",
    "engine": "local (collectors on this machine) | ray (one Ray task per trajectory, the same "
    "data; docs/scale.md)",
    "address": "engine=ray: the Ray cluster, host:port (null: RAY_ADDRESS; neither: start a "
    "local Ray)",
    "seed": "seed of the collection (trajectory k of terrain t: seed + 1000·t + k)",
    "start_pose": "origin | random (x, y in ±5 m, yaw from the seed) | [x, y, yaw]",
    "append": "add the target as a new shard to an existing dataset",
    "resume": "collect only the trajectories of the target that the dataset lacks",
    "progress": "show a progress bar",
}
REPRODUCE_HELP: dict[str, str] = {
    "profile": "tiny | quick | paper (data sizes: optistate_env/study/reproduce.py, PROFILES)",
    "out": "study folder: empty, missing, or a study of the same profile and settings (resumed)",
    "seed": "seed of the whole study",
    "engine": "local (this machine) | ray (collect, the three GRU trainings and the closed-loop "
    "trials as Ray tasks, the same report; not part of the study's settings, so a study resumes "
    "on either; docs/scale.md)",
    "address": "engine=ray: the Ray cluster, host:port (null: RAY_ADDRESS; neither: start a "
    "local Ray with a CPU per core)",
}
COLLECT_TYPES: dict[str, Any] = {
    "terrains": str | list[str],
    "checkpoint": str | None,
    "estimator": str | None,
    "beta": float | None,
    "feedback": str | None,
    "address": str | None,
    "_timing": Any,  # internal (set by code, not by users)
    "_on_trajectory": Any,
    "_on_batch": Any,
    "_worker_versions": Any,
}
ENCODE_TYPES: dict[str, Any] = {"dataset": str | None, "checkpoint": str | None}


# A sub-command's (defaults, one-line meaning by dotted key, structured config).
Spec = tuple[dict[str, Any], dict[str, str], type]
# What command_settings returns: (defaults, meanings, optional settings with an example each).
Settings = tuple[dict[str, Any], dict[str, str], dict[str, Any]]


def _spec(name: str, defaults: dict[str, Any], meanings: dict[str, str], types: dict) -> Spec:
    return defaults, meanings, settings_schema(name, defaults, types)


_SIMULATE = _spec("SimulateSettings", SIMULATE_DEFAULTS, SIMULATE_HELP, SIMULATE_TYPES)
_WALK = _spec("WalkSettings", WALK_DEFAULTS, WALK_HELP, WALK_TYPES)
_ROBOT_CHECK = _spec(
    "RobotCheckSettings", ROBOT_CHECK_DEFAULTS, ROBOT_CHECK_HELP, ROBOT_CHECK_TYPES
)
_FIT_NOISE = _spec("FitNoiseSettings", FIT_NOISE_DEFAULTS, FIT_NOISE_HELP, FIT_NOISE_TYPES)
_EVALUATE = _spec("EvaluateSettings", EVALUATE_DEFAULTS, EVALUATE_HELP, EVALUATE_TYPES)
_CLOSED_LOOP = _spec(
    "ClosedLoopSettings", CLOSED_LOOP_DEFAULTS, CLOSED_LOOP_HELP, CLOSED_LOOP_TYPES
)
_IMPORT = _spec("ImportSettings", IMPORT_DEFAULTS, IMPORT_HELP, IMPORT_TYPES)
_EXPORT = _spec("ExportSettings", EXPORT_DEFAULTS, EXPORT_HELP, EXPORT_TYPES)
_LEADERBOARD = _spec(
    "LeaderboardSettings", LEADERBOARD_DEFAULTS, LEADERBOARD_HELP, LEADERBOARD_TYPES
)


def _collect_settings() -> Spec:
    from optistate_env.data.collect import COLLECT_DEFAULTS

    return _spec("CollectSettings", COLLECT_DEFAULTS, COLLECT_HELP, COLLECT_TYPES)


def _reproduce_settings() -> Spec:
    from optistate_env.study.reproduce import REPRODUCE_DEFAULTS

    return _spec("ReproduceSettings", REPRODUCE_DEFAULTS, REPRODUCE_HELP, {"address": str | None})


def _encode_settings() -> Spec:
    from optistate_env.data.encode import ENCODE_DEFAULTS, ENCODE_HELP

    return _spec("EncodeSettings", ENCODE_DEFAULTS, ENCODE_HELP, ENCODE_TYPES)


def _train_gru_settings() -> Spec:
    from trainers.config import GRURecipe
    from trainers.train_gru import DEFAULTS, SETTINGS_HELP

    return DEFAULTS, SETTINGS_HELP, GRURecipe


def _train_vit_settings() -> Spec:
    from trainers.config import ViTRecipe
    from trainers.train_vit import TRAIN_VIT_DEFAULTS, TRAIN_VIT_HELP

    return TRAIN_VIT_DEFAULTS, TRAIN_VIT_HELP, ViTRecipe


# Each sub-command's settings, (defaults, meaning by dotted key, structured config), by a
# function: the defaults of collect, reproduce, encode and the trainers live beside their code
# and are loaded only when asked for.
SETTINGS: dict[str, Callable[[], Spec]] = {
    "simulate": lambda: _SIMULATE,
    "walk": lambda: _WALK,
    "robot-check": lambda: _ROBOT_CHECK,
    "fit-noise": lambda: _FIT_NOISE,
    "evaluate": lambda: _EVALUATE,
    "closed-loop": lambda: _CLOSED_LOOP,
    "leaderboard": lambda: _LEADERBOARD,
    "import": lambda: _IMPORT,
    "export": lambda: _EXPORT,
    "bench": _bench_settings,
    "collect": _collect_settings,
    "reproduce": _reproduce_settings,
    "dagger": _dagger_settings,
    "encode": _encode_settings,
    "train-gru": _train_gru_settings,
    "train-vit": _train_vit_settings,
}


def _spec_of(command: str) -> Spec:
    if command not in SETTINGS:
        raise ValueError(f"unknown sub-command {command!r}: expected one of {list(COMMANDS)}")
    return SETTINGS[command]()


def command_settings(command: str) -> Settings:
    """A sub-command's settings: (defaults, one-line meaning by dotted key, optional settings:
    the numeric ones that may be null, each with an example value of its type).

    Raises:
        ValueError: an unknown sub-command.
    """
    defaults, meanings, schema = _spec_of(command)
    return defaults, meanings, optional_examples(schema)


def command_schema(command: str) -> type:
    """A sub-command's structured config: the dataclass that types its every setting.

    Raises:
        ValueError: an unknown sub-command.
    """
    return _spec_of(command)[2]


def resolve_config(command: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The settings ``optistate <command> key=value ...`` runs with: the defaults, then
    ``config=file.yaml``, then the overrides, merged by OmegaConf and every value checked
    against the command's structured config (:func:`optistate_env.overrides.make_settings`).
    Nothing runs (the docs tests check every documented command line with it).

    Raises:
        ValueError: an unknown sub-command or setting, a value of the wrong type, a missing or
            malformed config file.
    """
    if command == "train-vit":
        from trainers.train_vit import make_config  # its recipe file; also flat keys (lr=...)

        return make_config(overrides)
    if command == "train-gru":
        from trainers.train_gru import make_config as make_gru_config  # its recipe file

        return make_gru_config(overrides)
    return make_settings(command_schema(command), overrides)


def _shown(value: Any) -> str:
    """A default as it would be typed on the command line."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)) and all(not isinstance(v, (list, dict)) for v in value):
        return ",".join(_shown(v) for v in value)
    if isinstance(value, str):
        return value if value else '""'
    return json.dumps(value) if isinstance(value, dict) else str(value)


def settings_help(command: str) -> str:
    """The settings part of ``optistate <command> --help``: every key, its default, its
    meaning."""
    defaults, meanings, _ = command_settings(command)
    rows = [
        (f"  {k}={_shown(v)}", meanings.get(k, ""))
        for k, v in flat_settings(defaults).items()
        if not k.startswith("_")  # internal (set by code, not by users)
    ]
    col = min(max(len(left) for left, _ in rows) + 2, 40)
    lines = [
        "settings, shown as key=default (config=FILE.yaml is merged first, the key=value",
        "settings over it):",
    ]
    for left, meaning in rows:
        wrapped = textwrap.wrap(meaning, width=max(100 - col, 40)) or [""]
        if len(left) + 2 > col:
            lines.append(left)
            lines += [" " * col + w for w in wrapped]
        else:
            lines.append(left.ljust(col) + wrapped[0])
            lines += [" " * col + w for w in wrapped[1:]]
    if command == "train-vit":
        lines.append("a key that only one group has may be given without the group (lr=1e-4)")
    return "\n".join(lines)


class _SettingsHelp(argparse.Action):
    """``-h/--help`` of a sub-command: its usage, then its settings (collected on demand, so
    that ``optistate --help`` imports nothing heavy)."""

    def __init__(self, option_strings: list[str], command: str, **kwargs: Any) -> None:
        self.command = command
        kwargs.setdefault("help", "show the settings of this command, their defaults and meaning")
        kwargs.update(dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0)
        super().__init__(option_strings, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        parser.epilog = settings_help(self.command)
        parser.print_help()
        parser.exit(0)


# Sub-commands: one-line summary and the function that runs it on the parsed overrides.
COMMANDS: dict[str, tuple[str, Callable[[dict[str, Any]], int]]] = {
    "simulate": ("a short simulated run on each terrain, and what it did", _cmd_simulate),
    "walk": ("trot under MPC on each terrain; velocity-tracking RMSE", _cmd_walk),
    "robot-check": ("what the loader made of a robot, and whether it trots", _cmd_robot_check),
    "bench": ("benchmarks, JSON on stdout (only=physics,depth,...)", _cmd_bench),
    "collect": ("run an env with an estimator policy into a dataset on disk", _cmd_collect),
    "reproduce": ("the whole study in one command (profile=tiny|quick|paper)", _cmd_reproduce),
    "dagger": ("closed-loop data aggregation rounds for the GRU estimator", _cmd_dagger),
    "closed-loop": ("estimators feeding the MPC: falls, tracking and errors", _cmd_closed_loop),
    "leaderboard": ("every estimator on the versioned scenario suite", _cmd_leaderboard),
    "fit-noise": ("fit the OptiState KF's Q and R from truth-fed runs", _cmd_fit_noise),
    "evaluate": ("estimators vs truth on each terrain: report.md, metrics.json", _cmd_evaluate),
    "train-vit": ("train the ViT depth autoencoder (dataset=... out=...)", _cmd_train_vit),
    "encode": ("attach depth latents to a dataset (dataset=... checkpoint=...)", _cmd_encode),
    "train-gru": ("train the GRU estimator from a dataset (config=..., key=value)", _cmd_train_gru),
    "import": ("a robot's log (csv or bag) into an imported-log folder", _cmd_import),
    "export": ("a dataset trajectory or imported log as csv or a bag", _cmd_export),
}


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="optistate",
        description="optistate-env: legged-robot state estimation in simulation (OptiState).",
        epilog="optistate COMMAND --help lists the command's settings.",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of a refused input too (also: OPTISTATE_DEBUG=1)",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (summary, _) in COMMANDS.items():
        cmd = sub.add_parser(
            name,
            help=summary,
            description=summary,
            add_help=False,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        cmd.add_argument("-h", "--help", action=_SettingsHelp, command=name)
        cmd.add_argument("overrides", nargs="*", metavar="key=value", help="settings (below)")
    return p


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``optistate`` with ``argv``; returns the exit status (2: refused input)."""
    # TorchRL logs to stdout unless told otherwise; stdout is for results (bench's JSON)
    os.environ.setdefault("TORCHRL_CONSOLE_STREAM", "stderr")
    parser = _build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    if args.command is None:
        parser.print_help()
        return 2
    debug = args.debug or os.environ.get("OPTISTATE_DEBUG", "") not in ("", "0")
    try:
        overrides = parse_overrides(args.overrides)
        return COMMANDS[args.command][1](overrides)
    except (ValueError, OSError) as exc:  # bad input: one line, no traceback
        if debug:
            raise
        log.error("%s", _one_line(exc))
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
