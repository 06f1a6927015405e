"""Endurance: a fall is explained and the run goes on; the cell's bookkeeping adds up; the bench
section and its settings."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from optistate_env.conventions import LEG_NAMES
from optistate_env.study import endurance as endurance_mod
from optistate_env.study.endurance import endurance, endurance_cell
from optistate_env.study.falls import FALL_CAUSES, FallWatch
from optistate_env.study.trial import run_trial


class _FlatWorld:
    """What FallWatch reads of a world: flat ground at z = 0, feet of radius 0.02."""

    def __init__(self, robot):
        self.robot = robot
        self.index = SimpleNamespace(foot_geoms=np.arange(4))
        self.data = SimpleNamespace(geom_xpos=np.zeros((4, 3)))
        self.terrain = SimpleNamespace(height=lambda x, y: 0.0)
        self.config = SimpleNamespace(fall_tilt=1.0)


def _watch(builtin_robot, moves, contact):
    """A FallWatch fed 100 ticks of 5 ms: foot ``i`` at height ``moves[i][1]`` sliding at
    ``moves[i][0]`` m/s, the gait's reference contact ``contact``."""
    world = _FlatWorld(builtin_robot)
    ctl = SimpleNamespace(last_contact=np.asarray(contact, dtype=float))
    w = FallWatch(SimpleNamespace(world=world, controller=ctl, dt=0.005))
    r = world.robot.legs[0].foot_radius
    for k in range(100):
        for i, (speed, lift) in enumerate(moves):
            world.data.geom_xpos[i] = [speed * 0.005 * k, 0.0, r + lift]
        w.record()
    return w


def test_a_sliding_stance_foot_is_a_slip_of_that_leg(builtin_robot):
    still = (0.0, 0.0)
    w = _watch(builtin_robot, [still, still, (1.0, 0.0), still], [1, 1, 1, 1])
    out = w.cause(np.zeros(12))
    assert out["cause"] == "slip" and out["leg"] == "RL"
    assert out["slip_seconds"][2] == pytest.approx(99 * 0.005)
    assert out["condition"] == "low"


def test_a_dragged_swing_foot_is_a_stumble(builtin_robot):
    still, lifted = (0.0, 0.0), (1.0, 0.05)  # a swing foot moving in the air is no stumble
    w = _watch(builtin_robot, [lifted, (0.8, 0.0), still, still], [0, 0, 1, 1])
    out = w.cause(np.array([1.2, 0.0] + [0.0] * 10))
    assert out["cause"] == "stumble" and out["leg"] == "FR"
    assert out["stumble_seconds"][0] == 0.0 and out["condition"] == "tilt"


def test_no_foot_at_fault_names_the_condition(builtin_robot):
    still = (0.0, 0.0)
    w = _watch(builtin_robot, [still] * 4, [1, 0, 0, 1])
    tilted = w.cause(np.array([0.0, -1.3] + [0.0] * 10))
    assert (tilted["cause"], tilted["leg"]) == ("tilt", None)


def test_a_real_fall_is_recorded_with_its_cause(builtin_robot):
    """A policy that keeps telling the MPC the robot is 0.3 m lower and pitched: it falls."""
    from optistate_env.study import trial

    def bad(spec, feedback, checkpoint):
        def policy(obs, info):
            x = np.asarray(info["true_state"], dtype=np.float32).copy()
            x[1] += 0.6
            return x

        return "optistate_kf", policy

    mp = pytest.MonkeyPatch()
    mp.setattr(trial, "_setup", bad)
    try:
        row = run_trial("truth", "flat", 0, 6.0, robot=builtin_robot)
    finally:
        mp.undo()
    assert row["fell"] and not row["left_terrain"]
    fall = row["fall"]
    assert fall["cause"] in FALL_CAUSES and fall["condition"] in ("tilt", "low")
    assert fall["leg"] in (None, *LEG_NAMES)
    assert fall["time"] == pytest.approx(row["seconds"]) and len(fall["position"]) == 3


