"""``engine=ray`` for the fanned-out commands, on a local Ray with 2 CPUs: the fan-out itself
(each item once; a killed worker's item run again, nothing duplicated), the leaderboard and the
closed-loop trials (the same results as ``engine=local``; a sweep resumes from its cache), the
study's stages and DAgger's collections (engine and address are run settings, not recorded
ones), and unreachable addresses refused quickly with nothing written (docs/scale.md)."""

from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from optistate_env.data.fanout import fan_out  # noqa: E402  (after the importorskip)
from optistate_env.study import closed_loop as cl  # noqa: E402
from optistate_env.study import reproduce as rp  # noqa: E402
from optistate_env.study.leaderboard import load_suite, run_leaderboard  # noqa: E402

UNREACHABLE = "127.0.0.1:1"  # nothing listens on port 1


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray with 2 CPUs for the module (its workers stay warm between tests)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _timeless(obj) -> str:
    """``obj`` as JSON without its wall-clock fields (they differ from run to run; NaN is
    equal to NaN there)."""

    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if "wall" not in k}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    return json.dumps(strip(obj), sort_keys=True)


# -- the fan-out -------------------------------------------------------------------------------
def _square_or_raise(x: int) -> tuple[int, int]:
    if x == 3:
        raise KeyError("three")
    return x * x, os.getpid()


def test_each_item_once_with_its_result_or_its_own_error(ray_session):
    got = list(fan_out(_square_or_raise, range(5), engine="ray", workers=2, progress=False))
    assert sorted(item for item, _ in got) == [0, 1, 2, 3, 4]
    by_item = dict(got)
    assert isinstance(by_item[3], KeyError) and "three" in str(by_item[3])  # not retried
    assert {k: v[0] for k, v in by_item.items() if k != 3} == {0: 0, 1: 1, 2: 4, 4: 16}
    assert os.getpid() not in {v[1] for k, v in by_item.items() if k != 3}  # in Ray workers


def _killing_its_worker_once(marks: str, victim: int):
    """An item function that logs every attempt and kills its own worker process at the first
    attempt of item ``victim``."""

    def fn(x: int) -> tuple[int, int]:
        pid = os.getpid()
        with open(os.path.join(marks, "attempts"), "a") as f:
            f.write(f"{x} {pid}\n")
        if x == victim:
            try:
                fd = os.open(os.path.join(marks, "killed"), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pass
            else:
                os.write(fd, str(pid).encode())
                os.close(fd)
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        return 10 * x, pid

    return fn


def test_a_killed_worker_s_item_runs_again_and_nothing_is_duplicated(tmp_path, ray_session):
    marks = tmp_path / "marks"
    marks.mkdir()
    got = list(fan_out(_killing_its_worker_once(str(marks), victim=1), range(4), engine="ray",
                       workers=2, progress=False))  # fmt: skip
    killed = int((marks / "killed").read_text())
    attempts = [line.split() for line in (marks / "attempts").read_text().splitlines()]
    assert sorted(int(x) for x, _ in attempts) == [0, 1, 1, 2, 3]  # item 1 ran twice
    assert sorted(item for item, _ in got) == [0, 1, 2, 3]  # each yielded once
    results = dict(got)
    assert {k: v[0] for k, v in results.items()} == {0: 0, 1: 10, 2: 20, 3: 30}
    assert results[1][1] != killed  # the retry ran in another worker process


# -- the leaderboard ---------------------------------------------------------------------------
def _tiny_suite():
    return load_suite().select(scenarios=["flat"], seeds=[0], duration=1.0)


def test_the_leaderboard_on_ray_gives_the_local_results_and_resumes(tmp_path, ray_session):
    kw = {"progress": False, "plots": False}
    local = run_leaderboard(_tiny_suite(), "linear_kf,inekf", tmp_path / "local", workers=1, **kw)
    on_ray = run_leaderboard(_tiny_suite(), "linear_kf,inekf", tmp_path / "ray", workers=2,
                             engine="ray", **kw)  # fmt: skip
    assert on_ray["run"]["engine"] == "ray" and on_ray["run"]["jobs_run"] == 3
    for key in ("scenarios", "overall"):
        assert _timeless(on_ray[key]) == _timeless(local[key])

    def md(name: str) -> list[str]:
        text = (tmp_path / name / "leaderboard.md").read_text()
        return [line for line in text.splitlines() if "Wall time" not in line]

    assert md("ray") == md("local")
    # every result is in the cache: a second run (an interrupted one would too) runs nothing
    again = run_leaderboard(_tiny_suite(), "linear_kf,inekf", tmp_path / "ray", workers=2,
                            engine="ray", **kw)  # fmt: skip
    assert again["run"]["jobs_run"] == 0 and again["run"]["results_cached"] == 4
    assert _timeless(again["scenarios"]) == _timeless(local["scenarios"])


def test_the_leaderboard_refuses_an_unreachable_address_quickly(tmp_path):
    out = tmp_path / "lb"
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="cannot reach the Ray cluster at address") as e:
        run_leaderboard(_tiny_suite(), "linear_kf", out, engine="ray", address=UNREACHABLE,
                        progress=False)  # fmt: skip
    assert time.monotonic() - t0 < 30 and repr(UNREACHABLE) in str(e.value)
    assert not out.exists()


