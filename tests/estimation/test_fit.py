"""Noise fitting from truth-fed logs, the fit-noise and evaluate commands, the KF in the loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from optistate_env.cli import main
from optistate_env.conventions import STATE_NAMES
from optistate_env.estimation.fit import fit_noise, innovation_stats
from optistate_env.estimation.noise import load_noise
from optistate_env.estimation.optistate_kf import MEAS_NAMES, KFConfig, OptiStateKF
from optistate_env.study.trial import run_trial


def test_fitted_noise_is_spd_consistent_and_loads(builtin_robot, flat_log, tmp_path):
    noise = fit_noise(builtin_robot, [flat_log])
    assert noise.Q.shape == (12, 12) and noise.R.shape == (10, 10)
    assert np.linalg.eigvalsh(noise.Q).min() > 0 and np.linalg.eigvalsh(noise.R).min() > 0
    # R is the second moment of the measurement residuals: the gyro's is its noise (≈ 0.004²)
    assert 1e-6 < noise.R[4, 4] < 1e-4
    nis, rmse = innovation_stats(builtin_robot, flat_log, noise)
    # a consistent filter keeps the mean NIS near the block's dimension (3 for these blocks)
    for block in ("orientation", "gyro", "velocity"):
        assert 0.5 < nis[block] < 10.0, nis
    path = noise.save(tmp_path / "n.json")
    loaded = load_noise(path, "optistate_kf", STATE_NAMES, MEAS_NAMES)
    np.testing.assert_array_equal(loaded.Q, noise.Q)
    kf = OptiStateKF(builtin_robot, KFConfig(noise=str(path)))
    np.testing.assert_array_equal(kf.R, noise.R)
    with pytest.raises(ValueError, match="at least one"):
        fit_noise(builtin_robot, [])


def test_fit_noise_command_from_a_dataset(tmp_path, capsys):
    ds = tmp_path / "ds"
    assert main(["collect", f"out={ds}", "terrains=flat", "seconds=1", "workers=1",
                 "depth=false", "baseline=false", "progress=false"]) == 0  # fmt: skip
    out = tmp_path / "noise"
    assert main(["fit-noise", f"dataset={ds}", f"out={out}"]) == 0
    assert "mean NIS" in capsys.readouterr().out
    load_noise(out / "noise_optistate_kf.json", "optistate_kf", STATE_NAMES, MEAS_NAMES)
    fit = json.loads((out / "fit.json").read_text())
    assert fit["innovations"][0]["mean_nis"] and fit["innovations"][0]["run"]["terrain"] == "flat"


def test_evaluate_command_writes_the_tables(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["evaluate", "terrain=flat", "seconds=2", f"out={out}", "plots=false"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    for est in ("optistate_kf", "linear_kf"):
        assert set(m["offline"][est]["flat"]) >= {*STATE_NAMES, "mean"}
        assert not m["closed_loop"][est]["flat"]["fell"]
    assert "| optistate_kf | flat |" in (out / "report.md").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("terrain", ["flat", "incline"])
def test_the_kf_feeds_the_mpc_for_30_s(builtin_robot, terrain):
    # paper commands: random on flat, straight up the incline; the env's KF feeds the MPC
    r = run_trial("optistate_kf", terrain, 0, 30.0, feedback="kf", robot=builtin_robot)
    assert not r["fell"] and r["seconds"] >= 29.99
    assert max(r["est_rmse"][c] for c in ("v_x", "v_y", "v_z")) < 0.3
