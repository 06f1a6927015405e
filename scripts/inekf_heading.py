"""The InEKF's flat-ground drift against its gyro bias walk, beside the gyro + AHRS heading oracle.

Reproduces the table of ``docs/estimation.md`` ("The gyro bias walk"): records truth-fed 120 s
walks of the leaderboard's flat scenario for seeds the leaderboard does not score (default
10-29, cached as ``.npz`` under ``out``), replays the InEKF at each bias walk, and reports the
horizontal drift (% of distance), ATE and the yaw NEES, with the drift of
:func:`~optistate_env.study.heading.heading_oracle` (heading from the gyro and the AHRS alone,
everything else true).

python scripts/inekf_heading.py [out_dir] [first_seed] [last_seed] [walk,walk,...]
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from optistate_env.estimation.inekf import InEKF, InEKFConfig
from optistate_env.metrics import trajectory_metrics
from optistate_env.robots import load_robot
from optistate_env.rotations import wrap_angle
from optistate_env.study.heading import heading_oracle, oracle_trajectory
from optistate_env.study.leaderboard import _load_recording, _save_recording, load_suite
from optistate_env.study.trial import run_trial

log = logging.getLogger("inekf_heading")


def recordings(out: Path, seeds: range) -> list:
    scenario = next(s for s in load_suite().scenarios if s.name == "flat")
    recs = []
    for seed in tqdm(seeds, desc="recordings"):
        path = out / f"flat_{seed}.npz"
        if not path.is_file():
            row = run_trial("truth", scenario.terrain, seed, scenario.duration, feedback="truth",
                            command=scenario.command_config(), record=True,
                            env_options=scenario.env_options())  # fmt: skip
            rec = row.pop("recording")
            rec.meta.update({"scenario": "flat", "seed": seed})
            _save_recording(path, rec)
        recs.append(_load_recording(path))
    return recs


def replay_with_cov(rec, est: InEKF) -> tuple[np.ndarray, np.ndarray]:
    est.reset(rec["true_state"][0])
    xs, var_yaw = np.empty((len(rec), 12)), np.empty(len(rec))
    for k in range(len(rec)):
        xs[k] = est.step(*rec.inputs(k))
        var_yaw[k] = est.cov[2, 2]
    return xs, var_yaw


def main(out: str = "runs/inekf_heading", first: str = "10", last: str = "29",
         walks: str = "2e-4,1e-3,2e-3,3e-3,5e-3") -> None:  # fmt: skip
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    recs = recordings(out_dir, range(int(first), int(last) + 1))
    robot = load_robot(None)
    rows = {}
    drift = [trajectory_metrics(oracle_trajectory(r, heading_oracle(r)), r["true_state"],
                                r["time"]).drift_h_pct for r in recs]  # fmt: skip
    rows["gyro + AHRS oracle"] = {"drift_mean": np.mean(drift), "drift_median": np.median(drift)}
    for walk in tqdm([float(w) for w in walks.split(",")], desc="bias walks"):
        cfg = replace(InEKFConfig(), gyro_bias_walk=walk)
        drift, ate, nees = [], [], []
        for rec in recs:
            x, var_yaw = replay_with_cov(rec, InEKF(robot, cfg))
            m = trajectory_metrics(x, rec["true_state"], rec["time"])
            drift.append(m.drift_h_pct)
            ate.append(m.ate_m)
            e = wrap_angle(x[200:, 2] - rec["true_state"][200:, 2])
            nees.append(float(np.mean(e**2 / var_yaw[200:])))
        rows[f"inekf, gyro_bias_walk {walk:g}"] = {
            "drift_mean": np.mean(drift), "drift_median": np.median(drift),
            "ate_mean": np.mean(ate), "yaw_nees_mean": np.mean(nees),
        }  # fmt: skip
    for name, r in rows.items():
        log.info("%-32s %s", name, "  ".join(f"{k} {v:.3f}" for k, v in r.items()))
    (out_dir / "table.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    main(*sys.argv[1:])