# -- closed-loop trials ------------------------------------------------------------------------
TRIALS = (["truth", "linear_kf"], ["flat"], [0, 1])


def test_closed_loop_trials_on_ray_give_the_local_metrics_and_resume(
    tmp_path, ray_session, monkeypatch
):
    monkeypatch.setattr(cl, "code_version", lambda: "test")  # another agent may commit meanwhile
    local_m, local_rows = cl.run_trials(*TRIALS, seconds=1.0, progress=False)
    cache = tmp_path / "cache"
    m, rows = cl.run_trials(*TRIALS, seconds=1.0, progress=False, engine="ray", workers=2,
                            cache=cache)  # fmt: skip
    assert m == local_m
    assert _timeless(rows) == _timeless(local_rows)  # in the same order
    files = sorted(cache.glob("*.json"))
    assert len(files) == 4
    # an interrupted sweep: one trial's result missing; only that one runs again
    files[0].unlink()
    kept = {p: p.stat().st_mtime_ns for p in files[1:]}
    m2, rows2 = cl.run_trials(*TRIALS, seconds=1.0, progress=False, engine="ray", workers=2,
                              cache=cache)  # fmt: skip
    assert files[0].exists() and {p: p.stat().st_mtime_ns for p in kept} == kept
    assert m2 == local_m and _timeless(rows2) == _timeless(local_rows)


def test_closed_loop_refuses_an_unreachable_address_quickly(tmp_path):
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="cannot reach the Ray cluster at address") as e:
        cl.run_trials(*TRIALS, seconds=1.0, progress=False, engine="ray", address=UNREACHABLE,
                      cache=tmp_path / "cache")  # fmt: skip
    assert time.monotonic() - t0 < 30 and repr(UNREACHABLE) in str(e.value)
    assert not (tmp_path / "cache").exists()


