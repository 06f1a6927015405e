"""Measure ``optistate import format=csv`` on a long synthetic log: CSV rows per second and the
peak memory (a one-hour log at 200 Hz is 720,000 sensor rows and as many truth rows).

    python scripts/bench_log_import.py --seconds 3600 --rate 200

Prints one JSON line: rows, wall seconds, rows per second (sensor and truth rows together),
the CSV size and the process's peak resident memory.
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


def main_(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3600.0)
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--dir", type=Path, default=None)
    a = p.parse_args(argv)
    root = a.dir or Path(tempfile.mkdtemp())
    rows = write_log(root / "csv", a.seconds, a.rate)
    size = sum(f.stat().st_size for f in (root / "csv").iterdir())
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    status = main(["import", f"path={root / 'csv'}", f"out={root / 'log'}", "progress=false"])
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({
        "status": status, "rows": rows, "wall_s": round(wall, 2),
        "rows_per_s": round(rows / wall), "csv_mb": round(size / 1e6, 1),
        "peak_rss_mb_before": round(before / 1024), "peak_rss_mb": round(peak / 1024),
    }))  # fmt: skip


if __name__ == "__main__":
    main_()
