"""The ``optistate`` command line: sub-commands taking ``key=value`` overrides.

``optistate simulate``   a short simulated run on each terrain, and what it did
``optistate walk``       trot under the MPC on each terrain, velocity-tracking RMSE per terrain
``optistate bench``      benchmarks, JSON on stdout
``optistate fit-noise``  fit the OptiState KF's Q and R from truth-fed logged runs
``optistate evaluate``   every estimator on every terrain: RMSE tables (report.md, metrics.json)
``optistate collect``    TorchRL collectors run an env with a policy into a dataset on disk
``optistate train-gru``  train the GRU estimator (trainers/train_gru.py, configs/train_gru.yaml)
``optistate train-vit``  train the ViT depth autoencoder on a dataset's depth frames
``optistate encode``     attach a trained encoder's latents to every frame of a dataset
``optistate closed-loop`` /
``reproduce``            the study's stages (they arrive with the later milestones; until then
                         they say so and exit with status 2)
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.overrides import apply_overrides, parse_overrides, with_config_file

__all__ = ["main"]

log = logging.getLogger("optistate")

# Sub-commands that belong to later milestones, and what each will do.
_PLANNED: dict[str, str] = {}

SIMULATE_DEFAULTS: dict[str, Any] = {
    "terrain": "all",  # a terrain name, or "all"
    "robot": "builtin",  # or a path to an MJCF quadruped
    "seconds": 3.0,
    "seed": 0,
    "depth": True,
    "out": None,  # folder for simulate.json (optional)
}


def _with_config_file(defaults: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Merge ``config=path.yaml`` (if given) over the defaults, then the other overrides."""
    return with_config_file(defaults, overrides)


def _report(lines: list[str], cfg: dict[str, Any], rows: list[dict], name: str) -> int:
    """Print the table, write ``{out}/{name}`` when ``out`` is set; exit 1 if any run fell."""
    sys.stdout.write("\n".join(lines) + "\n")
    if cfg["out"]:
        out = Path(cfg["out"])
        out.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(json.dumps({"config": cfg, "runs": rows}, indent=2))
        log.info("wrote %s", out / name)
    return 1 if any(r["fell"] for r in rows) else 0


def _cmd_simulate(overrides: dict[str, Any]) -> int:
    from tqdm import tqdm

    from optistate_env.control.pd import JointPD
    from optistate_env.robots import load_robot
    from optistate_env.sim import TERRAINS, World

    cfg = _with_config_file(SIMULATE_DEFAULTS, overrides)
    terrains = list(TERRAINS) if cfg["terrain"] == "all" else [cfg["terrain"]]
    seconds = float(cfg["seconds"])
    if not 0 < seconds <= 3600:
        raise ValueError(f"seconds: expected a number in (0, 3600], got {seconds}")
    robot = load_robot(cfg["robot"])
    rows = []
    for terrain in tqdm(terrains, desc="simulate", unit="terrain", file=sys.stderr):
        world = World(robot=robot, terrain=terrain, seed=int(cfg["seed"]))
        pd = JointPD(60.0, 2.0, robot.torque_limit)
        steps = round(seconds / world.dt)
        tick = round(0.005 / world.dt)  # sensors at the estimator rate (200 Hz)
        frame_every = 1.0 / world.config.depth.rate_hz
        next_frame, frames, valid, reads, heights, tilts = 0.0, 0, [], 0, [], []
        t0 = time.perf_counter()
        fell = False
        for k in range(steps):
            q, dq = world.joint_state()
            world.step(pd(robot.stand_pose, q, dq))
            if k % tick == tick - 1:
                world.read_sensors()
                reads += 1
                x = world.true_state()
                heights.append(x[5] - world.terrain.height(x[3], x[4]))
                tilts.append(float(np.max(np.abs(x[:2]))))
                fell = fell or world.fallen()
            if cfg["depth"] and world.time >= next_frame:
                img = world.render_depth()
                valid.append(float(np.mean(img > 0)))
                frames += 1
                next_frame += frame_every
        wall = time.perf_counter() - t0
        rows.append(
            {
                "terrain": terrain,
                "friction": world.terrain.config.friction,
                "sim_seconds": world.time,
                "wall_seconds": wall,
                "real_time_factor": world.time / wall,
                "physics_steps": steps,
                "sensor_reads": reads,
                "depth_frames": frames,
                "depth_backend": world.camera.backend if cfg["depth"] else None,
                "depth_valid_fraction": float(np.mean(valid)) if valid else None,
                "mean_height_m": float(np.mean(heights)),
                "max_tilt_rad": float(np.max(tilts)),
                "fell": bool(fell),
            }
        )
        world.close()
    lines = [
        f"robot {robot.name} ({robot.mass:.2f} kg), standing under joint PD for {seconds:g} s "
        "per terrain, sensors at 200 Hz, depth at 60 Hz:",
        f"{'terrain':<9} {'mu':>5} {'steps':>6} {'RTF':>6} {'height':>7} {'tilt':>6} "
        f"{'frames':>6} {'valid':>6} fell",
    ]
    for r in rows:
        valid_s = (
            f"{r['depth_valid_fraction']:.2f}" if r["depth_valid_fraction"] is not None else "-"
        )
        lines.append(
            f"{r['terrain']:<9} {r['friction']:5.2f} {r['physics_steps']:6d} "
            f"{r['real_time_factor']:6.1f} {r['mean_height_m']:7.3f} {r['max_tilt_rad']:6.3f} "
            f"{r['depth_frames']:6d} {valid_s:>6} {r['fell']}"
        )
    return _report(lines, cfg, rows, "simulate.json")


