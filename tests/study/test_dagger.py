"""optistate dagger: rounds of closed-loop collection, aggregation, training, held-out scores."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from optistate_env.cli import main
from optistate_env.data.collect import MixedWithTruth, check_beta, collect_settings
from optistate_env.data.dataset import DatasetWriter, open_dataset
from optistate_env.data.policies import kf_policy
from optistate_env.data.rebase import base_features, stored_base
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.study import dagger as dagger_mod
from optistate_env.study.dagger import beta_schedule, dagger

TINY = {"rounds": 2, "terrains": "flat", "trajectories": 2, "seconds": 0.6, "steps": 30,
        "eval_every": 30, "heldout_seconds": 1.0, "progress": False}  # fmt: skip


def test_beta_schedule():
    assert beta_schedule(4, 0.5) == [1.0, 0.5, 0.25, 0.125]
    assert beta_schedule(2, 0.0) == [1.0, 0.0]  # 0**0: round 0 is the truth's
    assert beta_schedule(3, 0.5, [0.9, 0.3, 0.0]) == [0.9, 0.3, 0.0]
    for bad, match in (
        ({"rounds": -1}, r"rounds: expected an integer ≥ 1, got -1"),
        ({"rounds": 0}, r"rounds: expected an integer ≥ 1"),
        ({"rounds": 2, "beta": 1.5}, r"beta: expected a number in \[0, 1\].*1\.5"),
        ({"rounds": 2, "beta": -0.1}, r"beta: expected a number in \[0, 1\]"),
        ({"rounds": 2, "betas": [1.0, 2.0]}, r"betas\[1\]: expected a number in \[0, 1\]"),
        ({"rounds": 3, "betas": [1.0, 0.5]}, r"betas: expected 3 values"),
    ):
        with pytest.raises(ValueError, match=match):
            beta_schedule(**bad)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ({"rounds": -1}, r"rounds: expected an integer ≥ 1"),
        ({"beta": 1.5}, r"beta: expected a number in \[0, 1\]"),
        ({"betas": [1.0, -0.5]}, r"betas\[1\]"),
        ({"trajectories": 1}, r"trajectories: expected an integer ≥ 2 \(train-gru validates"),
        ({"seconds": 0.0}, r"seconds: expected a positive"),
        ({"heldout_seed": 2}, r"heldout_seed: .* overlap.*heldout_seed ≥ 4"),
        ({"terrains": "moon"}, r"moon"),
        ({"nonsense": 1}, r"unknown setting\(s\) \['nonsense'\]"),
    ],
)
def test_bad_settings_are_refused_before_any_work(tmp_path, bad, match):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=match):
        dagger({**TINY, "out": str(out), **bad})
    assert not out.exists()


def test_a_base_that_cannot_be_one_is_refused_before_any_work(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=r"model.base: 'truth' cannot be a base filter"):
        dagger({**TINY, "out": str(out), "base": "truth"})
    assert not out.exists()


def test_rounds_over_another_base_collect_with_it_and_store_its_rows(tmp_path):
    """base=linear_kf: the rounds' envs run the linear KF, so the stored x̂ is its estimate
    (a replay of it on the recorded inputs rebuilds every stored row exactly), round 0 feeds
    the MPC its estimate mixed with the truth, and the round's GRU is over it."""
    out = tmp_path / "run"
    doc = dagger({**TINY, "rounds": 1, "betas": [0.5], "out": str(out), "base": "linear_kf"})
    r = doc["rounds"][0]
    assert r["policy"] == "linear_kf" and r["beta"] == 0.5
    ds = open_dataset(out / "dataset")
    assert {stored_base(ds, t) for t in r["trajectories"]} == {"linear_kf"}
    stored = ds.ticks["features"]
    for tid, (feats, _) in base_features(ds, "linear_kf", r["trajectories"]).items():
        assert torch.equal(feats, stored[ds.ticks["traj_id"] == tid])
    ckpt = LearnedEstimator.load(out / r["checkpoint"], base="linear_kf")
    assert ckpt.base == "linear_kf"
    assert {"gru", "optistate_kf", "linear_kf"} <= set(r["heldout"]["rmse_mean"])


