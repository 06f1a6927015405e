"""``optistate reproduce``: the tiny profile end to end (the CI smoke test), resume, refusals."""

from __future__ import annotations

import json
import math

import pytest
import torch

from optistate_env.study.reproduce import PROFILES, STAGES, reproduce


def test_unknown_profile_lists_the_valid_ones(tmp_path):
    with pytest.raises(
        ValueError, match=r"profile: expected one of \['tiny', 'quick', 'standard', 'paper'\]"
    ):
        reproduce({"profile": "huge", "out": str(tmp_path / "s")})
    with pytest.raises(ValueError, match="unknown setting"):
        reproduce({"profil": "tiny", "out": str(tmp_path / "s")})


def test_foreign_or_broken_folders_are_refused_and_left_alone(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a study folder"):
        reproduce({"profile": "tiny", "out": str(foreign)})
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "study.json").write_text("{oops")
    with pytest.raises(ValueError, match="not valid JSON"):
        reproduce({"profile": "tiny", "out": str(broken)})
    other = tmp_path / "other"
    other.mkdir()
    (other / "study.json").write_text(json.dumps({"schema": "optistate-study/1",
                                                  "profile": "quick", "settings_hash": "x",
                                                  "stages": {}}))  # fmt: skip
    with pytest.raises(ValueError, match="profile 'quick'"):
        reproduce({"profile": "tiny", "out": str(other)})
    assert json.loads((other / "study.json").read_text())["profile"] == "quick"


