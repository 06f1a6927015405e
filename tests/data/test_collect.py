"""Collection is exact, seeded per trajectory, interruptible and resumable; repeats are refused
and the splitter keeps (seed, terrain) pairs together."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from optistate_env.data.collect import CollectionInterrupted, collect, trajectory_seed
from optistate_env.data.dataset import DatasetWriter, open_dataset
from optistate_env.data.loaders import split_trajectories
from optistate_env.sim.terrain import TERRAINS

TINY = {"terrains": "flat", "seconds": 0.3, "trajectories": 2, "workers": 1,
        "frames_per_batch": 50, "progress": False, "seed": 5, "depth": False,
        "baseline": False}  # fmt: skip
TICKS = 60  # 0.3 s at 200 Hz


def trajectories(ds) -> dict[tuple, dict[str, torch.Tensor]]:
    """(seed, terrain, policy) → every column of that trajectory, with the dataset-wide indices
    (traj_id, depth_frame, a frame's tick) made relative to the trajectory's own rows."""
    out = {}
    for tid, r in ds.trajectory_records().items():
        rows = ds.ticks[ds.ticks["traj_id"] == tid]
        frames = ds.frames[ds.frames["traj_id"] == tid]
        first_tick = int(torch.nonzero(ds.ticks["traj_id"] == tid)[0])
        cols = {k: rows[k].clone() for k in rows.keys() if k != "traj_id"}
        if frames.shape[0]:
            first_frame = int(torch.nonzero(ds.frames["traj_id"] == tid)[0])
            cols["depth_frame"] = torch.where(
                cols["depth_frame"] >= 0, cols["depth_frame"] - first_frame, -1
            )
            cols["depth_mm"] = frames["depth_mm"].clone()
            cols["frame_tick"] = frames["tick"] - first_tick
            cols["frame_time"] = frames["time"].clone()
        key = (r["seed"], r["terrain"], r["policy"])
        assert key not in out
        out[key] = cols
    return out


def assert_same_trajectories(a, b) -> None:
    ta, tb = trajectories(a), trajectories(b)
    assert sorted(ta) == sorted(tb)
    for key in ta:
        assert sorted(ta[key]) == sorted(tb[key]), key
        for col in ta[key]:
            assert torch.equal(ta[key][col], tb[key][col]), (key, col)


def check_exact(ds, terrains: list[str], n: int, seed: int, ticks: int = TICKS) -> None:
    """n whole trajectories per terrain with the rule's seeds, done on the last tick only."""
    records = ds.trajectory_records()
    assert len(records) == n * len(terrains)
    for t in terrains:
        seeds = sorted(r["seed"] for r in records.values() if r["terrain"] == t)
        assert seeds == [trajectory_seed(seed, t, k) for k in range(n)]
    ids, counts = torch.unique_consecutive(ds.ticks["traj_id"], return_counts=True)
    assert ids.tolist() == list(range(len(records)))
    for tid, count in zip(ids.tolist(), counts.tolist(), strict=True):
        rows = ds.ticks[ds.ticks["traj_id"] == tid]
        fell = bool(rows["fell"][-1])
        assert count == ticks or (fell and count < ticks), (tid, count)
        assert torch.equal(rows["done"], torch.arange(count) == count - 1)
        assert not rows["fell"][:-1].any()
        assert ds.meta["terrains"][int(rows["terrain"][0])] == records[tid]["terrain"]


@pytest.mark.parametrize(
    ("terrains", "n", "fpb"), [("flat", 3, 7), ("flat,rough", 2, 64), ("incline", 1, 200)]
)
def test_one_worker_collects_exactly_the_target(tmp_path, terrains, n, fpb):
    out = tmp_path / "d"
    w = collect({**TINY, "terrains": terrains, "trajectories": n, "frames_per_batch": fpb,
                 "out": str(out)})  # fmt: skip
    names = terrains.split(",")
    assert w["trajectories"] == w["target"] == w["complete"] == n * len(names)
    assert w["ticks"] == n * len(names) * TICKS
    ds = open_dataset(out)
    check_exact(ds, names, n, TINY["seed"])
    assert ds.meta["shards"][0]["complete"] and not ds.meta["shards"][0].get("interrupted")


def _two_workers_against_one(tmp_path, terrains: str) -> None:
    """3 trajectories per terrain with 2 workers (one idles once its seeds are done) and a batch
    size that cuts episodes anywhere, against 1 worker: the same trajectories, every column and
    depth frame equal."""
    cfg = {**TINY, "terrains": terrains, "trajectories": 3, "depth": True, "baseline": True}
    collect({**cfg, "workers": 2, "frames_per_batch": 13, "out": str(tmp_path / "w2")})
    collect({**cfg, "workers": 1, "frames_per_batch": 50, "out": str(tmp_path / "w1")})
    two, one = open_dataset(tmp_path / "w2"), open_dataset(tmp_path / "w1")
    names = terrains.split(",")
    check_exact(two, names, 3, TINY["seed"])
    assert two.frames.shape[0] == 3 * len(names) * 18  # 0.3 s at 60 Hz
    assert_same_trajectories(two, one)


def test_two_workers_and_other_batch_sizes_give_the_same_trajectories_bit_for_bit(tmp_path):
    _two_workers_against_one(tmp_path, "incline")


@pytest.mark.slow
def test_two_workers_on_two_terrains_give_the_same_trajectories_bit_for_bit(tmp_path):
    _two_workers_against_one(tmp_path, "flat,rough")


def test_a_fall_ends_a_trajectory_early_and_it_counts(tmp_path, monkeypatch):
    from optistate_env.sim.world import World

    monkeypatch.setattr(World, "fallen", lambda self, state=None: self.time > 0.1 - 1e-9)
    w = collect({**TINY, "trajectories": 2, "out": str(tmp_path / "d")})
    ds = open_dataset(tmp_path / "d")
    check_exact(ds, ["flat"], 2, TINY["seed"])
    assert w["falls"] == 2 and w["ticks"] == ds.ticks.shape[0] == 2 * 20
    assert ds.ticks["fell"].sum() == 2


def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, caplog):
    cfg = {**TINY, "terrains": "flat,rough", "trajectories": 2, "depth": True,
           "frames_per_batch": 25}  # fmt: skip
    full = tmp_path / "full"
    collect({**cfg, "out": str(full)})  # uninterrupted
    out = tmp_path / "d"

    def stop_after_first(terrain, seed):
        raise KeyboardInterrupt

    with caplog.at_level(logging.INFO), pytest.raises(CollectionInterrupted) as exc:
        collect({**cfg, "out": str(out), "_on_trajectory": stop_after_first})
    assert exc.value.signum == signal.SIGINT
    assert exc.value.written["trajectories"] == 1 and exc.value.written["target"] == 4
    lines = [r.getMessage() for r in caplog.records if "interrupted" in r.getMessage()]
    assert lines == [
        f"collect: interrupted; kept 1 complete trajectories in {out} (1 of the target 4); "
        "run the same command with resume=true to collect the rest"
    ]
    ds = open_dataset(out)
    shard = ds.meta["shards"][0]
    assert shard["interrupted"] and not shard["complete"] and ds.n_trajectories == 1
    with pytest.raises(ValueError, match="resume=true"):
        collect({**cfg, "out": str(out)})
    w = collect({**cfg, "out": str(out), "resume": True})
    assert (w["trajectories"], w["complete"], w["target"]) == (3, 4, 4)
    resumed = open_dataset(out)
    assert len(resumed.meta["shards"]) == 2 and resumed.meta["shards"][1]["complete"]
    assert_same_trajectories(resumed, open_dataset(full))
    # the splitter depends on the seeds, not on the order they were written in
    assert split_keys(resumed) == split_keys(open_dataset(full))
    again = collect({**cfg, "out": str(out), "resume": True})
    assert again["trajectories"] == 0 and again["complete"] == 4
    assert len(open_dataset(out).meta["shards"]) == 2  # nothing to do: no empty shard


