"""``optistate import``, ``optistate export`` and ``optistate evaluate dataset=LOG``."""

from __future__ import annotations

import json

import numpy as np

from optistate_env.cli import main
from optistate_env.logs import is_log, open_log
from optistate_env.logs.csvlog import SENSOR_FILE, TRUTH_FILE, export_csv


def test_import_then_evaluate(tmp_path, sim_recording, robot_model, capsys):
    export_csv(sim_recording, robot_model, tmp_path / "csv")
    assert main(["import", "format=csv", f"path={tmp_path / 'csv'}", "robot=builtin",
                 f"out={tmp_path / 'log'}", "progress=false"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["n_ticks"] == len(sim_recording) and summary["forces"] == "static_split"
    assert summary["rows_read"] == 2 * len(sim_recording) and summary["rows_per_s"] > 0
    assert is_log(tmp_path / "log")
    out = tmp_path / "eval"
    assert main(["evaluate", f"dataset={tmp_path / 'log'}", "estimators=optistate_kf,inekf",
                 f"out={out}", "plots=true"]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    name = open_log(tmp_path / "log").name
    for label in ("optistate_kf", "inekf"):
        m = metrics["offline"][label][name]
        assert np.isfinite([m["mean"], m["ate_m"], m["ate_aligned_m"]]).all()
    report = (out / "report.md").read_text()
    assert "ate_m" in report and "static_split" in report and "attitude filter" in report
    assert (out / f"estimates_{name}.png").is_file()


def test_a_log_without_truth_evaluates_with_the_metrics_skipped(tmp_path, sim_recording,
                                                                robot_model):  # fmt: skip
    export_csv(sim_recording, robot_model, tmp_path / "csv")
    (tmp_path / "csv" / TRUTH_FILE).unlink()
    assert main(["import", f"path={tmp_path / 'csv' / SENSOR_FILE}", f"out={tmp_path / 'log'}",
                 "progress=false"]) == 0  # fmt: skip
    out = tmp_path / "eval"
    assert main(["evaluate", f"dataset={tmp_path / 'log'}", "estimators=inekf,linear_kf",
                 f"out={out}"]) == 0  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["offline"] == {} and "no ground truth" in metrics["metrics_skipped"]
    assert "Metrics skipped" in (out / "report.md").read_text()
    est = np.load(out / "estimates.npz")
    assert est["inekf"].shape == (len(sim_recording), 12) and np.isfinite(est["inekf"]).all()
    # the truth cannot be replayed on a log without one: refused with the reason
    assert main(["evaluate", f"dataset={tmp_path / 'log'}", "estimators=truth",
                 f"out={out}"]) == 2  # fmt: skip


def test_export_a_dataset_trajectory(tmp_path, sim_recording, robot_model):
    export_csv(sim_recording, robot_model, tmp_path / "csv")
    assert main(["import", f"path={tmp_path / 'csv'}", f"out={tmp_path / 'log'}",
                 "progress=false"]) == 0  # fmt: skip
    assert main(["export", f"dataset={tmp_path / 'log'}", f"out={tmp_path / 'again'}"]) == 0
    head = (tmp_path / "again" / SENSOR_FILE).read_text().splitlines()[0].split(",")
    assert head[:7] == ["timestamp", "imu_wx", "imu_wy", "imu_wz", "imu_ax", "imu_ay", "imu_az"]
    assert len(head) == 35