def test_the_closed_loop_command_on_ray(tmp_path, ray_session):
    from optistate_env.cli import main

    out = tmp_path / "cl"
    args = ["closed-loop", "estimators=linear_kf", "terrain=flat", "seeds=0", "seconds=0.5",
            f"out={out}", "engine=ray", "workers=2", "progress=false"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads((out / "closed_loop.json").read_text())
    assert doc["metrics"]["linear_kf"]["flat"]["trials"] == 1
    assert len(list((out / "cache").glob("*.json"))) == 1
    assert main([*args[:-3], "engine=spark"]) == 2


# -- the study ---------------------------------------------------------------------------------
def test_reproduce_s_engine_is_a_run_setting_and_reaches_every_fanned_out_stage(
    tmp_path, ray_session, monkeypatch
):
    seen: dict[str, dict] = {}

    def stage(name):  # a stand-in for the stage: how it was asked to run
        def run(study, s):
            seen[name] = dict(study.run)
            return name

        return run

    for name in rp.STAGES:
        monkeypatch.setitem(rp.STAGES, name, stage(name))
    out = tmp_path / "study"
    rp.reproduce({"profile": "tiny", "out": str(out)})
    assert {r["engine"] for r in seen.values()} == {"local"}
    doc = json.loads((out / "study.json").read_text())
    for stage in ("closed_loop", "video", "report"):
        doc["stages"].pop(stage)  # an interrupted study
    (out / "study.json").write_text(json.dumps(doc))
    seen.clear()
    resumed = rp.reproduce({"profile": "tiny", "out": str(out), "engine": "ray"})  # not refused
    assert list(seen) == ["closed_loop", "video", "report"]
    gcs = ray.get_runtime_context().gcs_address
    assert seen["closed_loop"] == {"engine": "ray", "address": gcs, "workers": 2}
    assert resumed["settings_hash"] == doc["settings_hash"] and "engine" not in resumed["settings"]
    assert ray.is_initialized()  # a Ray the study did not start is left running


def test_the_study_s_collect_stage_passes_the_engine_to_collect(tmp_path, monkeypatch):
    got = {}
    monkeypatch.setattr(rp, "collect", lambda cfg: got.update(cfg) or {})
    settings = rp.settings_for("tiny")
    run = {"engine": "ray", "address": "10.0.0.1:6379", "workers": 8}
    rp._stage_collect(rp.Study(tmp_path / "s", "tiny", settings, run), settings)
    assert (got["engine"], got["address"], got["workers"]) == ("ray", "10.0.0.1:6379", 8)
    got.clear()
    rp._stage_collect(rp.Study(tmp_path / "t", "tiny", settings), settings)
    assert "engine" not in got and got["workers"] == settings["collect"]["workers"]


def test_the_gru_variants_train_as_ray_tasks_into_the_same_results(
    tmp_path, ray_session, monkeypatch
):
    from trainers import train_gru

    def fake_train(cfg):  # a stand-in for the training: what it was given, and where it ran
        return {"variant": cfg["model"]["variant"], "base": cfg["model"]["base"],
                "out": cfg["logger"]["out"], "steps": cfg["optim"]["steps"],
                "pid": os.getpid()}  # fmt: skip

    monkeypatch.setattr(train_gru, "train", fake_train)
    settings = rp.settings_for("tiny")
    # the best-base model (choose_base's result): one more item of the same fan-out
    choice = {"base": "linear_kf", "variant": "no_vision", "trained": True,
              "label": "gru_best_base", "gru": "no_vision_linear_kf"}  # fmt: skip
    local_study = rp.Study(tmp_path / "a", "tiny", settings)
    local_study.record("choose_base", choice, 0.0)
    local = rp._stage_train_gru(local_study, settings)
    study = rp.Study(tmp_path / "b", "tiny", settings, {"engine": "ray", "address": None,
                                                          "workers": 2})  # fmt: skip
    study.record("choose_base", choice, 0.0)
    on_ray = rp._stage_train_gru(study, settings)
    assert list(on_ray) == list(local) == [*rp.VARIANTS, "no_vision_linear_kf"]
    keys = ("variant", "base", "steps")
    strip = {v: {k: r[k] for k in keys} for v, r in local.items()}
    assert {v: {k: r[k] for k in keys} for v, r in on_ray.items()} == strip
    assert {r["pid"] for r in local.values()} == {os.getpid()}
    assert os.getpid() not in {r["pid"] for r in on_ray.values()}  # four Ray tasks
    assert on_ray["no_kf"]["out"] == str(tmp_path / "b" / "gru" / "no_kf")
    assert {v: r["base"] for v, r in on_ray.items()} == {
        "full": "optistate_kf", "no_kf": "optistate_kf", "no_vision": "optistate_kf",
        "no_vision_linear_kf": "linear_kf"}  # fmt: skip
    assert on_ray["no_vision_linear_kf"]["out"] == str(
        tmp_path / "b" / "gru" / "no_vision_linear_kf"
    )
    choice["trained"], choice["base"], choice["gru"] = False, "optistate_kf", "no_vision"
    again = rp.Study(tmp_path / "c", "tiny", settings)
    again.record("choose_base", choice, 0.0)
    assert list(rp._stage_train_gru(again, settings)) == list(rp.VARIANTS)  # not twice


def test_reproduce_refuses_an_unreachable_address_and_writes_nothing(tmp_path):
    out = tmp_path / "study"
    with pytest.raises(ValueError, match="cannot reach the Ray cluster at address"):
        rp.reproduce({"profile": "tiny", "out": str(out), "engine": "ray",
                      "address": UNREACHABLE})  # fmt: skip
    assert not out.exists()
    with pytest.raises(ValueError, match="engine: expected one of"):
        rp.reproduce({"profile": "tiny", "out": str(out), "engine": "spark"})


# -- DAgger ------------------------------------------------------------------------------------
def test_dagger_collects_on_ray_and_resumes_on_either_engine(tmp_path, ray_session):
    from optistate_env.study.dagger import dagger

    cfg = {"out": str(tmp_path / "dg"), "rounds": 1, "terrains": "flat", "trajectories": 2,
           "seconds": 0.5, "steps": 4, "eval_every": 4, "heldout_seconds": 1.0,
           "workers": 2, "progress": False, "engine": "ray"}  # fmt: skip
    doc = dagger(cfg)
    out = Path(cfg["out"])
    assert len(doc["rounds"]) == 1 and len(doc["rounds"][0]["trajectories"]) == 2
    recorded = json.loads((out / "rounds.json").read_text())["settings"]
    assert "engine" not in recorded and "address" not in recorded
    for ds in ("dataset", "heldout"):
        shards = json.loads((out / ds / "meta.json").read_text())["shards"]
        assert [s["config"]["engine"] for s in shards] == ["ray"]
    # resumed with the other engine: accepted, nothing left to do
    again = dagger({**cfg, "engine": "local", "resume": True})
    assert _timeless(again["rounds"]) == _timeless(doc["rounds"])


@pytest.mark.slow  # two tiny studies, about 70 s on 2 cores
def test_the_tiny_study_on_ray_gives_the_local_report(tmp_path, ray_session):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    rp.reproduce({"profile": "tiny", "out": str(local)})
    doc = rp.reproduce({"profile": "tiny", "out": str(on_ray), "engine": "ray"})
    assert list(doc["stages"]) == list(rp.STAGES)
    shards = json.loads((on_ray / "dataset" / "meta.json").read_text())["shards"]
    assert [s["config"]["engine"] for s in shards] == ["ray"]
    trials = doc["stages"]["closed_loop"]["result"]  # {estimator: {terrain: {trials, ...}}}
    n = sum(m["trials"] for by_terrain in trials.values() for m in by_terrain.values())
    assert len(trials) == 6  # truth, the two filters, the paper's, best-base and DAgger GRUs
    assert len(list((on_ray / "closed_loop_trials").glob("*.json"))) == n
    a, b = (json.loads((p / "metrics.json").read_text()) for p in (local, on_ray))
    a.pop("stage_seconds"), b.pop("stage_seconds")
    assert _timeless(b) == _timeless(a)  # the same data, models and trials

    def report(p: Path) -> str:  # without the stages' times
        return re.sub(r"Stages took .*", "", (p / "report.md").read_text())

    assert report(on_ray) == report(local)
