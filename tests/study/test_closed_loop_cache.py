"""The closed-loop sweep's trial cache (``engine=local``): an interrupted sweep resumes with the
trials it had not finished and gives the metrics of a sweep run in one go; the keys follow what
a trial depends on. On Ray: tests/study/test_ray_fanout.py."""

from __future__ import annotations

import json

import pytest

from optistate_env.estimators import EstimatorSpec
from optistate_env.study import closed_loop as cl

TRIALS = (["truth", "linear_kf:lkf"], ["flat"], [0, 1])


@pytest.fixture
def counted(monkeypatch):
    """The trials run, as (label, seed); ``fail_at`` makes that trial raise."""
    real = cl.run_trial
    calls: list[tuple[str, int]] = []
    state = {"fail_at": None}

    def run_trial(spec, terrain, seed, seconds, **kw):
        if (spec.label, seed) == state["fail_at"]:
            raise RuntimeError("the machine went away")
        calls.append((spec.label, seed))
        return real(spec, terrain, seed, seconds, **kw)

    monkeypatch.setattr(cl, "run_trial", run_trial)
    monkeypatch.setattr(cl, "code_version", lambda: "test")  # another agent may commit meanwhile
    return calls, state


def test_an_interrupted_sweep_resumes_with_the_trials_it_lacks(tmp_path, counted):
    calls, state = counted
    cache = tmp_path / "cache"
    state["fail_at"] = ("lkf", 0)  # the third trial of four
    with pytest.raises(RuntimeError, match="went away") as e:
        cl.run_trials(*TRIALS, seconds=0.5, progress=False, cache=cache)
    assert "closed-loop trial: lkf on flat, seed 0" in "".join(e.value.__notes__)
    assert calls == [("truth", 0), ("truth", 1)] and len(list(cache.glob("*.json"))) == 2
    state["fail_at"] = None
    calls.clear()
    metrics, rows = cl.run_trials(*TRIALS, seconds=0.5, progress=False, cache=cache)
    assert calls == [("lkf", 0), ("lkf", 1)]  # only what the cache lacked
    one_go, one_go_rows = cl.run_trials(*TRIALS, seconds=0.5, progress=False)
    assert metrics == one_go
    assert [(r["estimator"], r["seed"], r["trajectory"]) for r in rows] == [
        (r["estimator"], r["seed"], r["trajectory"]) for r in one_go_rows
    ]
    calls.clear()
    cl.run_trials(*TRIALS, seconds=0.5, progress=False, cache=cache)
    assert calls == []
    cl.run_trials(*TRIALS, seconds=0.5, progress=False, cache=cache, fresh=True)
    assert len(calls) == 4
    # a label is not part of the key: the cached row is shown under the new one
    calls.clear()
    m, rows = cl.run_trials(["linear_kf:other"], ["flat"], [0], 0.5, progress=False, cache=cache)
    assert calls == [] and list(m) == ["other"] and rows[0]["estimator"] == "other"


def test_the_trial_keys_follow_what_a_trial_depends_on(tmp_path):
    spec = EstimatorSpec("linear_kf", "a")

    def key(code="c", **kw):
        t = {"spec": spec, "terrain": "flat", "seed": 0, "seconds": 1.0, "feedback": "action",
             "checkpoint": None, "encoder": None, "robot": None, **kw}  # fmt: skip
        return cl.trial_key(cl._Trial(**t), code)

    k = key()
    assert k == key(spec=EstimatorSpec("linear_kf", "b"))  # labels are not keys
    for other in ({"seed": 1}, {"seconds": 2.0}, {"terrain": "rough"}, {"feedback": "kf"},
                  {"robot": "tests/assets/anymal_like.xml"},
                  {"spec": EstimatorSpec("linear_kf", "a", {"x": 1})}):  # fmt: skip
        assert key(**other) != k, other
    assert key(code="d") != k
    assert key(checkpoint="x.pt") == k  # a checkpoint matters to a gru instance only
    ckpt = tmp_path / "gru.pt"
    ckpt.write_bytes(b"one")
    gru = EstimatorSpec("gru", "gru")
    before = key(spec=gru, checkpoint=str(ckpt))
    ckpt.write_bytes(b"two")  # retrained in place: another key
    assert key(spec=gru, checkpoint=str(ckpt)) != before


def test_the_command_keeps_its_trials_and_refuses_bad_workers(tmp_path, counted):
    from optistate_env.cli import main

    calls, _ = counted
    out = tmp_path / "cl"
    args = ["closed-loop", "estimators=linear_kf", "terrain=flat", "seeds=0", "seconds=0.5",
            f"out={out}", "progress=false"]  # fmt: skip
    assert main(args) == 0 and calls == [("linear_kf", 0)]
    first = json.loads((out / "closed_loop.json").read_text())
    assert main(args) == 0 and calls == [("linear_kf", 0)]  # from out/cache
    assert json.loads((out / "closed_loop.json").read_text())["metrics"] == first["metrics"]
    assert main([*args, "workers=0"]) == 2
