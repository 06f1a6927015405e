"""Measure ``optistate import`` on a long synthetic log: CSV rows (or bag messages) per second
and the peak memory (a one-hour log at 200 Hz is 720,000 sensor rows and as many truth rows).

    python scripts/bench_log_import.py --seconds 3600 --rate 200
    python scripts/bench_log_import.py --format bag --ros 2 --seconds 120 --rate 200

Prints one JSON line: rows (sensor and truth rows together, or the bag's messages: IMU, joint
states, contacts and odometry), wall and CPU seconds of the import (the command's start
included), rows per second of each (the CPU figure is the one to compare on a busy machine),
the log's size on disk and the process's peak resident memory. A bag is written with
``optistate_env.logs.bag.export_bag`` (standard message types, rosbags' serialisers) before the
clock starts.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from optistate_env.cli import main


def write_log(folder: Path, seconds: float, rate: float, seed: int = 0) -> int:
    """A standing-and-swaying robot's log in the benchmark layout; returns its rows."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    folder.mkdir(parents=True, exist_ok=True)
    block = 100_000
    for name in ("sensor_data.csv", "groundtruth.csv"):
        (folder / name).unlink(missing_ok=True)
    for start in range(0, n, block):
        m = min(block, n - start)
        t = (start + np.arange(m)) / rate
        sensor = np.zeros((m, 35))
        sensor[:, 0] = t
        sensor[:, 1:4] = 0.05 * rng.standard_normal((m, 3))
        sensor[:, 4:7] = [0.0, 0.0, 9.81] + 0.3 * rng.standard_normal((m, 3))
        sensor[:, 7:19] = np.tile([0.0, 0.8, -1.6], 4) + 0.05 * np.sin(t)[:, None]
        sensor[:, 19:31] = 0.05 * np.cos(t)[:, None]
        sensor[:, 31:35] = (np.floor(t * 4) % 2 == 0)[:, None] * [1, 0, 0, 1] + (
            np.floor(t * 4) % 2 == 1
        )[:, None] * [0, 1, 1, 0]
        truth = np.zeros((m, 11))
        truth[:, 0] = t
        truth[:, 1] = 0.3 * t
        truth[:, 3] = 0.28
        truth[:, 7] = 1.0
        truth[:, 8] = 0.3
        for name, rows in (("sensor_data.csv", sensor), ("groundtruth.csv", truth)):
            pd.DataFrame(rows).to_csv(
                folder / name, mode="a", header=False, index=False, float_format="%.9g"
            )
    return 2 * n


def write_bag(path: Path, seconds: float, rate: float, version: int, seed: int = 0) -> int:
    """The same standing-and-swaying robot as :func:`write_log`, as a bag of ROS ``version``
    (IMU with its orientation, joint states with efforts, contacts, odometry); returns its
    messages."""
    from optistate_env.estimation.recording import RECORDING_COLUMNS, Recording
    from optistate_env.logs.bag import export_bag
    from optistate_env.robots import load_robot_model

    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = np.arange(n) / rate
    cols = {k: np.zeros((n, *shape)) for k, shape in RECORDING_COLUMNS.items()}
    cols["time"] = t
    cols["imu_time"] = t
    cols["imu_quat_wxyz"][:, 0] = 1.0
    cols["gyro_b"] = 0.05 * rng.standard_normal((n, 3))
    cols["accel_b"] = [0.0, 0.0, 9.81] + 0.3 * rng.standard_normal((n, 3))
    cols["joint_pos"] = np.tile([0.0, 0.8, -1.6], 4) + 0.05 * np.sin(t)[:, None]
    cols["joint_vel"] = 0.05 * np.cos(t)[:, None] * np.ones(12)
    phase = np.floor(t * 4) % 2 == 0
    cols["contact"] = np.where(phase[:, None], [1.0, 0, 0, 1], [0.0, 1, 1, 0])
    cols["true_state"][:, 3] = 0.3 * t
    cols["true_state"][:, 5] = 0.28
    cols["true_state"][:, 9] = 0.3
    torques = 2.0 * np.sin(t)[:, None] * np.ones(12)
    path.parent.mkdir(parents=True, exist_ok=True)
    export_bag(Recording(cols), load_robot_model(), path, version=version, torques=torques)
    return 4 * n


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main_(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3600.0)
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--format", choices=("csv", "bag"), default="csv")
    p.add_argument("--ros", type=int, choices=(1, 2), default=2, help="the bag's ROS version")
    p.add_argument("--dir", type=Path, default=None)
    a = p.parse_args(argv)
    root = a.dir or Path(tempfile.mkdtemp())
    args = ["import", f"out={root / 'log'}", "progress=false"]
    if a.format == "csv":
        rows = write_log(root / "csv", a.seconds, a.rate)
        src = root / "csv"
        args.append(f"path={src}")
    else:
        import yaml

        from optistate_env.logs.bag import default_topic_map

        src = root / ("log.bag" if a.ros == 1 else "bag")
        rows = write_bag(src, a.seconds, a.rate, a.ros)
        (root / "topics.yaml").write_text(yaml.safe_dump(default_topic_map()))
        args += ["format=bag", f"path={src}", f"topics={root / 'topics.yaml'}"]
    size = _size(src)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    status = main(args)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({
        "status": status, "rows": rows, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "rows_per_s": round(rows / wall), "rows_per_cpu_s": round(rows / cpu),
        "format": a.format if a.format == "csv" else f"rosbag{a.ros}",
        "size_mb": round(size / 1e6, 1),
        "peak_rss_mb_before": round(before / 1024), "peak_rss_mb": round(peak / 1024),
    }))  # fmt: skip


if __name__ == "__main__":
    main_()
