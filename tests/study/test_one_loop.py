"""One loop and one recording format: the same seed is the same trial in every command, and any
estimator replayed on a dataset equals the estimator run live."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from optistate_env.cli import main
from optistate_env.data.collect import collect, trajectory_seed
from optistate_env.data.dataset import open_dataset
from optistate_env.estimation.recording import replay
from optistate_env.estimators import attach_truth, make
from optistate_env.sim.commands import paper_command_mode
from optistate_env.study.trial import run_trial, trajectory_digest


def _hand_loop(feedback: str, seconds: float, seed: int = 0) -> str:
    """The env stepped by hand, the way a user would: the digest of its true trajectory."""
    env = gym.make(
        "OptiState/ClosedLoop-v0", terrain="flat", episode_seconds=seconds, feedback=feedback,
        command=paper_command_mode("flat"), estimator="optistate_kf",
    )  # fmt: skip
    obs, info = env.reset(seed=seed)
    truth = [info["true_state"]]
    while True:
        a = obs["kf_state"] if feedback == "action" else info["kf_state"]
        obs, _, term, trunc, info = env.step(a)
        truth.append(info["true_state"])
        if term or trunc:
            break
    env.close()
    return trajectory_digest(np.asarray(truth))


@pytest.mark.parametrize("feedback", ["action", "kf"])
def test_evaluate_closed_loop_and_a_hand_loop_are_the_same_trial(tmp_path, feedback):
    seconds = "0.6"
    ev, cl = tmp_path / "ev", tmp_path / "cl"
    common = [
        "terrain=flat",
        f"seconds={seconds}",
        "estimators=optistate_kf",
        f"feedback={feedback}",
    ]
    assert main(["evaluate", *common, "seed=0", "plots=false", f"out={ev}"]) == 0
    assert main(["closed-loop", *common, "seeds=0", f"out={cl}"]) == 0
    by_evaluate = json.loads((ev / "metrics.json").read_text())["closed_loop"]
    by_closed_loop = json.loads((cl / "closed_loop.json").read_text())["trials"]
    digest = by_evaluate["optistate_kf"]["flat"]["trajectory"]
    assert by_closed_loop[0]["trajectory"] == digest
    assert _hand_loop(feedback, float(seconds)) == digest
    # and the digest tells trials apart: another seed, another feedback, another trajectory
    assert _hand_loop(feedback, float(seconds), seed=1) != digest
    other = "kf" if feedback == "action" else "action"
    assert _hand_loop(other, float(seconds)) != digest


def test_a_recorded_trial_replays_to_its_live_estimates(builtin_robot):
    res = run_trial("optistate_kf", "flat", 3, 0.5, feedback="kf", robot=builtin_robot,
                    record=True)  # fmt: skip
    rec = res["recording"]
    assert trajectory_digest(rec["true_state"]) == res["trajectory"]
    assert len(rec) == round(0.5 / 0.005) + 1  # the reset's observation and every step's


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "d"
    collect({"out": str(out), "terrains": "flat", "trajectories": 1, "seconds": 1.0,
             "workers": 1, "depth": False, "baseline": True, "progress": False,
             "frames_per_batch": 50, "seed": 7})  # fmt: skip
    return out


def test_replayed_filters_equal_the_live_ones_to_1e_12(small_dataset, builtin_robot):
    ds = open_dataset(small_dataset)
    rec = ds.recording(0)
    assert rec.meta["seed"] == trajectory_seed(7, "flat", 0) and rec.meta["terrain"] == "flat"
    # live: the collection's env (Estimation-v0, KF feedback, its own filter and the baseline)
    env = gym.make("OptiState/Estimation-v0", terrain="flat", episode_seconds=1.0,
                   command=paper_command_mode("flat"), baseline=True)  # fmt: skip
    obs, info = env.reset(seed=rec.meta["seed"])
    live = {"optistate_kf": [info["kf_state"]], "linear_kf": [info["baseline_state"]]}
    truth = [info["true_state"]]
    while True:
        obs, _, term, trunc, info = env.step(obs["kf_state"])
        live["optistate_kf"].append(info["kf_state"])
        live["linear_kf"].append(info["baseline_state"])
        truth.append(info["true_state"])
        if term or trunc:
            break
    env.close()
    n = len(rec)  # a trajectory stores every transition's first observation: not the last one
    assert n == round(1.0 / 0.005) and len(truth) == n + 1
    np.testing.assert_array_equal(rec["true_state"], np.asarray(truth)[:n])
    live = {k: np.asarray(v)[:n] for k, v in live.items()}
    for name, states in live.items():
        x = replay(rec, make(name, builtin_robot))
        assert np.max(np.abs(x - states)) <= 1e-12, name
    # the stored features are the live filter's estimate (float32)
    np.testing.assert_array_equal(
        ds.ticks["features"][:, :12].numpy(), live["optistate_kf"].astype(np.float32)
    )
    # an estimator that reads the truth replays it
    t = make("truth", builtin_robot)
    attach_truth(t, iter(rec["true_state"]).__next__)
    np.testing.assert_array_equal(replay(rec, t), rec["true_state"])


def test_evaluate_on_a_dataset_replays_any_estimator(small_dataset, tmp_path):
    """Every trajectory of a one-trajectory dataset is scored (no held-out split to make)."""
    out = tmp_path / "ev"
    args = ["evaluate", f"dataset={small_dataset}", "estimators=optistate_kf,linear_kf,truth",
            "split=all", f"out={out}"]  # fmt: skip
    assert main(args) == 0
    m = json.loads((out / "heldout.json").read_text())["rmse"]
    assert m["truth"]["all"]["mean"] == 0.0
    assert 0.0 < m["optistate_kf"]["all"]["mean"] < 0.1


def test_a_dataset_of_the_previous_schema_is_refused_with_the_command(small_dataset, tmp_path):
    import shutil

    old = tmp_path / "old"
    shutil.copytree(small_dataset, old)
    meta = json.loads((old / "meta.json").read_text())
    meta["schema_version"] = 2
    (old / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError) as e:
        open_dataset(old)
    msg = str(e.value)
    assert "schema version 2, this version reads 3" in msg
    assert "raw estimator inputs as float64" in msg
    assert "optistate collect out=old_v3" in msg and "terrains=flat" in msg
