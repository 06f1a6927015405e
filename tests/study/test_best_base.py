"""A GRU over another base filter in the study: held-out windows rebuilt over its base, closed-loop
trials with an env running its base, the base chosen on the training split only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optistate_env.data.collect import collect
from optistate_env.data.dataset import open_dataset
from optistate_env.data.loaders import split_trajectories, window_starts
from optistate_env.data.rebase import with_base
from optistate_env.estimators import EstimatorSpec
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.metrics import per_component, state_rmse
from optistate_env.study import trial as trial_mod
from optistate_env.study.closed_loop import run_trials
from optistate_env.study.heldout import evaluate_heldout
from optistate_env.study.reproduce import BASE_CANDIDATES, choose_base
from tests.learning.configs import tiny_config
from trainers.train_gru import train

WINDOW = 10


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """2 flat trajectories of 1 s (one for training, one held out), the linear KF beside."""
    out = tmp_path_factory.mktemp("best_base") / "ds"
    collect({"out": str(out), "terrains": "flat", "trajectories": 2, "seconds": 1.0,
             "workers": 1, "depth": False, "baseline": True, "progress": False,
             "frames_per_batch": 100, "seed": 5})  # fmt: skip
    return out


@pytest.fixture(scope="module")
def checkpoints(dataset, tmp_path_factory):
    """Two tiny no_vision GRUs: over the paper's KF and over the linear KF."""
    root = tmp_path_factory.mktemp("best_base_gru")
    out = {}
    for base in ("optistate_kf", "linear_kf"):
        over = {"model.base": base, "optim.steps": 20, "checkpoint.eval_every": 20}
        train(tiny_config(dataset, root / base, **over))
        out[base] = str(root / base / "last.pt")
    return out


def test_heldout_scores_a_model_over_another_base_on_its_own_windows(
    dataset, checkpoints, tmp_path
):
    ckpts = {"gru": checkpoints["optistate_kf"], "gru_lin": checkpoints["linear_kf"]}
    m = evaluate_heldout(dataset, ckpts, tmp_path / "both")
    assert m["base"] == {"gru": "optistate_kf", "gru_lin": "linear_kf"}
    # the filters' rows and the ticks are those of an evaluation without the models
    alone = evaluate_heldout(dataset, None, tmp_path / "alone")
    assert m["ticks"] == alone["ticks"]
    for name in ("optistate_kf", "linear_kf"):
        assert m["rmse"][name] == alone["rmse"][name]
    # gru_lin is its model on windows rebuilt over the linear KF, at the same ticks and truth
    ds = with_base(open_dataset(dataset), "linear_kf")
    _, test_ids = split_trajectories(ds, test_per_terrain=1, seed=0)
    ticks = ds.ticks[torch.isin(ds.ticks["traj_id"], torch.tensor(test_ids))]
    idx = window_starts(ticks["traj_id"], WINDOW)[:, None] + torch.arange(WINDOW)
    x, _ = LearnedEstimator.load(checkpoints["linear_kf"], "linear_kf").estimate(
        ticks["features"][idx].numpy()
    )
    want = per_component(state_rmse(x, ticks["true_state"][idx[:, -1]].numpy()))
    assert m["rmse"]["gru_lin"]["all"]["mean"] == pytest.approx(want["mean"], rel=1e-9)
    # and not the model on the stored (OptiState KF) windows, which the base refuses
    with pytest.raises(ValueError, match="trained over the base filter 'linear_kf'"):
        LearnedEstimator.load(checkpoints["linear_kf"])


def test_models_of_other_windows_are_scored_on_the_same_ticks(dataset, checkpoints, tmp_path):
    over = {"data.window": 20, "optim.steps": 20, "checkpoint.eval_every": 20}
    train(tiny_config(dataset, tmp_path / "w20", **over))
    w20 = str(tmp_path / "w20" / "last.pt")
    m = evaluate_heldout(dataset, {"gru": checkpoints["optistate_kf"], "gru_w20": w20},
                         tmp_path / "both")  # fmt: skip
    alone = evaluate_heldout(dataset, {"gru_w20": w20}, tmp_path / "alone")
    assert m["ticks"] == alone["ticks"]  # every estimator on the ticks of the longest window
    assert m["rmse"]["gru_w20"] == alone["rmse"]["gru_w20"]
    short = evaluate_heldout(dataset, {"gru": checkpoints["optistate_kf"]}, tmp_path / "short")
    assert sum(m["ticks"].values()) == sum(short["ticks"].values()) - 10  # 10 ticks later


def test_a_closed_loop_trial_runs_a_model_over_its_own_base(checkpoints):
    ckpt = checkpoints["linear_kf"]
    env_estimator, _ = trial_mod._setup(EstimatorSpec("gru", "gru"), "action", ckpt)
    assert env_estimator == "linear_kf"  # the env's filter makes the windows the model reads
    assert trial_mod._setup(EstimatorSpec("gru", "gru"), "action",
                            checkpoints["optistate_kf"])[0] == "optistate_kf"  # fmt: skip
    spec = EstimatorSpec("gru", "gru_lin", {"checkpoint": ckpt})
    metrics, rows = run_trials([spec], ["flat"], [0], seconds=1.0, progress=False)
    (row,) = rows
    assert row["estimator"] == "gru_lin" and row["seconds"] > 0.0
    assert np.isfinite(row["est_rmse"]["mean"])
    assert metrics["gru_lin"]["flat"]["trials"] == 1


def test_the_base_is_chosen_on_the_given_trajectories_only(dataset):
    ds = open_dataset(dataset)
    train_ids, test_ids = split_trajectories(ds, test_per_terrain=1, seed=0)
    doc = choose_base(dataset, train_ids)
    assert doc["trajectories"] == sorted(train_ids) and set(doc["rmse"]) == set(BASE_CANDIDATES)
    rows = ds.ticks[torch.isin(ds.ticks["traj_id"], torch.tensor(train_ids))]
    assert doc["ticks"] == rows.shape[0]
    truth = rows["true_state"].numpy()
    stored = {"optistate_kf": rows["features"][:, :12], "linear_kf": rows["baseline_state"]}
    for name, x in stored.items():  # the stored estimates: the replays equal them
        want = per_component(state_rmse(x.numpy().astype(np.float64), truth))["mean"]
        assert doc["rmse"][name]["mean"] == pytest.approx(want, rel=1e-6)
    assert doc["base"] == min(BASE_CANDIDATES, key=lambda b: doc["rmse"][b]["mean"])
    held = choose_base(dataset, test_ids)  # other trajectories, other numbers
    assert held["rmse"]["linear_kf"]["mean"] != doc["rmse"]["linear_kf"]["mean"]