WALK_DEFAULTS: dict[str, Any] = {
    "terrain": "all",  # a terrain name, or "all"
    "robot": "builtin",
    "seconds": 30.0,
    "seed": 0,
    "command": "random",  # random | straight | [vx, vy, yaw_rate]
    "out": None,  # folder for walk.json (optional)
}


def _cmd_walk(overrides: dict[str, Any]) -> int:
    from tqdm import tqdm

    from optistate_env.control.trial import run_walk
    from optistate_env.robots import load_robot
    from optistate_env.sim import TERRAINS
    from optistate_env.sim.commands import CommandConfig

    cfg = _with_config_file(WALK_DEFAULTS, overrides)
    terrains = list(TERRAINS) if cfg["terrain"] == "all" else [cfg["terrain"]]
    if isinstance(cfg["command"], list):
        command = CommandConfig(mode="fixed", fixed=tuple(float(v) for v in cfg["command"]))
    else:
        command = CommandConfig(mode=str(cfg["command"]))
    robot = load_robot(cfg["robot"])
    rows = []
    for terrain in tqdm(terrains, desc="walk", unit="terrain", file=sys.stderr):
        r = run_walk(
            robot, terrain, seconds=float(cfg["seconds"]), command=command, seed=int(cfg["seed"])
        )
        rows.append(r.as_dict())
    lines = [
        f"robot {robot.name}, trot under convex MPC fed by ground truth, {command.mode} "
        f"commands, seed {cfg['seed']}:",
        f"{'terrain':<9} {'time':>6} {'fell':>5} {'vx_rmse':>8} {'vy_rmse':>8} {'wz_rmse':>8} "
        f"{'tilt':>6} {'dist':>6} {'fallbk':>6} {'RTF':>5}",
    ]
    for r in rows:
        lines.append(
            f"{r['terrain']:<9} {r['seconds']:6.1f} {r['fell']!s:>5} {r['vel_rmse'][0]:8.3f} "
            f"{r['vel_rmse'][1]:8.3f} {r['vel_rmse'][2]:8.3f} {r['max_tilt']:6.3f} "
            f"{r['distance']:6.2f} {r['mpc_fallbacks']:6d} {r['seconds'] / r['wall_seconds']:5.2f}"
        )
    return _report(lines, cfg, rows, "walk.json")


FIT_NOISE_DEFAULTS: dict[str, Any] = {
    "robot": "builtin",
    "logs": None,  # comma-separated run-log files (.npz); None: record fresh truth-fed runs
    "terrain": "all",
    "seconds": 30.0,
    "seed": 100,  # fitting seeds are kept apart from the evaluation seeds (0, 1, ...)
    "out": "runs/noise",  # folder: noise_optistate_kf.json, fit.json, the logs recorded
}