def test_a_cell_goes_on_after_falls_and_errors(monkeypatch):
    """Scripted episodes: a fall, an exception, a ground left, then fine ones."""
    script = iter(["fall", "raise", "left", "ok", "ok"])
    calls = []

    def fake_trial(estimator, terrain, seed, seconds, **kw):
        calls.append((estimator, seed, seconds, kw["feedback"]))
        what = next(script)
        if what == "raise":
            raise RuntimeError("solver exploded")
        t = 3.0 if what in ("fall", "left") else seconds
        row = {"fell": what == "fall", "left_terrain": what == "left", "seconds": t,
               "vel_rmse": [0.1, 0.2, 0.3], "vel_ticks": 100, "substituted_ticks": 1,
               "mpc_fallbacks": 0, "pushes": [1.0, 2.5] if what == "fall" else [4.0]}  # fmt: skip
        if what == "fall":
            row["fall"] = {"time": t, "position": [1, 2, 0.1], "cause": "slip", "leg": "FL",
                           "condition": "low", "slip_seconds": [0.1, 0, 0, 0],
                           "stumble_seconds": [0, 0, 0, 0]}  # fmt: skip
        return row

    monkeypatch.setattr(endurance_mod, "run_trial", fake_trial)
    cell = endurance_cell("rough", "linear_kf", seconds=26.0, seed=7, episode_seconds=10.0)
    assert [c[1] for c in calls] == [7, 8, 9, 10, 11]  # a new seed after every end
    assert all(c[0] == "linear_kf" and c[3] == "action" for c in calls)
    assert cell["n_falls"] == 1 and cell["falls"][0]["seed"] == 7
    assert cell["falls"][0]["cause"] == "slip" and cell["falls"][0]["time"] == 3.0
    assert cell["errors"] == [{"seed": 8, "error": "RuntimeError: solver exploded"}]
    assert [e["seed"] for e in cell["left_terrain"]] == [9]
    assert cell["simulated_seconds"] == pytest.approx(26.0)
    assert cell["falls_per_hour"] == pytest.approx(3600.0 / 26.0)
    np.testing.assert_allclose(cell["vel_rmse"], [0.1, 0.2, 0.3])
    assert cell["substituted_ticks"] == 4
    # the fall at 3.0 s came 0.5 s after the push at 2.5 s: one failed push of five
    assert cell["pushes"] == 5 and cell["pushes_failed"] == 1
    assert cell["falls"][0]["after_push"] == pytest.approx(0.5)
    assert cell["push_recovery"] == pytest.approx(0.8)


def test_a_cell_whose_episodes_all_raise_ends(monkeypatch):
    def broken(*args, **kw):
        raise FloatingPointError("nan everywhere")

    monkeypatch.setattr(endurance_mod, "run_trial", broken)
    cell = endurance_cell("flat", "truth", seconds=100.0)
    assert cell["aborted"] == "3 episodes in a row raised" and len(cell["errors"]) == 3
    assert cell["simulated_seconds"] == 0.0 and math.isnan(cell["falls_per_hour"])


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="endurance seconds: expected a positive number"):
        endurance_cell("flat", "truth", seconds=-1.0)
    with pytest.raises(ValueError, match="unknown terrain"):
        endurance_cell("lava", "truth", seconds=1.0)
    with pytest.raises(ValueError, match="unknown estimator"):
        endurance_cell("flat", "kalman9000", seconds=1.0)
    from optistate_env.bench.endurance import bench_endurance

    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['hours'\]"):
        bench_endurance(hours=1)
    with pytest.raises(ValueError, match=r"push_speed: expected a number in \[0.0, 1.0\]"):
        bench_endurance(seconds=1.0, terrains="flat", feedbacks="truth", pushes=2.0)


def test_the_bench_pushes_every_cell_when_asked():
    from optistate_env.bench.endurance import bench_endurance

    out = bench_endurance(seconds=12.0, terrains="flat", feedbacks="truth", pushes=0.3, workers=1)
    (row,) = out["table"]
    assert 2 <= row["pushes"] <= 4  # the first after 1 s + U(3, 5) s, then every 3-5 s
    assert row["push_recovery"] == 1.0 and row["falls"] == 0