def split_keys(ds) -> list[list[tuple]]:
    """(train, test) as sorted (seed, terrain) lists."""
    rec = ds.trajectory_records()
    return [sorted((rec[i]["seed"], rec[i]["terrain"]) for i in ids)
            for ids in split_trajectories(ds)]  # fmt: skip


def _interrupt_the_nth_solve(monkeypatch, n: int) -> None:
    """The n-th MPC solve reports OSQP's "interrupted": what a Ctrl-C during a solve does (OSQP
    swaps in its own SIGINT handler for each solve and swallows the signal)."""
    import dataclasses

    from optistate_env.control.mpc import ConvexMPC

    solve, calls = ConvexMPC.solve_safe, [0]

    def solve_safe(self, *args, **kwargs):
        sol = solve(self, *args, **kwargs)
        calls[0] += 1
        return dataclasses.replace(sol, status="interrupted") if calls[0] == n else sol

    monkeypatch.setattr(ConvexMPC, "solve_safe", solve_safe)


def test_a_ctrl_c_swallowed_by_the_mpc_solver_still_stops_the_collection(tmp_path, monkeypatch):
    # 15 solves a trajectory: the 40th is in the third, in the fourth batch of 50 ticks (the
    # first three, with the first two trajectories, have been written by then)
    _interrupt_the_nth_solve(monkeypatch, 40)
    with pytest.raises(CollectionInterrupted) as exc:
        collect({**TINY, "trajectories": 3, "out": str(tmp_path / "d")})
    assert exc.value.signum == signal.SIGINT and exc.value.written["trajectories"] == 2
    ds = open_dataset(tmp_path / "d")
    assert ds.n_trajectories == 2 and ds.meta["shards"][0]["interrupted"]