def _terrain_list(value: Any) -> list[str]:
    from optistate_env.sim.terrain import terrain_list

    return terrain_list(value)


def _cmd_fit_noise(overrides: dict[str, Any]) -> int:
    from optistate_env.estimation.evaluate import record_runs
    from optistate_env.estimation.fit import fit_noise, innovation_stats
    from optistate_env.estimation.noise import STATE_NAMES
    from optistate_env.estimation.runlog import RunLog
    from optistate_env.robots import load_robot

    cfg = _with_config_file(FIT_NOISE_DEFAULTS, overrides)
    robot = load_robot(cfg["robot"])
    out = Path(cfg["out"])
    if cfg["logs"]:
        logs = [RunLog.load(p) for p in str(cfg["logs"]).split(",") if p]
    else:
        runs = record_runs(
            robot, _terrain_list(cfg["terrain"]), float(cfg["seconds"]), int(cfg["seed"])
        )
        for terrain, run in runs.items():
            run.save(out / f"log_{terrain}_seed{cfg['seed']}.npz")
        logs = list(runs.values())
    noise = fit_noise(robot, logs)
    path = noise.save(out / "noise_optistate_kf.json")
    stats = []
    for run in logs:
        nis, rmse = innovation_stats(robot, run, noise)
        rmse_named = dict(zip(STATE_NAMES, rmse.tolist(), strict=True))
        stats.append({"run": run.meta, "mean_nis": nis, "rmse": rmse_named})
    (out / "fit.json").write_text(json.dumps({"config": cfg, "innovations": stats}, indent=1))
    lines = [
        f"fitted Q, R from {len(logs)} run(s) -> {path}",
        "mean NIS per block (consistent filter: orientation 3, height 1, gyro 3, velocity 3):",
    ]
    for s in stats:
        nis = ", ".join(f"{k} {v:.2f}" for k, v in s["mean_nis"].items())
        lines.append(f"  {s['run'].get('terrain')}: {nis}")
    lines.append(
        f"use it with KFConfig(noise={str(path)!r}); the shipped default is "
        "optistate_env/data/noise_optistate_kf.json"
    )
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


EVALUATE_DEFAULTS: dict[str, Any] = {
    "robot": "builtin",
    "terrain": "all",
    "estimators": "optistate_kf,linear_kf",
    "seconds": 30.0,
    "seed": 0,
    "closed_loop": True,  # also run each estimator feeding the MPC
    "plots": True,
    "out": "runs/evaluate",
    # Held-out mode: a dataset and GRU checkpoints "name=path,name=path" (or one path); then
    # the KF, the baseline and every checkpoint are scored on the held-out trajectories.
    "dataset": None,
    "checkpoints": None,
    "split_seed": 0,
}


def _cmd_evaluate_heldout(cfg: dict[str, Any]) -> int:
    from optistate_env.study.heldout import evaluate_heldout
    from optistate_env.study.report import write_heldout_report

    ckpts: dict[str, str] = {}
    for i, item in enumerate(s for s in str(cfg["checkpoints"] or "").split(",") if s):
        name, _, path = item.rpartition("=")
        ckpts[name or f"gru_{i}"] = path
    out = Path(cfg["out"])
    metrics = evaluate_heldout(cfg["dataset"], ckpts, out, seed=int(cfg["split_seed"]))
    write_heldout_report(out, metrics, cfg)
    sys.stdout.write((out / "report.md").read_text() + "\n")
    log.info("wrote %s and %s", out / "report.md", out / "metrics.json")
    return 0


