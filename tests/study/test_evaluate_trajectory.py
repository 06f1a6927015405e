"""`optistate evaluate`'s offline tables carry the trajectory measures beside the RMSE."""

from __future__ import annotations

import json
import math

from optistate_env.cli import main
from optistate_env.conventions import STATE_NAMES
from optistate_env.metrics import TRAJECTORY_COLUMNS


def test_the_trajectory_columns_appear_and_are_finite_for_a_short_walk(tmp_path):
    out = tmp_path / "eval"
    # 8 s of the paper's commands walk about 1.8 m on flat ground: long enough for the 1 m
    # RPE and the drift, too short for a 5 m segment
    args = ["evaluate", "terrain=flat", "seconds=8", "closed_loop=false", "plots=false",
            "estimators=optistate_kf,truth", f"out={out}"]  # fmt: skip
    assert main(args) == 0
    metrics = json.loads((out / "metrics.json").read_text())["offline"]
    kf, truth = metrics["optistate_kf"]["flat"], metrics["truth"]["flat"]
    assert set(kf) >= {*STATE_NAMES, "mean", *TRAJECTORY_COLUMNS, "trajectory_notes"}
    assert kf["distance_h_m"] > 1.0
    for c in ("ate_m", "ate_aligned_m", "rpe_1m", "drift_h_pct", "drift_v_pct"):
        assert math.isfinite(kf[c]) and kf[c] >= 0.0, c
        assert truth[c] < 1e-9, c  # the truth replays itself
    assert kf["ate_aligned_m"] <= kf["ate_m"] and kf["ate_m"] > 0.0
    assert math.isnan(kf["rpe_5m"])
    assert [n.split(":")[0] for n in kf["trajectory_notes"]] == ["rpe_5m"]

    table = (out / "report.md").read_text().splitlines()
    header = next(x for x in table if x.startswith("| estimator | terrain |"))
    cells = [c.strip() for c in header.strip("|").split("|")]
    assert cells == ["estimator", "terrain", *STATE_NAMES, "mean", *TRAJECTORY_COLUMNS]
    row = next(x for x in table if x.startswith("| optistate_kf | flat |"))
    values = [c.strip() for c in row.strip("|").split("|")][2:]
    assert values[len(STATE_NAMES)] == f"{kf['mean']:.4f}"  # the RMSE columns as before
    assert values[-len(TRAJECTORY_COLUMNS) :] == [f"{kf[c]:.4f}" for c in TRAJECTORY_COLUMNS]
