"""optistate leaderboard: the suite's files and their refusals, ranked tables, the cache, failing
estimators, suite versions. Tiny runs: one scenario, one seed, about a second of walking."""

from __future__ import annotations

import importlib
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from optistate_env.study import leaderboard as lb
from optistate_env.study.leaderboard import load_scenario, load_suite, run_leaderboard

GOOD = """\
terrain: flat
seeds: [0, 1, 2]
duration: 60.0
commands: {mode: random}
"""


def _scenario(tmp_path: Path, text: str, name: str = "s") -> Path:
    p = tmp_path / f"{name}.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_the_shipped_suite():
    suite = load_suite()
    assert suite.version and len(suite.scenarios) >= 10
    terrains = [s.terrain for s in suite.scenarios[:4]]
    assert terrains == ["flat", "slippery", "incline", "rough"]
    for s in suite.scenarios:
        assert len(s.seeds) >= 3 and 60.0 <= s.duration <= 120.0, s.name
    assert suite.scenario("payload").disturbances["payload"] > 0
    assert suite.scenario("slip_patch").disturbances["slip_friction"] == pytest.approx(0.1)
    assert {"imu_bias_at", "encoder_dead_at", "nan_at"} <= {
        k for s in suite.scenarios for k in s.faults
    }
    quick = suite.select(scenarios="flat,push", seeds=[4], duration=2.0)
    assert [(s.name, s.seeds, s.duration) for s in quick.scenarios] == [
        ("flat", (4,), 2.0),
        ("push", (4,), 2.0),
    ]
    assert quick.selection == {"scenarios": ["flat", "push"], "seeds": [4], "duration": 2.0}


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (GOOD + "speed: 3\n", "speed"),
        (GOOD.replace("duration: 60.0", "duration: -5"), "duration"),
        (GOOD.replace("terrain: flat\n", ""), "terrain"),
        (GOOD.replace("terrain: flat", "terrain: lava"), "terrain"),
        (GOOD.replace("seeds: [0, 1, 2]", "seeds: []"), "seeds"),
        (GOOD.replace("{mode: random}", "{mode: random, vx_range: [1.0]}"), "commands.vx_range"),
        (GOOD.replace("{mode: random}", "{mode: random, speed: 1}"), "speed"),
        (GOOD + "disturbances: {push_speed: 5.0}\n", "push_speed"),
        (GOOD + "disturbances: {colour: red}\n", "colour"),
        (GOOD + "disturbances: {slip_at: [70.0, 5.0]}\n", "disturbances.slip_at"),
        (GOOD + "faults: {nan_at: 100.0}\n", "faults.nan_at"),
        (GOOD + "faults: {encoder_dead_joint: 12, encoder_dead_at: 1.0}\n", "encoder_dead_joint"),
    ],
)
def test_a_bad_scenario_file_names_the_key(tmp_path, text, key):
    path = _scenario(tmp_path, text)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")) as err:
        load_scenario(path)
    assert "'s'" in str(err.value)  # and the scenario


def test_a_good_scenario_file(tmp_path):
    s = load_scenario(_scenario(tmp_path, GOOD + "faults: {nan_at: 20.0}\n"))
    assert (s.terrain, s.seeds, s.duration) == ("flat", (0, 1, 2), 60.0)
    assert s.env_options() == {"faults": {"nan_at": 20.0}}
    assert s.command_config().mode == "random"


def _counting(monkeypatch) -> dict[str, list]:
    calls: dict[str, list] = {"run_trial": [], "replay": []}
    run_trial, replay = lb.run_trial, lb.replay

    def counted_trial(estimator, *args, **kwargs):
        calls["run_trial"].append((getattr(estimator, "label", estimator), kwargs["feedback"]))
        return run_trial(estimator, *args, **kwargs)

    def counted_replay(rec, est, *args, **kwargs):
        calls["replay"].append(type(est.est).__name__)
        return replay(rec, est, *args, **kwargs)

    monkeypatch.setattr(lb, "run_trial", counted_trial)
    monkeypatch.setattr(lb, "replay", counted_replay)
    return calls