def _cmd_evaluate(overrides: dict[str, Any]) -> int:
    from tqdm import tqdm

    from optistate_env.control.trial import run_walk
    from optistate_env.estimation.evaluate import (
        ESTIMATORS,
        offline_metrics,
        paper_command,
        plot_estimates,
        record_runs,
        write_report,
    )
    from optistate_env.estimation.noise import STATE_NAMES
    from optistate_env.robots import load_robot

    cfg = _with_config_file(EVALUATE_DEFAULTS, overrides)
    if cfg["dataset"]:
        return _cmd_evaluate_heldout(cfg)
    terrains = _terrain_list(cfg["terrain"])
    names = [e for e in str(cfg["estimators"]).split(",") if e]
    unknown = [e for e in names if e not in ESTIMATORS]
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}: expected some of {list(ESTIMATORS)}")
    robot = load_robot(cfg["robot"])
    out = Path(cfg["out"])
    seconds, seed = float(cfg["seconds"]), int(cfg["seed"])
    logs = record_runs(robot, terrains, seconds, seed)
    offline, estimates = offline_metrics(robot, logs, names)
    metrics: dict[str, Any] = {"offline": offline}
    if cfg["closed_loop"]:
        cl: dict[str, Any] = {}
        jobs = [(e, t) for e in names for t in terrains]
        for est_name, terrain in tqdm(jobs, desc="closed loop", unit="run", file=sys.stderr):
            r = run_walk(
                robot,
                terrain,
                seconds=seconds,
                command=paper_command(terrain),
                seed=seed,
                estimator=ESTIMATORS[est_name](robot),
            )
            est = dict(zip(STATE_NAMES, r.est_rmse or [float("nan")] * 12, strict=False))
            est["mean"] = float(np.mean(list(est.values())))
            cl.setdefault(est_name, {})[terrain] = {
                "fell": r.fell,
                "seconds": r.seconds,
                "vel_rmse": list(r.vel_rmse),
                "est_rmse": est,
                "rejected": r.rejected,
                "mpc_fallbacks": r.mpc_fallbacks,
            }
        metrics["closed_loop"] = cl
    plots = []
    if cfg["plots"]:
        out.mkdir(parents=True, exist_ok=True)
        plots = [plot_estimates(out, logs, estimates, t) for t in terrains]
    write_report(out, metrics, cfg, plots)
    sys.stdout.write((out / "report.md").read_text() + "\n")
    log.info("wrote %s and %s", out / "report.md", out / "metrics.json")
    fell = any(m["fell"] for d in metrics.get("closed_loop", {}).values() for m in d.values())
    return 1 if fell else 0


def _cmd_collect(overrides: dict[str, Any]) -> int:
    from optistate_env.data.collect import COLLECT_DEFAULTS, collect

    cfg = _with_config_file(COLLECT_DEFAULTS, overrides)
    written = collect(cfg)
    sys.stdout.write(json.dumps({"out": str(cfg["out"]), **written}) + "\n")
    return 0


def _cmd_train_gru(overrides: dict[str, Any]) -> int:
    from trainers.train_gru import DEFAULTS, train

    cfg = _with_config_file(DEFAULTS, overrides)
    result = train(cfg)
    summary = {k: result[k] for k in ("steps", "wall_seconds", "train_loss_final", "best_val_loss")}
    sys.stdout.write(json.dumps({**summary, "heldout": result["heldout_last"]}) + "\n")
    return 0


def _cmd_train_vit(overrides: dict[str, Any]) -> int:
    from trainers.train_vit import make_config, train

    summary = train(make_config(overrides))
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


def _cmd_encode(overrides: dict[str, Any]) -> int:
    from optistate_env.perception.encode import ENCODE_DEFAULTS, encode_dataset

    summary = encode_dataset(_with_config_file(ENCODE_DEFAULTS, overrides))
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


CLOSED_LOOP_DEFAULTS: dict[str, Any] = {
    "estimators": "truth,optistate_kf,linear_kf",  # add "learned" with checkpoint=
    "terrain": "all",
    "seeds": "0,1",
    "seconds": 30.0,
    "checkpoint": None,  # GRU checkpoint for the learned estimator
    "encoder": None,  # ViT checkpoint, for a vision GRU
    "robot": None,
    "out": "runs/closed_loop",
}