def test_a_short_grid_runs_every_cell():
    out = endurance(terrains="flat,rough", feedbacks="truth,linear_kf", seconds=2.0, workers=1)
    cells = {(c["terrain"], c["feedback"]) for c in out["cells"]}
    assert cells == {("flat", "truth"), ("flat", "linear_kf"), ("rough", "truth"),
                     ("rough", "linear_kf")}  # fmt: skip
    for row in out["table"]:
        assert row["falls"] == 0 and row["errors"] == 0
        assert math.isfinite(row["vel_rmse_mean"]) and row["hours"] == pytest.approx(2 / 3600)


@pytest.mark.slow
def test_five_minutes_on_flat_and_rough_without_a_fall():
    """The endurance benchmark on a short budget: the truth fed to the MPC, random commands,
    the ground following the robot (the one-hour figures: docs/study.md)."""
    out = endurance(terrains="flat,rough", feedbacks="truth", seconds=300.0, workers=2)
    for row in out["table"]:
        assert row["falls"] == 0 and row["left_terrain"] == 0 and row["errors"] == 0, row
        assert row["vel_rmse_mean"] < 0.15, row


@pytest.mark.slow
def test_pushes_are_recovered_while_trotting():
    """Trunk pushes of Δv 0.3 m/s over 0.1 s every 3-5 s in random horizontal directions."""
    push = {"disturbances": {"push_every": [3.0, 5.0], "push_speed": 0.3, "push_duration": 0.1}}
    cell = endurance_cell("rough", "truth", seconds=120.0, seed=100, env_options=push)
    assert cell["pushes"] >= 20
    assert cell["push_recovery"] == 1.0, cell["falls"]


def test_finished_cells_are_written_at_once_and_taken_back(monkeypatch, tmp_path, caplog):
    """A grid with cells_dir writes each cell as it ends; run again, it walks only the cells
    whose file is missing or was written with other settings."""
    walked = []

    def fake_trial(estimator, terrain, seed, seconds, **kw):
        walked.append((terrain, kw["feedback"], seconds))
        return {"fell": False, "left_terrain": False, "seconds": seconds,
                "vel_rmse": [0.1, 0.2, 0.3], "vel_ticks": 10, "substituted_ticks": 0,
                "mpc_fallbacks": 0, "pushes": []}  # fmt: skip

    monkeypatch.setattr(endurance_mod, "run_trial", fake_trial)
    out = endurance(terrains="flat,rough", feedbacks="truth", seconds=5.0, workers=1,
                    cells_dir=tmp_path)  # fmt: skip
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["builtin__flat__truth.json", "builtin__rough__truth.json"]
    assert len(walked) == 2 and out["settings"]["cells_taken"] == 0
    (tmp_path / "builtin__rough__truth.json").unlink()  # as if stopped during that cell
    again = endurance(terrains="flat,rough", feedbacks="truth", seconds=5.0, workers=1,
                      cells_dir=tmp_path)  # fmt: skip
    assert walked[2:] == [("rough", "truth", 5.0)] and again["settings"]["cells_taken"] == 1
    assert [r["terrain"] for r in again["table"]] == ["flat", "rough"]  # the grid's order
    # the flat cell read back whole (through JSON: push_recovery is NaN without pushes)
    assert json.dumps(again["cells"][0]) == json.dumps(out["cells"][0])
    # other settings (a longer walk): the file is not taken
    endurance(terrains="flat", feedbacks="truth", seconds=6.0, workers=1, cells_dir=tmp_path)
    assert walked[3:] == [("flat", "truth", 6.0)]
    # a cell made by other code is taken, with a warning naming both versions
    path = tmp_path / "builtin__flat__truth.json"
    old = json.loads(path.read_text())
    assert old["code"] == out["cells"][0]["code"]
    path.write_text(json.dumps(old | {"code": "0123456789ab"}))
    with caplog.at_level("WARNING"):
        endurance(terrains="flat", feedbacks="truth", seconds=6.0, workers=1, cells_dir=tmp_path)
    assert len(walked) == 4 and "made by code 0123456789ab" in caplog.text
    (tmp_path / "builtin__flat__truth.json").write_text("{not json")
    endurance(terrains="flat", feedbacks="truth", seconds=6.0, workers=1, cells_dir=tmp_path)
    assert walked[4:] == [("flat", "truth", 6.0)]