def _tiny(**kw):
    return load_suite().select(scenarios=["flat"], seeds=[0], duration=kw.pop("duration", 1.0))


def test_ranked_tables_and_plots_then_only_the_new_estimator_runs(tmp_path, monkeypatch):
    calls = _counting(monkeypatch)
    out = tmp_path / "lb"
    kw = {"workers": 1, "progress": False}
    doc = run_leaderboard(_tiny(), "linear_kf,inekf:invariant", out, **kw)
    assert sorted(calls["run_trial"]) == [
        ("invariant", "action"),
        ("linear_kf", "action"),
        ("truth", "truth"),  # the recording: truth fed to the MPC
    ]
    assert len(calls["replay"]) == 2
    flat = doc["scenarios"]["flat"]
    assert [r["rank"] for r in flat["open_loop"]] == [1, 2]
    assert sorted(r["estimator"] for r in flat["open_loop"]) == ["invariant", "linear_kf"]
    ates = [r["ate_m"] for r in flat["open_loop"]]
    assert ates == sorted(ates) and all(np.isfinite(ates))
    for r in flat["open_loop"]:
        assert set(r["rmse"]) >= {"theta_z", "v_x", "mean"} and "rpe_1m" in r
    assert [r["rank"] for r in flat["closed_loop"]] == [1, 2]
    assert {"falls", "left_terrain", "vel_rmse", "est_rmse"} <= set(flat["closed_loop"][0])
    on_disk = json.loads((out / "leaderboard.json").read_text())
    assert on_disk["suite"]["version"] == load_suite().version
    assert on_disk["suite"]["scenarios"]["flat"]["duration"] == 1.0
    assert on_disk["overall"]["open_loop"][0]["rank"] == 1
    md = (out / "leaderboard.md").read_text()
    assert "## Overall" in md and "## flat" in md
    assert "| 1 | " + flat["open_loop"][0]["estimator"] + " |" in md
    for p in ("plots/flat.png", "plots/ate.png"):
        assert (out / p).stat().st_size > 1000 and p in md

    calls["run_trial"].clear(), calls["replay"].clear()
    doc = run_leaderboard(_tiny(), "linear_kf,inekf:invariant,optistate_kf", out, **kw)
    assert calls["run_trial"] == [("optistate_kf", "action")]  # nothing else ran again
    assert calls["replay"] == ["OptiStateKF"]
    assert doc["run"]["results_cached"] == 4 and doc["run"]["results_run"] == 2
    assert doc["run"]["code"] == lb.code_version() and doc["run"]["cached_code"] == []
    assert all(r["code"] == doc["run"]["code"] for r in doc["scenarios"]["flat"]["runs"])
    assert len(doc["scenarios"]["flat"]["open_loop"]) == 3


PLUGIN = """
import numpy as np
from optistate_env.estimation.base import Estimator


class Faulty(Estimator):
    name = "faulty"

    def __init__(self, robot, after=40, how="raise"):
        super().__init__()
        self.after, self.how, self.k = after, how, 0

    def reset(self, x0=None):
        self.state = np.zeros(12) if x0 is None else np.array(x0, dtype=float)
        self.k = 0

    def step(self, reading, forces_w, contact):
        self.k += 1
        if self.k > self.after:
            if self.how == "raise":
                raise RuntimeError("boom")
            self.state = np.full(12, np.nan)
        return self.state.copy()


def boom(robot, **options):
    return Faulty(robot, how="raise", **options)


def nanny(robot, **options):
    return Faulty(robot, how="nan", **options)
"""