def test_cli_refuses_bad_settings_with_exit_2(tmp_path, caplog):
    assert main(["dagger", "rounds=-1", f"out={tmp_path / 'a'}"]) == 2
    assert main(["dagger", "beta=2", f"out={tmp_path / 'b'}"]) == 2
    assert "beta: expected a number in [0, 1]" in caplog.text
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_collect_beta_is_refused_where_it_does_not_feed_the_mpc():
    base = {"env": "OptiState/ClosedLoop-v0", "policy": "optistate_kf", "feedback": None}
    assert check_beta({**base, "beta": 0.25}) == 0.25
    assert check_beta({**base, "beta": None}) is None
    assert "beta" not in collect_settings({})  # earlier datasets' settings keys hold
    assert collect_settings({"beta": 0.25})["beta"] == 0.25
    with pytest.raises(ValueError, match=r"feedback 'kf' does not feed it"):
        check_beta({**base, "env": "OptiState/Estimation-v0", "beta": 0.5})
    with pytest.raises(ValueError, match=r"policy=truth is the truth already"):
        check_beta({**base, "policy": "truth", "beta": 0.5})
    with pytest.raises(ValueError, match=r"beta: expected a number in \[0, 1\]"):
        check_beta({**base, "beta": 1.2})


def test_the_mixture_wraps_the_angles_and_keeps_the_estimates_branch():
    est = torch.zeros(2, 12)
    est[:, 2] = torch.tensor([3.1, 2 * math.pi + 3.1])  # yaw near +π, and a turn later
    est[:, 9] = 1.0
    truth = torch.zeros(2, 12, dtype=torch.float64)
    truth[:, 2] = -3.1  # 0.083 rad from the estimate across ±π
    td = TensorDict({"kf_state": est, "true_state": truth}, [2])
    for beta in (0.0, 0.5, 1.0):
        a = MixedWithTruth(kf_policy(), beta)(td.clone())["action"]
        step = 2 * math.pi - 6.2
        np.testing.assert_allclose(a[:, 2], est[:, 2] + beta * step, atol=1e-6)
        np.testing.assert_allclose(a[:, 9], 1.0 - beta, atol=1e-7)
        assert a.dtype == torch.float32
    assert torch.equal(MixedWithTruth(kf_policy(), 0.0)(td.clone())["action"], est)


def test_falls_are_listed_with_their_time(tmp_path):
    w = DatasetWriter(tmp_path / "ds", {}, 30, 0)
    for seed, (n, fell) in enumerate([(10, False), (20, True)]):
        ticks = TensorDict(
            {
                "terrain": torch.zeros(n, dtype=torch.int64),
                "time": torch.arange(n, dtype=torch.float64) * 0.005,
                "fell": torch.arange(n) == n - 1 if fell else torch.zeros(n, dtype=torch.bool),
                "done": torch.arange(n) == n - 1,
                "depth_frame": torch.full((n,), -1),
            },
            [n],
        )
        w.add_trajectory(ticks, None, seed=seed, policy="truth", settings={})
    w.close()
    falls = dagger_mod._falls(tmp_path / "ds", [0, 1])
    assert falls == [{"traj_id": 1, "terrain": "flat", "seed": 1, "time_s": 19 * 0.005}]


