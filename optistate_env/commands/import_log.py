"""``optistate import`` (a robot's log → an imported-log folder), ``optistate export`` (a
recording → the CSV or bag layout) and ``optistate evaluate dataset=LOG`` (every estimator
replayed on an imported log: the tables, evo measures and plots of ``optistate evaluate``).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from optistate_env.estimation.recording import Recording, replay
from optistate_env.estimators import attach_truth, parse_specs
from optistate_env.logs.extrinsics import parse_imu_extrinsics
from optistate_env.logs.format import open_log
from optistate_env.logs.needs import check_estimator
from optistate_env.robots import load_robot_model

__all__ = ["evaluate_log", "export_recording", "import_log"]

log = logging.getLogger(__name__)

FORMATS = ("csv", "bag")


def _robot(path: Any):
    return load_robot_model(None if path in (None, "builtin") else path)


def import_log(cfg: dict[str, Any]) -> dict[str, Any]:
    """Import ``cfg["path"]`` (format ``cfg["format"]``) for ``cfg["robot"]`` into
    ``cfg["out"]`` (``cfg["imu_extrinsics"]``: the log IMU's pose in the trunk frame, or None;
    checked before anything is read); returns the log's meta with ``rows_per_s`` (input rows
    or messages per second of wall time)."""
    fmt = str(cfg["format"])
    if fmt not in FORMATS:
        raise ValueError(f"format: expected one of {list(FORMATS)}, got {fmt!r}")
    for key in ("path", "out"):
        if not cfg.get(key):
            raise ValueError(f"import: {key}= is required")
    robot = _robot(cfg["robot"])
    joints = cfg.get("joints")
    extrinsics = parse_imu_extrinsics(_extrinsics_setting(cfg.get("imu_extrinsics")))
    if isinstance(joints, str):
        joints = [j for j in joints.split(",") if j]
    started = time.perf_counter()
    if fmt == "csv":
        from optistate_env.logs.csvlog import import_csv

        meta = import_csv(
            cfg["path"], robot, cfg["out"], rate=float(cfg["rate"]),
            gt_velocity_frame=str(cfg["gt_velocity_frame"]), joints=joints,
            progress=bool(cfg["progress"]), imu_extrinsics=extrinsics,
        )  # fmt: skip
    else:
        from optistate_env.logs.bag import import_bag

        if not cfg.get("topics"):
            raise ValueError("import format=bag: topics=MAP.yaml is required (docs/logs.md)")
        meta = import_bag(
            cfg["path"], robot, cfg["out"], cfg["topics"], rate=float(cfg["rate"]),
            progress=bool(cfg["progress"]), imu_extrinsics=extrinsics,
        )  # fmt: skip
    seconds = time.perf_counter() - started
    rows = int(meta.get("rows_read", 0))
    meta["rows_per_s"] = rows / seconds if seconds > 0 else float("nan")
    log.info(
        "imported %s: %d ticks at %g Hz from %d %s in %.2f s (%.0f per s); forces: %s",
        cfg["path"], meta["n_ticks"], meta["rate_hz"], rows,
        "rows" if fmt == "csv" else "messages", seconds, meta["rows_per_s"], meta["forces"],
    )  # fmt: skip
    return meta


def export_recording(cfg: dict[str, Any]) -> Path:
    """Write a recording in ``cfg["format"]`` to ``cfg["out"]``: trajectory ``cfg["traj"]`` of
    the dataset ``cfg["dataset"]``, or an imported log."""
    from optistate_env.logs.format import is_log

    fmt = str(cfg["format"])
    if fmt not in FORMATS:
        raise ValueError(f"format: expected one of {list(FORMATS)}, got {fmt!r}")
    src = cfg.get("dataset")
    if not src or not cfg.get("out"):
        raise ValueError("export: dataset= and out= are required")
    if is_log(src):
        lg = open_log(src)
        rec, robot_path = lg.recording(), lg.meta.get("robot")
    else:
        from optistate_env.data.dataset import open_dataset

        ds = open_dataset(src)
        rec = ds.recording(int(cfg["traj"]))
        robot_path = (ds.meta["settings"].get(rec.meta["settings_key"]) or {}).get("robot")
    robot = _robot(cfg.get("robot") if cfg.get("robot") not in (None, "builtin") else robot_path)
    if fmt == "csv":
        from optistate_env.logs.csvlog import export_csv

        return export_csv(rec, robot, cfg["out"])
    from optistate_env.logs.bag import export_bag

    return export_bag(rec, robot, cfg["out"], version=int(cfg.get("ros", 2)))


def _plot_estimates(out: Path, rec: Recording, estimates: dict[str, np.ndarray], name: str) -> str:
    from optistate_env.conventions import STATE_NAMES
    from optistate_env.plotting import pyplot

    plt = pyplot()
    t = rec["time"]
    fig, axes = plt.subplots(4, 3, figsize=(13, 10), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        for label, x in estimates.items():
            ax.plot(t, x[:, j], lw=0.8, label=label)
        ax.set_title(STATE_NAMES[j], fontsize=9)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"estimates, {name} (no ground truth)")
    fig.tight_layout()
    file = f"estimates_{name}.png"
    fig.savefig(out / file, dpi=90)
    plt.close(fig)
    return file


def _log_section(meta: dict[str, Any]) -> list[str]:
    lines = ["## The imported log", ""]
    lines.append(
        f"`{meta.get('name')}`: {meta['n_ticks']} ticks at {meta['rate_hz']:g} Hz "
        f"({meta['duration_s']:.1f} s), robot `{meta['robot']}`, forces: `{meta['forces']}`."
    )
    lines += ["", "What the log lacks, and what stands in:", ""]
    lines += [f"- {k}: {v}" for k, v in meta.get("lacks", {}).items()]
    lines += [f"- substituted {k}: {v}" for k, v in meta.get("substitutions", {}).items()]
    return [*lines, ""]


def evaluate_log(cfg: dict[str, Any]) -> dict[str, Any]:
    """Replay ``cfg["estimators"]`` on the imported log ``cfg["dataset"]``; writes
    ``report.md``, ``metrics.json`` and the plots to ``cfg["out"]`` (with ground truth: the
    tables and evo measures of ``optistate evaluate``'s offline part; without: the estimates
    and plots, the metrics skipped and the report says why)."""
    from optistate_env.study.evaluate import offline_metrics, plot_estimates, write_report

    lg = open_log(cfg["dataset"])
    specs = parse_specs(cfg["estimators"])
    for spec in specs:
        check_estimator(spec, lg.meta)
    robot_path = cfg.get("robot")
    robot = _robot(lg.meta["robot"] if robot_path in (None, "builtin") else robot_path)
    rec = lg.recording()
    name = lg.name
    out = Path(cfg["out"])
    out.mkdir(parents=True, exist_ok=True)
    config = {k: v for k, v in cfg.items() if not k.startswith("_")}
    if lg.has_truth:
        offline, estimates = offline_metrics(robot, {name: rec}, specs)
        metrics: dict[str, Any] = {"offline": offline}
        plots = [plot_estimates(out, {name: rec}, estimates, name)] if cfg["plots"] else []
    else:
        estimates = {}
        for spec in specs:
            est = spec.make(robot)
            attach_truth(est, iter(rec["true_state"]).__next__)
            estimates[spec.label] = {name: replay(rec, est, x0_from_truth=False)}
        why = lg.meta["lacks"]["ground_truth"]
        metrics = {"offline": {}, "metrics_skipped": why}
        plots = []
        if cfg["plots"]:
            plots = [_plot_estimates(out, rec, {k: v[name] for k, v in estimates.items()}, name)]
    np.savez_compressed(
        out / "estimates.npz", time=rec["time"], **{k: v[name] for k, v in estimates.items()}
    )
    metrics["log"] = {k: lg.meta[k] for k in ("name", "n_ticks", "rate_hz", "forces", "lacks",
                                               "substitutions", "robot")}  # fmt: skip
    write_report(out, metrics, config, plots)
    report = (out / "report.md").read_text().splitlines()
    extra = _log_section(lg.meta)
    if not lg.has_truth:
        extra += [
            "**Metrics skipped**: " + metrics["metrics_skipped"] + ". The estimates are in "
            "`estimates.npz` and the plots; each estimator started at its own default state.",
            "",
        ]
    (out / "report.md").write_text("\n".join([*report[:2], *extra, *report[2:]]) + "\n")
    (out / "metrics.json").write_text(json.dumps(metrics | {"config": config}, indent=1))
    return metrics


def _extrinsics_setting(value: Any) -> Any:
    """The command's ``imu_extrinsics`` group as :func:`parse_imu_extrinsics` takes it: None when
    neither key is set, the identity rotation when only the translation is."""
    if not isinstance(value, dict) or set(value) - {"quat_xyzw", "translation"}:
        return value  # refused there, with the reason
    quat, translation = value.get("quat_xyzw"), value.get("translation")
    if quat is None and translation is None:
        return None
    return {"quat_xyzw": [0.0, 0.0, 0.0, 1.0] if quat is None else quat,
            "translation": [0.0, 0.0, 0.0] if translation is None else translation}  # fmt: skip
