"""``optistate collect engine=ray``: the same trajectories as ``engine=local``, bit for bit; a
killed worker's trajectory re-run elsewhere; bad addresses, storage and versions refused
before anything is written (docs/scale.md)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ray = pytest.importorskip("ray")

from optistate_env.data import ray_engine  # noqa: E402  (after the importorskip)
from optistate_env.data.collect import collect  # noqa: E402
from optistate_env.data.dataset import open_dataset  # noqa: E402
from tests.data.test_collect import assert_same_trajectories  # noqa: E402

TINY = {"terrains": "flat", "seconds": 0.5, "trajectories": 2, "workers": 2,
        "frames_per_batch": 50, "progress": False, "seed": 5, "depth": False,
        "baseline": False}  # fmt: skip
TICKS = 100  # 0.5 s at 200 Hz


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray with 2 CPUs for the module (its workers stay warm between tests)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "ds"
    collect({**TINY, "out": str(out), "workers": 1})
    return open_dataset(out)


def _one_shard_complete(out: Path) -> dict:
    meta = json.loads((out / "meta.json").read_text())
    assert [s["name"] for s in meta["shards"]] == ["shard_000"]
    assert meta["shards"][0]["complete"] and meta["shards"][0]["n_ticks"] == 2 * TICKS
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "shard_000"]  # no staging
    return meta


def assert_in_the_local_order(ds, local_ds) -> None:
    """The same rows in the same order, ``traj_id`` included, whichever task finished first."""
    seeds = [r["seed"] for r in ds.trajectory_records().values()]
    assert seeds == [r["seed"] for r in local_ds.trajectory_records().values()]
    a, b = ds.ticks.to_tensordict(), local_ds.ticks.to_tensordict()
    assert sorted(a.keys()) == sorted(b.keys())
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key


def test_ray_gives_the_local_trajectories_bit_for_bit(tmp_path, ray_session, local_ds):
    out = tmp_path / "ds"
    written = collect({**TINY, "out": str(out), "engine": "ray"})
    assert written["trajectories"] == 2 and written["complete"] == 2
    meta = _one_shard_complete(out)
    assert meta["shards"][0]["config"]["engine"] == "ray"
    assert (
        "engine" not in json.loads((local_ds.root / "meta.json").read_text())["shards"][0]["config"]
    )  # a local shard records what it recorded before engines
    assert_same_trajectories(open_dataset(out), local_ds)
    assert_in_the_local_order(open_dataset(out), local_ds)


def _kill_on_first_batch(marks: str):
    """A hook that kills its own worker process at its first batch, once per collection, and
    logs the pid of every batch."""

    def hook(terrain: str, rows: int) -> None:
        pid = os.getpid()
        with open(os.path.join(marks, "batches"), "a") as f:
            f.write(f"{pid}\n")
        try:
            fd = os.open(os.path.join(marks, "killed"), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.write(fd, str(pid).encode())
        os.close(fd)
        os.kill(pid, signal.SIGKILL)

    return hook


def test_a_killed_worker_s_trajectory_runs_again_elsewhere(tmp_path, ray_session, local_ds):
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "ds"
    written = collect(
        {**TINY, "out": str(out), "engine": "ray", "_on_batch": _kill_on_first_batch(str(marks))}
    )
    killed = int((marks / "killed").read_text())
    pids = {int(p) for p in (marks / "batches").read_text().split()}
    assert killed in pids and len(pids - {killed}) >= 1  # the retry ran in another process
    assert written["trajectories"] == 2
    _one_shard_complete(out)
    ds = open_dataset(out)
    seeds = sorted(r["seed"] for r in ds.trajectory_records().values())
    assert seeds == [5, 6]  # nothing lost, nothing duplicated
    assert_same_trajectories(ds, local_ds)
    assert_in_the_local_order(ds, local_ds)  # the retried trajectory in its place


def test_an_interrupted_ray_collection_keeps_what_it_wrote_and_resumes(
    tmp_path, ray_session, local_ds
):
    from optistate_env.data.collect import CollectionInterrupted

    def stop(terrain: str, seed: int) -> None:
        raise KeyboardInterrupt

    out = tmp_path / "ds"
    with pytest.raises(CollectionInterrupted) as e:
        collect({**TINY, "out": str(out), "engine": "ray", "_on_trajectory": stop})
    assert e.value.written["trajectories"] == 1
    meta = json.loads((out / "meta.json").read_text())
    assert meta["shards"][0]["interrupted"] and len(meta["trajectories"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "shard_000"]  # no staging
    written = collect({**TINY, "out": str(out), "engine": "ray", "resume": True})
    assert written["trajectories"] == 1 and written["complete"] == 2
    assert_same_trajectories(open_dataset(out), local_ds)


@pytest.mark.parametrize("address", ["127.0.0.1:1", "no-such-host.invalid:6379"])
def test_an_unreachable_address_is_refused_quickly_and_nothing_written(tmp_path, address):
    out = tmp_path / "ds"
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="cannot reach the Ray cluster at address") as e:
        collect({**TINY, "out": str(out), "engine": "ray", "address": address})
    assert time.monotonic() - t0 < 30
    assert repr(address) in str(e.value)
    assert not out.exists()


def test_a_port_that_answers_but_is_not_ray_is_refused_quickly(tmp_path, monkeypatch):
    # ray.init would wait for minutes on it
    import socket

    monkeypatch.setattr(ray_engine, "CONNECT_TIMEOUT_S", 2.0)
    out = tmp_path / "ds"
    with socket.create_server(("127.0.0.1", 0)) as server:
        address = f"127.0.0.1:{server.getsockname()[1]}"
        t0 = time.monotonic()
        with pytest.raises(ValueError, match="answers but not as a Ray cluster") as e:
            collect({**TINY, "out": str(out), "engine": "ray", "address": address})
    assert time.monotonic() - t0 < 30 and repr(address) in str(e.value)
    assert not out.exists()


def test_the_running_cluster_s_address_is_checked_and_another_refused(
    tmp_path, ray_session, monkeypatch
):
    gcs = ray.get_runtime_context().gcs_address
    ray_engine._check_reachable(gcs)  # Ray's GCS answers the check
    session = ray_engine.connect(gcs, 2)
    assert not session.started  # the running session, kept
    monkeypatch.setattr(ray_engine, "_check_reachable", lambda address: None)
    with pytest.raises(ValueError, match="another"):
        collect({**TINY, "out": str(tmp_path / "ds"), "engine": "ray", "address": "10.0.0.9:1"})
    assert not (tmp_path / "ds").exists()


def test_a_folder_the_workers_cannot_write_is_refused_before_any_work(tmp_path, ray_session):
    # the suite runs as root, where permission bits do not stop a write: a path under a file
    # is one no worker can create
    (tmp_path / "a_file").write_text("")
    out = tmp_path / "a_file" / "ds"
    batches = []
    with pytest.raises(ValueError, match="cannot write the dataset folder"):
        collect({**TINY, "out": str(out), "engine": "ray",
                 "_on_batch": lambda *a: batches.append(a)})  # fmt: skip
    assert batches == []


def test_a_worker_with_other_versions_is_refused_naming_both(tmp_path, ray_session):
    out = tmp_path / "ds"
    here = ray_engine._local_versions()["optistate-env"]
    with pytest.raises(ValueError, match="other package versions") as e:
        collect({**TINY, "out": str(out), "engine": "ray",
                 "_worker_versions": lambda v: {**v, "optistate-env": "0.0.0.other"}})  # fmt: skip
    msg = str(e.value)
    assert f"optistate-env {here} on the driver, 0.0.0.other there" in msg
    assert not out.exists()


def test_an_unknown_engine_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"engine: expected one of \['local', 'ray'\]"):
        collect({**TINY, "out": str(tmp_path / "ds"), "engine": "spark"})


@pytest.mark.slow
def test_the_cli_starts_a_local_ray_when_no_address_is_given(tmp_path):
    out = tmp_path / "ds"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    args = [f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in TINY.items()]
    proc = subprocess.run(
        [sys.executable, "-m", "optistate_env.cli", "collect", f"out={out}", "engine=ray",
         *args],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "a local Ray" in proc.stderr
    _one_shard_complete(out)


def test_the_scale_bench_reports_both_engines_at_1_and_2_workers(ray_session):
    from optistate_env.bench.scale import bench_scale

    out = bench_scale(seconds=0.3, per_worker=1, repeats=1, frames_per_batch=20)
    for w in (1, 2):
        for key in (f"local_{w}w_frames_per_s", f"local_{w}w_steady_frames_per_s",
                    f"ray_{w}w_frames_per_s", f"ray_over_local_steady_{w}w"):  # fmt: skip
            assert out[key] > 0, key
    assert ray.is_initialized()  # the bench leaves a Ray it did not start running