@pytest.mark.filterwarnings("ignore::optistate_env.envs.base.ActionSubstitutedWarning")
def test_a_faulty_plugin_is_a_failure_row_and_the_others_are_ranked(tmp_path, monkeypatch):
    (tmp_path / "faultyplug.py").write_text(PLUGIN)
    info = tmp_path / "faultyplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: faultyplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[optistate.estimators]\nboom = faultyplug:boom\nnanny = faultyplug:nanny\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    doc = run_leaderboard(_tiny(duration=0.6), "all", tmp_path / "lb", workers=1, progress=False)
    flat = doc["scenarios"]["flat"]
    rows = {r["estimator"]: r for r in flat["open_loop"]}
    assert {"boom", "nanny", "linear_kf", "inekf", "optistate_kf"} <= set(rows)
    assert "truth" not in rows  # the open loop's reference
    assert rows["boom"]["status"] == "failed" and rows["boom"]["rank"] is None
    assert "raised RuntimeError: boom at t = 0.20 s" in rows["boom"]["reason"]
    assert "non-finite estimate from t = 0.20 s" in rows["nanny"]["reason"]
    ranked = [r["estimator"] for r in flat["open_loop"] if r["rank"] is not None]
    assert sorted(ranked) == ["inekf", "linear_kf", "optistate_kf"]
    assert [r["estimator"] for r in flat["open_loop"][-2:]] == ["boom", "nanny"]
    closed = {r["estimator"]: r for r in flat["closed_loop"]}
    assert closed["truth"].get("reference") and closed["truth"]["status"] == "ok"
    assert closed["boom"]["status"] == "failed" and "boom" in closed["boom"]["reason"]
    assert closed["nanny"]["status"] == "failed"
    assert closed["linear_kf"]["rank"] is not None
    md = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "| — | boom | **failed**: seed 0: raised RuntimeError: boom" in md
    over = {r["estimator"]: r for r in doc["overall"]["open_loop"]}
    assert over["boom"]["failed_scenarios"] == ["flat"]
    assert over["boom"]["mean_rank"] == len(over)  # a failure counts as the last rank


def test_results_of_another_suite_version_are_refused(tmp_path):
    out = tmp_path / "lb"
    out.mkdir()
    suite = _tiny()
    (out / "leaderboard.json").write_text(json.dumps({"suite": {"version": "0-old"}}))
    with pytest.raises(ValueError, match=r"suite version '0-old'.*version '" + suite.version):
        run_leaderboard(suite, "linear_kf", out, workers=1, progress=False)
    with pytest.raises(ValueError, match="not compared"):
        lb.load_results(out, version=suite.version)
    assert lb.load_results(out)["suite"]["version"] == "0-old"  # read, not compared


def test_the_cache_keys_follow_the_settings():
    suite = load_suite()
    flat = suite.scenario("flat")
    k = lb.recording_key(suite.version, None, flat, 0)
    assert k == lb.recording_key(suite.version, None, flat, 0)
    assert k != lb.recording_key(suite.version, None, flat, 1)
    assert k != lb.recording_key("another", None, flat, 0)
    short = suite.select(duration=10.0).scenario("flat")
    assert k != lb.recording_key(suite.version, None, short, 0)
    from optistate_env.estimators import EstimatorSpec

    a, b = EstimatorSpec("linear_kf", "a"), EstimatorSpec("linear_kf", "b")
    assert lb.result_key(k, "open", a) == lb.result_key(k, "open", b)  # labels are not keys
    assert lb.result_key(k, "open", a) != lb.result_key(k, "closed", a)


def test_the_command_line(tmp_path):
    from optistate_env.cli import main

    out = tmp_path / "cli"
    args = ["leaderboard", "scenarios=flat", "seeds=0", "duration=0.5", "estimators=linear_kf",
            f"out={out}", "workers=1", "progress=false", "plots=false"]  # fmt: skip
    assert main(args) == 0
    doc = json.loads((out / "leaderboard.json").read_text())
    assert doc["run"]["settings"]["seeds"] == [0] and doc["plots"] == []
    assert main(["leaderboard", "scenarios=lava", f"out={out}"]) == 2
    assert main(["leaderboard", "seeds=-1", f"out={out}"]) == 2


def test_run_trial_refuses_env_options_it_sets_itself():
    with pytest.raises(ValueError, match=r"env_options: \['terrain'\]"):
        lb.run_trial("linear_kf", "flat", 0, 0.1, env_options={"terrain": "rough"})