def test_a_worker_whose_solve_was_interrupted_reruns_the_trajectory(tmp_path, monkeypatch):
    """In a worker process the swallowed SIGINT restarts the episode from its seed; the spoilt
    attempt is dropped and the data equal an undisturbed collection's (the worker is run in
    this process here, so that the solver can be made to report the interruption)."""
    import optistate_env.data.collect as collect_module

    collect({**TINY, "trajectories": 2, "depth": True, "out": str(tmp_path / "clean")})
    make = collect_module._env_fn

    def worker_env(*args, **kwargs):
        env = make(*args, **kwargs)
        env._in_main = False
        return env

    monkeypatch.setattr(collect_module, "_env_fn", worker_env)
    _interrupt_the_nth_solve(monkeypatch, 20)
    collect({**TINY, "trajectories": 2, "depth": True, "frames_per_batch": 16,
             "out": str(tmp_path / "d")})  # fmt: skip
    assert_same_trajectories(open_dataset(tmp_path / "d"), open_dataset(tmp_path / "clean"))


def test_resume_with_other_settings_is_refused(tmp_path):
    out = tmp_path / "d"
    collect({**TINY, "trajectories": 1, "out": str(out)})
    with pytest.raises(ValueError, match=r"seconds: 0\.3 there, 0\.5 here"):
        collect({**TINY, "seconds": 0.5, "out": str(out), "resume": True})
    assert open_dataset(out).n_trajectories == 1


def test_append_of_a_repeat_is_refused_and_paired_data_stays_together(tmp_path):
    """The same seed appended again would be bit-identical and could land in both splits; the
    same seeds under another policy are paired data: valid, and split together."""
    out = tmp_path / "d"
    collect({**TINY, "trajectories": 3, "out": str(out)})
    with pytest.raises(ValueError, match=r"would repeat .*seed=8 starts past"):
        collect({**TINY, "trajectories": 1, "out": str(out), "append": True})
    assert open_dataset(out).n_trajectories == 3
    collect({**TINY, "trajectories": 3, "policy": "truth", "out": str(out), "append": True})
    ds = open_dataset(out)
    rec = ds.trajectory_records()
    for split_seed in range(4):
        train, test = split_trajectories(ds, test_per_terrain=1, seed=split_seed)
        assert len(test) == 2 and len(train) == 4
        assert {rec[t]["seed"] for t in test}.isdisjoint({rec[t]["seed"] for t in train})
        assert {rec[t]["policy"] for t in test} == {"optistate_kf", "truth"}


def test_the_writer_refuses_a_repeated_trajectory(tmp_path):
    ds_dir = tmp_path / "d"
    collect({**TINY, "trajectories": 1, "out": str(ds_dir)})
    ds = open_dataset(ds_dir)
    ticks = ds.ticks.to_tensordict().exclude("traj_id", "step")
    settings = ds.meta["settings"][ds.trajectory_records()[0]["settings_key"]]
    writer = DatasetWriter(ds_dir, {}, TICKS, 0)
    with pytest.raises(ValueError, match=r"seed 5 on flat, policy optistate_kf.*already there"):
        writer.add_trajectory(ticks, None, seed=5, policy="optistate_kf", settings=settings)
    writer.add_trajectory(ticks, None, seed=6, policy="optistate_kf", settings=settings)
    writer.close()
    assert [r["seed"] for r in open_dataset(ds_dir).trajectory_records().values()] == [5, 6]