def _cmd_closed_loop(overrides: dict[str, Any]) -> int:
    from optistate_env.study.closed_loop import run_trials, write_trials

    cfg = _with_config_file(CLOSED_LOOP_DEFAULTS, overrides)
    seeds = [int(s) for s in str(cfg["seeds"]).split(",") if s != ""]
    estimators = [e for e in str(cfg["estimators"]).split(",") if e]
    metrics, rows = run_trials(
        estimators, _terrain_list(cfg["terrain"]), seeds, float(cfg["seconds"]),
        cfg["checkpoint"], cfg["encoder"], cfg["robot"],
    )  # fmt: skip
    lines = write_trials(Path(cfg["out"]), metrics, rows)
    sys.stdout.write("\n".join(lines) + "\n")
    log.info("wrote %s", Path(cfg["out"]) / "closed_loop.json")
    return 0


def _cmd_reproduce(overrides: dict[str, Any]) -> int:
    from optistate_env.study.reproduce import REPRODUCE_DEFAULTS, reproduce

    cfg = _with_config_file(REPRODUCE_DEFAULTS, overrides)
    doc = reproduce(cfg)
    out = Path(cfg["out"])
    sys.stdout.write((out / "report.md").read_text() + "\n")
    log.info("study %s (profile %s): %s", out, doc["profile"], ", ".join(doc["stages"]))
    return 0


BENCH_DEFAULTS: dict[str, Any] = {"only": None}


def _cmd_bench(overrides: dict[str, Any]) -> int:
    from optistate_env.bench import run_bench

    cfg = apply_overrides(BENCH_DEFAULTS, overrides)
    only = cfg["only"]
    if isinstance(only, str):
        only = [s for s in only.split(",") if s]
    sys.stdout.write(json.dumps(run_bench(only), indent=2) + "\n")
    return 0


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="optistate",
        description="optistate-env: legged-robot state estimation in simulation (OptiState).",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.add_parser("simulate", help="a short simulated run on each terrain, and what it did")
    sub.add_parser("walk", help="trot under MPC on each terrain; velocity-tracking RMSE")
    sub.add_parser("bench", help="benchmarks, JSON on stdout (only=physics,depth,...)")
    sub.add_parser("collect", help="run an env with an estimator policy into a dataset on disk")
    sub.add_parser("reproduce", help="the whole study in one command (profile=tiny|quick|paper)")
    sub.add_parser("closed-loop", help="estimators feeding the MPC: falls, tracking and errors")
    sub.add_parser("fit-noise", help="fit the OptiState KF's Q and R from truth-fed runs")
    sub.add_parser("evaluate", help="estimators vs truth on each terrain: report.md, metrics.json")
    sub.add_parser("train-vit", help="train the ViT depth autoencoder (dataset=... out=...)")
    sub.add_parser("encode", help="attach depth latents to a dataset (dataset=... checkpoint=...)")
    sub.add_parser(
        "train-gru", help="train the GRU estimator from a dataset (config=..., key=value)"
    )
    for name, what in _PLANNED.items():
        sub.add_parser(name, help=what)
    for action in sub.choices.values():
        action.add_argument("overrides", nargs="*", metavar="key=value")
    return p


def main(argv: Sequence[str] | None = None) -> int:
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
    try:
        overrides = parse_overrides(args.overrides)
        if args.command == "simulate":
            return _cmd_simulate(overrides)
        if args.command == "bench":
            return _cmd_bench(overrides)
        if args.command == "walk":
            return _cmd_walk(overrides)
        if args.command == "collect":
            return _cmd_collect(overrides)
        if args.command == "reproduce":
            return _cmd_reproduce(overrides)
        if args.command == "closed-loop":
            return _cmd_closed_loop(overrides)
        if args.command == "fit-noise":
            return _cmd_fit_noise(overrides)
        if args.command == "evaluate":
            return _cmd_evaluate(overrides)
        if args.command == "train-vit":
            return _cmd_train_vit(overrides)
        if args.command == "encode":
            return _cmd_encode(overrides)
        if args.command == "train-gru":
            return _cmd_train_gru(overrides)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    log.error(
        "'optistate %s' (%s) is not available yet in this version: it arrives with a later "
        "milestone (see README, 'Status').",
        args.command,
        _PLANNED[args.command],
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