def test_tiny_study_end_to_end_and_resume(tmp_path):
    out = tmp_path / "study"
    doc = reproduce({"profile": "tiny", "out": str(out)})
    assert list(doc["stages"]) == list(STAGES)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["profile"] == "tiny"
    rmse = metrics["heldout"]["rmse"]
    assert {
        "optistate_kf",
        "linear_kf",
        "gru",
        "gru_no_kf",
        "gru_no_vision",
    } <= set(rmse)
    assert set(rmse["optistate_kf"]) == {"flat", "rough", "all"}
    # the best classical filter, chosen on the training split, and the model over it
    choice = metrics["base_choice"]
    assert set(choice["rmse"]) == {"optistate_kf", "linear_kf", "inekf"}
    assert choice["base"] == min(choice["rmse"], key=lambda b: choice["rmse"][b]["mean"])
    assert len(choice["trajectories"]) == 4  # all train: the validation dataset is its own
    # the held-out dataset: its own trajectories, longer, from random poses, random commands
    from optistate_env.data.dataset import open_dataset

    train_ds, held_ds = open_dataset(out / "dataset"), open_dataset(out / "heldout")
    train_seeds = {r["seed"] for r in train_ds.trajectory_records().values()}
    held = list(held_ds.trajectory_records().values())
    assert len(held) == 2 and not train_seeds & {r["seed"] for r in held}
    settings = [held_ds.meta["settings"][r["settings_key"]] for r in held]
    assert all(c["start_pose"] == "random" and c["command"] == "random" for c in settings)
    assert all(c["seconds"] > 1.0 for c in settings)  # longer than the training ones
    # the GRUs' validation dataset: drawn as the held-out one, from seeds of its own; the GRUs
    # (the DAgger rounds' too) validate and calibrate μ on it, and every training trajectory trains
    val_ds = open_dataset(out / "validation")
    val = list(val_ds.trajectory_records().values())
    val_seeds = {r["seed"] for r in val}
    assert len(val) == 2 and not val_seeds & (train_seeds | {r["seed"] for r in held})
    assert {val_ds.meta["settings"][r["settings_key"]]["start_pose"] for r in val} == {"random"}
    assert val_ds.latents is not None  # encoded, for the vision variants
    gru_metrics = json.loads((out / "gru" / "full" / "metrics.json").read_text())
    assert gru_metrics["test_trajectories"] == val_ds.trajectory_ids().tolist()
    assert gru_metrics["train_trajectories"] == train_ds.trajectory_ids().tolist()
    round_cfg = torch.load(out / "dagger" / "round_0" / "best.pt", weights_only=True)["config"]
    assert round_cfg["data"]["validation"] == str(out / "validation")
    starts = held_ds.ticks["true_state"][torch.tensor([0, -1])]
    assert float(starts[0, 3:5].abs().max()) > 0.05  # not at the origin
    tr = metrics["heldout"]["trajectory"]
    assert set(tr["gru"]) == {"flat", "rough", "all"} and tr["gru"]["all"]["trajectories"] == 2
    assert math.isfinite(tr["optistate_kf"]["all"]["ate_m"])
    assert "Trajectory measures per terrain" in (out / "report.md").read_text()
    best = metrics["models"]["best_base"]
    assert metrics["models"]["paper"] == {"label": "gru", "variant": "full",
                                          "base": "optistate_kf", "trained": True,
                                          "checkpoint": "gru/full/best.pt"}  # fmt: skip
    assert best["base"] == choice["base"] and best["variant"] == "no_vision"
    assert best["label"] in rmse and (out / best["checkpoint"]).exists()
    assert metrics["heldout"]["base"][best["label"]] == best["base"]
    if best["trained"]:
        assert best["label"] == "gru_best_base"
        assert best["checkpoint"] == f"gru/no_vision_{best['base']}/best.pt"
        assert best["base"] in rmse  # its filter is scored beside it
    else:
        assert best["base"] == "optistate_kf" and best["label"] == "gru_no_vision"
    # the best classical filter feeds the MPC too, beside the models over it
    assert set(metrics["closed_loop"]) == {"truth", "optistate_kf", "linear_kf", "gru",
                                           best["label"], "gru_dagger", best["base"]}  # fmt: skip
    # the DAgger rounds: a no-vision model from closed-loop data, held out on the same seeds
    dg = doc["stages"]["dagger"]["result"]
    assert dg["label"] == "gru_dagger" and (out / dg["checkpoint"]).exists()
    assert len(dg["rounds"]) == 1 and dg["rounds"][0]["policy"] == "truth"
    assert metrics["models"]["dagger"]["checkpoint"] == dg["checkpoint"]
    assert metrics["models"]["dagger"]["base"] == choice["base"]  # the rounds' filter
    assert "DAgger rounds" in (out / "report.md").read_text()
    base_mean = dg["rounds"][0]["heldout_rmse_mean"][choice["base"]]
    assert f"/ {choice['base']} {base_mean:.4f} |" in (out / "report.md").read_text()
    # the rounds run over the best classical filter: their envs ran it, the model reads it
    assert "gru_dagger" in rmse and metrics["heldout"]["base"]["gru_dagger"] == choice["base"]
    agg = open_dataset(out / "dagger" / "dataset")
    assert {agg.meta["settings"][r["settings_key"]]["estimator"]
            for r in agg.trajectory_records().values()} == {choice["base"]}  # fmt: skip
    dagger_held = open_dataset(out / "dagger" / "heldout").trajectory_records().values()
    assert sorted(r["seed"] for r in dagger_held) == sorted(r["seed"] for r in held)
    # μ as reported: calibrated on each model's validation split, beside the network's own
    from optistate_env.learning.checkpoint import load_checkpoint

    held_json = json.loads((out / "heldout.json").read_text())
    for label, path in (("gru", "gru/full/best.pt"), (best["label"], best["checkpoint"])):
        cal = load_checkpoint(out / path)["mu_calibration"]
        assert cal["fitted_on"]["split"] == "validation"
        assert held_json["mu"][label] != held_json["mu_raw"][label]
        oracle = held_json["mu_oracle"][label]  # the bound beside them, with the errors' lag-1
        assert set(oracle) == {"spearman", "within_mu", "lag1_autocorr"}
        assert all(-1.0 <= v <= 1.0 for v in oracle["lag1_autocorr"].values())
        assert all(0.0 <= v <= 1.0 for v in oracle["within_mu"].values())
    report = (out / "report.md").read_text()
    for needle in ("Held-out", "Closed loop", "heldout_estimates.png", "robot_flat.gif",
                   "best base", "Base chosen on the training split only",
                   "fraction within μ: θ, r, ω, v", "| gru | network |", "| gru | oracle |",
                   "The errors' lag-1 autocorrelation (θ, r, ω, v): gru ",
                   "Validation: 2 trajectories"):  # fmt: skip
        assert needle in report
    for f in ("heldout_estimates.png", "heldout_rmse.png", "heldout_mu.png", "closed_loop.png",
              "robot_flat.gif", "vit/best.pt", "gru/full/last.pt"):  # fmt: skip
        assert (out / f).exists(), f
    # the same held-out evaluation from the command line
    from optistate_env.cli import main

    ev = tmp_path / "ev"
    ckpt = out / "gru" / "full" / "best.pt"
    assert main(["evaluate", f"dataset={out / 'dataset'}", f"checkpoints=gru={ckpt}",
                 f"out={ev}"]) == 0  # fmt: skip
    assert "gru" in json.loads((ev / "metrics.json").read_text())["heldout"]["rmse"]
    assert (ev / "heldout_rmse.png").exists() and "Fig. 4B" in (ev / "report.md").read_text()
    # the study's learned models on the leaderboard, beside a filter (no-vision ones only)
    from optistate_env.study.leaderboard import learned_from_study, load_suite, run_leaderboard

    specs = learned_from_study(out, "linear_kf")
    labels = [sp.label for sp in specs]
    assert labels[0] == "linear_kf" and {"gru_no_vision", "gru_dagger"} <= set(labels)
    assert "gru" not in labels and "gru_no_kf" not in labels  # they read depth latents
    suite = load_suite().select(scenarios=["flat"], seeds=[0], duration=1.0)
    lb = run_leaderboard(suite, [sp for sp in specs if sp.label in ("linear_kf", "gru_dagger")],
                         tmp_path / "lb", workers=1, progress=False, plots=False)  # fmt: skip
    rows = lb["scenarios"]["flat"]["open_loop"]
    assert {r["estimator"] for r in rows} == {"linear_kf", "gru_dagger"}
    assert all(math.isfinite(r["ate_m"]) for r in rows)
    with pytest.raises(ValueError, match="given twice"):
        learned_from_study(out, "linear_kf:gru_dagger")
    with pytest.raises(ValueError, match="expected a study folder"):
        learned_from_study(tmp_path, "linear_kf")
    # an interrupted study (its last two stages not done) resumes: only those run again
    doc = json.loads((out / "study.json").read_text())
    for stage in ("video", "report"):
        doc["stages"].pop(stage)
    (out / "study.json").write_text(json.dumps(doc))
    (out / "report.md").unlink()
    dataset_mtime = (out / "dataset" / "meta.json").stat().st_mtime_ns
    resumed = reproduce({"profile": "tiny", "out": str(out)})
    assert list(resumed["stages"]) == list(STAGES)
    assert resumed["stages"]["collect"] == doc["stages"]["collect"]
    assert (out / "dataset" / "meta.json").stat().st_mtime_ns == dataset_mtime
    assert (out / "report.md").exists()
    # resuming a finished study redoes nothing
    before = (out / "study.json").read_text()
    reproduce({"profile": "tiny", "out": str(out)})
    assert (out / "study.json").read_text() == before
    assert PROFILES["tiny"]["collect"]["terrains"] == "flat,rough"


def test_the_closed_loop_runs_the_best_filter_beside_the_models_over_it():
    from optistate_env.study.reproduce import _best_filter_trials

    class _Chose:  # a study whose choose_base stage picked `base`
        def __init__(self, base):
            self.base = base

        def result(self, name):
            assert name == "choose_base"
            return {"base": self.base}

    assert _best_filter_trials(_Chose("inekf")) == ["inekf"]
    # the two filters every study runs are not run twice
    assert _best_filter_trials(_Chose("linear_kf")) == []
    assert _best_filter_trials(_Chose("optistate_kf")) == []
