"""Imported robot logs as leaderboard scenarios: a short simulated recording exported to the
benchmark CSV and imported back is a scenario of a tiny suite beside a simulated one; ranked in
the open loop, its closed loop skipped with the reason; a log without truth, and unknown keys,
refused."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pytest

from optistate_env.logs.csvlog import export_csv, import_csv
from optistate_env.study.leaderboard import load_scenario, load_suite, run_leaderboard
from optistate_env.study.leaderboard_report import LOG_CLOSED_LOOP


@pytest.fixture(scope="module")
def logs(tmp_path_factory, builtin_robot) -> dict[str, Path]:
    """An imported log with truth and one without, from a 1.5 s truth-fed trial."""
    from optistate_env.study.trial import run_trial

    root = tmp_path_factory.mktemp("logs")
    rec = run_trial("optistate_kf", "flat", 0, 1.5, feedback="truth", robot=builtin_robot,
                    record=True)["recording"]  # fmt: skip
    export_csv(rec, builtin_robot, root / "csv")
    import_csv(root / "csv", builtin_robot, root / "walk", progress=False)
    (root / "csv" / "groundtruth.csv").unlink()
    import_csv(root / "csv", builtin_robot, root / "no_truth", progress=False)
    return {"walk": root / "walk", "no_truth": root / "no_truth"}


def _write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / f"{name}.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_a_log_scenario_is_ranked_and_its_closed_loop_skipped(tmp_path, logs):
    suite_dir = tmp_path / "suite"
    _write(suite_dir, "suite", 'version: "t1"\nname: tiny\nscenarios: [flat, walk]\n')
    _write(suite_dir, "flat", "terrain: flat\nseeds: [0]\nduration: 0.5\n")
    _write(suite_dir, "walk", f"log: {logs['walk']}\ndescription: a walk, exported and imported\n")
    suite = load_suite(suite_dir)
    walk = suite.scenario("walk")
    assert walk.log == str(logs["walk"].resolve()) and walk.seeds == (0,)
    assert walk.duration == pytest.approx(1.5, abs=0.01)
    rel = os.path.relpath(logs["walk"], tmp_path / "x")  # from the scenario file's folder
    assert load_scenario(_write(tmp_path / "x", "rel", f"log: {rel}\n")).log == walk.log
    assert suite.select(seeds=[3]).scenario("walk").seeds == (0,)  # a log is one run

    out = tmp_path / "lb"
    doc = run_leaderboard(suite, "truth,linear_kf,inekf", out, workers=1, progress=False)
    sc = doc["scenarios"]["walk"]
    ranked = [(r["estimator"], r["rank"], r["status"]) for r in sc["open_loop"]]
    assert sorted(r for _, r, _ in ranked) == [1, 2], ranked
    assert all(status == "ok" for _, _, status in ranked)
    assert all(r["ate_m"] < 0.5 for r in sc["open_loop"])
    assert sc["closed_loop"] == [] and sc["closed_loop_skipped"] == LOG_CLOSED_LOOP
    assert not [r for r in sc["runs"] if r["mode"] == "closed"]
    assert doc["scenarios"]["flat"]["closed_loop"][0]["reference"]  # the simulated one: intact
    overall = {r["estimator"]: r for r in doc["overall"]["open_loop"]}
    assert set(overall["inekf"]["ranks"]) == {"flat", "walk"}
    assert all(r["failed_scenarios"] == [] for r in doc["overall"]["closed_loop"])

    md = (out / "leaderboard.md").read_text()
    section = md.split("## walk")[1]
    assert f"imported log {walk.log}" in section
    assert "Closed loop:\n\nSkipped: the closed loop is impossible on a log" in section
    assert "| 1 | " in section.split("Closed loop:")[0]
    assert "without the log scenarios walk" in md
    saved = json.loads((out / "leaderboard.json").read_text())["scenarios"]["walk"]
    assert saved["settings"]["log"] == walk.log and saved["closed_loop_skipped"] == LOG_CLOSED_LOOP

    # a second run takes the log scenario's results from the cache
    again = run_leaderboard(suite, "linear_kf,inekf", out, workers=1, progress=False, plots=False)
    assert again["run"]["jobs_run"] == 0


def test_log_scenarios_refused(tmp_path, logs):
    folder = tmp_path / "s"
    with pytest.raises(ValueError, match=r"'nt'.*log: .* has no ground truth \(no ground truth"):
        load_scenario(_write(folder, "nt", f"log: {logs['no_truth']}\n"))
    with pytest.raises(ValueError, match=r"'k'.*a log scenario.*terrain"):
        load_scenario(_write(folder, "k", f"log: {logs['walk']}\nterrain: flat\n"))
    with pytest.raises(ValueError, match=r"'m'.*log: .* is not an imported log"):
        load_scenario(_write(folder, "m", f"log: {tmp_path}\n"))
    with pytest.raises(ValueError, match=r"'d'.*duration"):
        load_scenario(_write(folder, "d", f"log: {logs['walk']}\nduration: 60.0\n"))
    # the simulated scenario's schema still refuses unknown keys
    with pytest.raises(ValueError, match="speed"):
        load_scenario(_write(folder, "u", "terrain: flat\nseeds: [0]\nduration: 1.0\nspeed: 3\n"))


def test_a_log_of_another_robot_fails_its_scenario_with_the_reason(tmp_path, logs):
    """The suite's robot is not the one the log was imported for: every estimator of the log
    scenario fails with the reason, nothing crashes, no closed loop runs."""
    from tests.conftest import SECOND_ROBOT

    suite_dir = tmp_path / "suite"
    _write(suite_dir, "suite", f'version: "t1"\nscenarios: [walk]\nrobot: {SECOND_ROBOT}\n')
    _write(suite_dir, "walk", f"log: {logs['walk']}\n")
    doc = run_leaderboard(load_suite(suite_dir), "linear_kf", tmp_path / "lb", workers=1,
                          progress=False, plots=False)  # fmt: skip
    (row,) = doc["scenarios"]["walk"]["open_loop"]
    assert row["status"] == "failed" and row["rank"] is None
    assert "the log raised ValueError: the log" in row["reason"]
    assert "was imported for the robot" in row["reason"]
    assert doc["run"]["jobs_run"] == 1