def test_the_splitter_refuses_exact_duplicates_and_too_many_held_out(tmp_path):
    out = tmp_path / "d"
    collect({**TINY, "terrains": "flat,rough", "trajectories": 2, "out": str(out)})
    ds = open_dataset(out)
    with pytest.raises(ValueError, match=r"test_per_terrain=5, but terrain 'flat' has 2 seeds "
                       r"\(2 trajectories\): at most 1 can be held out"):  # fmt: skip
        split_trajectories(ds, test_per_terrain=5)
    with pytest.raises(ValueError, match="test_per_terrain"):
        split_trajectories(ds, test_per_terrain=-1)
    assert split_trajectories(ds, test_per_terrain=0)[1] == []
    meta = json.loads((out / "meta.json").read_text())
    meta["trajectories"][1] = meta["trajectories"][0]  # a hand-made merge with a repeat
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="trajectories 0 and 1 repeat each other"):
        split_trajectories(open_dataset(out))


def test_collect_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match=r"not empty and is not a dataset.*notes\.txt"):
        collect({**TINY, "out": str(out)})
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert collect({**TINY, "trajectories": 1, "out": str(empty)})["trajectories"] == 1


def _collect_then_signal(out, sig: int, workers: int, group: bool):
    """``optistate collect`` in a subprocess, signalled once it has written 2 trajectories."""
    cmd = [sys.executable, "-m", "optistate_env.cli", "collect", f"out={out}", "terrains=flat",
           "seconds=0.3", "trajectories=40", f"workers={workers}", "depth=false",
           "baseline=false", "frames_per_batch=20", "progress=false", "seed=5"]  # fmt: skip
    proc = subprocess.Popen(cmd, env={**os.environ, "MUJOCO_GL": "egl"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            meta = out / "meta.json"
            if meta.exists() and json.loads(meta.read_text())["shards"][0]["n_traj"] >= 2:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the collection wrote nothing in 120 s")
        # Ctrl-C in a terminal signals the whole process group (workers included)
        os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, stdout.decode(), stderr.decode()


def _check_stopped_cleanly(out, rc, stdout, stderr, sig) -> None:
    assert rc == 128 + sig
    assert "Traceback" not in stderr, stderr
    lines = [s for s in stderr.splitlines() if "interrupted" in s]
    assert len(lines) == 1 and "run the same command with resume=true" in lines[0], stderr
    doc = json.loads(stdout.strip().splitlines()[-1])
    ds = open_dataset(out)
    assert doc["interrupted"] and doc["trajectories"] == ds.n_trajectories >= 2
    assert ds.meta["shards"][0]["interrupted"]
    ids, counts = torch.unique_consecutive(ds.ticks["traj_id"], return_counts=True)
    assert counts.tolist() == [TICKS] * ds.n_trajectories  # the partial one was dropped
    seeds = [r["seed"] for r in ds.trajectory_records().values()]
    assert seeds == list(range(5, 5 + len(seeds)))


def test_ctrl_c_stops_a_collection_cleanly_and_resume_finishes_it(tmp_path):
    out = tmp_path / "d"
    rc, stdout, stderr = _collect_then_signal(out, signal.SIGINT, workers=1, group=True)
    _check_stopped_cleanly(out, rc, stdout, stderr, signal.SIGINT)
    kept = open_dataset(out)
    # what was kept equals a fresh collection of the same seeds
    n = kept.n_trajectories
    fresh = tmp_path / "fresh"
    collect({**TINY, "trajectories": n, "out": str(fresh)})
    assert_same_trajectories(kept, open_dataset(fresh))


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "workers"), [(signal.SIGINT, 2), (signal.SIGTERM, 1)])
def test_signals_stop_a_collection_cleanly(tmp_path, sig, workers):
    out = tmp_path / "d"
    rc, stdout, stderr = _collect_then_signal(out, sig, workers=workers, group=sig == signal.SIGINT)
    _check_stopped_cleanly(out, rc, stdout, stderr, sig)
    w = collect({**TINY, "trajectories": 40, "out": str(out), "resume": True, "workers": 2})
    assert w["complete"] == w["target"] == 40
    check_exact(open_dataset(out), ["flat"], 40, 5)


@pytest.mark.slow
def test_the_issue_rows_two_workers_three_seconds(tmp_path):
    """`trajectories=2 seconds=3 workers=2` gave 4 trajectories (2 × 600 ticks, 2 × 200 with
    done=False); `trajectories=1 seconds=3` gave 2 × 2 s."""
    for n in (2, 1):
        out = tmp_path / f"n{n}"
        collect({**TINY, "seconds": 3.0, "trajectories": n, "workers": 2, "out": str(out)})
        check_exact(open_dataset(out), ["flat"], n, TINY["seed"], ticks=600)


def test_the_seed_rule():
    assert trajectory_seed(5, "flat", 0) == 5
    assert trajectory_seed(5, "rough", 3) == 5 + 1000 * list(TERRAINS).index("rough") + 3