def _same(a, b) -> bool:
    """Equal as JSON (nan, e.g. an RPE on a path shorter than 1 m, equals nan)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory):
    """A 2-round run that fails twice in round 1 and is resumed twice: first in its collection,
    after one of its two trajectories was written; then, resumed, at its training (its data
    complete). Returns (out, the state after each failure, the final rounds.json)."""
    out = tmp_path_factory.mktemp("dagger") / "run"
    real_collect = dagger_mod.collect

    def stop_after_one(terrain, seed):
        raise RuntimeError("injected fault in the collection")

    def collect(c):  # round 1's collection (seeds from 2) fails after its first trajectory
        if c["out"].endswith("dataset") and c["seed"] == 2 and not c.get("resume"):
            c = {**c, "_on_trajectory": stop_after_one}
        return real_collect(c)

    def fail_training(k, stage):
        if (k, stage) == (1, "train"):
            raise RuntimeError("injected fault in the training")

    def state():
        return {
            "rounds": json.loads((out / "rounds.json").read_text())["rounds"],
            "shards": [
                (s["name"], s["n_traj"]) for s in open_dataset(out / "dataset").meta["shards"]
            ],
        }

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dagger_mod, "collect", collect)
        with pytest.raises(RuntimeError, match="injected fault in the collection"):
            dagger({**TINY, "out": str(out)})
    faults = [state()]
    with pytest.raises(RuntimeError, match="injected fault in the training"):
        dagger({**TINY, "out": str(out), "resume": True, "_on_stage": fail_training})
    faults.append(state())
    doc = dagger({**TINY, "out": str(out), "resume": True})
    return out, faults, doc


def test_a_failed_round_keeps_the_earlier_rounds_and_its_data(resumed_run):
    out, (in_collection, in_training), doc = resumed_run
    for st in (in_collection, in_training):
        assert [r["round"] for r in st["rounds"]] == [0]
        assert _same(st["rounds"][0], doc["rounds"][0])
    # the trajectory written before the fault is kept; the resume collects only the other
    assert in_collection["shards"] == [("shard_000", 2), ("shard_001", 1)]
    assert in_training["shards"] == [("shard_000", 2), ("shard_001", 1), ("shard_002", 1)]
    # resumed after the training fault: nothing collected again, no fourth shard
    ds = open_dataset(out / "dataset")
    assert [(s["name"], s["n_traj"]) for s in ds.meta["shards"]] == in_training["shards"]
    assert doc["rounds"][1]["collected_now"] == 0
    assert doc["rounds"][1]["shards"] == ["shard_001", "shard_002"]


def test_two_rounds_aggregate_distinct_trajectories_and_keep_each_rounds_files(resumed_run):
    out, _, doc = resumed_run
    assert _same(doc, json.loads((out / "rounds.json").read_text()))
    assert doc["betas"] == [1.0, 0.5]
    r0, r1 = doc["rounds"]
    assert (r0["policy"], r0["beta"], r0["fed_by"]) == ("truth", 1.0, None)
    assert (r1["policy"], r1["beta"], r1["fed_by"]) == ("gru", 0.5, r0["checkpoint"])
    assert r0["shards"] == ["shard_000"]
    assert r0["trajectories"] == [0, 1] and r1["trajectories"] == [2, 3]
    records = open_dataset(out / "dataset").trajectory_records()
    seeds = sorted(records[t]["seed"] for t in r0["trajectories"] + r1["trajectories"])
    assert seeds == [0, 1, 2, 3]
    for k, r in enumerate(doc["rounds"]):
        d = out / f"round_{k}"
        for f in ("best.pt", "last.pt", "metrics.json", "train/metrics.json",
                  "heldout/heldout.json"):  # fmt: skip
            assert (d / f).is_file(), d / f
        assert _same(json.loads((d / "metrics.json").read_text()), r)
        assert r["falls"] == len(r["fall_times"])
        h = r["heldout"]
        assert set(h["rmse_mean"]) == {"gru", "optistate_kf", "linear_kf"}
        assert all(np.isfinite(v) for v in h["rmse_mean"].values())
        assert np.isfinite(h["trajectory"]["gru"]["ate_m"])
    # the held-out data is the same for every round
    assert r0["heldout"]["rmse_mean"]["optistate_kf"] == r1["heldout"]["rmse_mean"]["optistate_kf"]


def test_round_1_fed_the_mpc_the_mixture_of_round_0s_gru_and_the_truth(resumed_run):
    """The collector's policy had round 0's weights: the stored action is x̄ + β·(x − x̄)."""
    out, _, doc = resumed_run
    ds = open_dataset(out / "dataset")
    ticks = ds.ticks.to_tensordict()
    model = LearnedEstimator.load(out / doc["rounds"][0]["checkpoint"])
    for tid in doc["rounds"][1]["trajectories"]:
        rows = ticks[ticks["traj_id"] == tid]
        idx = torch.arange(9, rows.shape[0])[:, None] + torch.arange(-9, 1)
        xbar, _ = model.estimate(rows["features"][idx].numpy())
        truth = rows["true_state"][9:].numpy()
        d = truth - xbar
        d[:, :3] = np.arctan2(np.sin(d[:, :3]), np.cos(d[:, :3]))
        np.testing.assert_allclose(rows["action"][9:].numpy(), xbar + 0.5 * d, atol=2e-5)


def test_resume_refuses_other_settings(resumed_run):
    out, _, _ = resumed_run
    with pytest.raises(ValueError, match=r"settings differ .*seconds: 0\.6 there, 0\.7 here"):
        dagger({**TINY, "out": str(out), "resume": True, "seconds": 0.7})
    with pytest.raises(ValueError, match=r"ran with β \[1\.0, 0\.5\]"):
        dagger({**TINY, "out": str(out), "resume": True, "beta": 0.25})
    with pytest.raises(ValueError, match=r"is not empty: pass resume=true"):
        dagger({**TINY, "out": str(out)})


def test_falls_end_trajectories_and_do_not_abort_the_round(tmp_path, monkeypatch):
    from optistate_env.sim.world import World

    monkeypatch.setattr(World, "fallen", lambda self, state=None: self.time > 0.2 - 1e-9)
    doc = dagger({**TINY, "rounds": 1, "out": str(tmp_path / "run")})
    (r,) = doc["rounds"]
    assert r["falls"] == 2 and [f["traj_id"] for f in r["fall_times"]] == r["trajectories"]
    assert all(0.15 < f["time_s"] <= 0.2 for f in r["fall_times"])
    assert r["ticks"] < 2 * round(TINY["seconds"] / 0.005)  # cut at the fall
    assert (tmp_path / "run" / "round_0" / "best.pt").is_file()
