"""The GRU trainer: a short run lowers the loss, writes loadable checkpoints and CSV logs;
configs; refusals (no latents for a vision variant, resuming another config)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from optistate_env.cli import main
from optistate_env.data.dataset import open_dataset, write_latents
from optistate_env.learning import load_model
from tests.learning.configs import tiny_config
from trainers.train_gru import DEFAULTS, train

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


tiny = tiny_config


def _keys(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        out |= _keys(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k}
    return out


def test_the_recipes_are_the_config_files():
    assert yaml.safe_load((CONFIGS / "train_gru.yaml").read_text()) == DEFAULTS  # read from it
    tuned = yaml.safe_load((CONFIGS / "train_gru_tuned.yaml").read_text())
    assert _keys(tuned) == _keys(DEFAULTS)  # complete: every key of the recipe is in the file
    assert tuned["optim"]["lr"] > DEFAULTS["optim"]["lr"]
    assert tuned["model"]["residual"] == "all" and tuned["model"]["relative_pose"] is True


def test_short_training_run_lowers_the_loss_and_checkpoints(small_dataset, tmp_path):
    result = train(tiny(small_dataset, tmp_path))
    assert result["train_loss_final"] < 0.7 * result["train_loss_initial"]
    for name in ("best.pt", "last.pt"):
        m = load_model(tmp_path / name)  # weights_only=True inside
        assert m.cfg.variant == "no_vision" and m.cfg.hidden == 32
    doc = torch.load(tmp_path / "last.pt", weights_only=True)
    assert doc["step"] == 80 and doc["config"]["optim"]["lr"] == 3e-3
    assert doc["normaliser"]["fitted_on"]["traj_ids"] == result["train_trajectories"]
    csv = (tmp_path / "gru" / "scalars" / "train" / "loss.csv").read_text().splitlines()
    assert len(csv) == 4
    h = result["heldout_last"]
    assert set(h["rmse_gru"]) >= {"theta_z", "v_x", "mean"} and h["n"] > 0
    assert json.loads((tmp_path / "metrics.json").read_text())["steps"] == 80


def test_resume_refuses_another_config(small_dataset, tmp_path):
    train(tiny(small_dataset, tmp_path, **{"optim.steps": 2, "checkpoint.eval_every": 2}))
    ck = str(tmp_path / "last.pt")
    with pytest.raises(ValueError, match="another model config"):
        train(tiny(small_dataset, tmp_path / "b", **{"model.hidden": 16, "checkpoint.resume": ck}))
    r = train(
        tiny(
            small_dataset,
            tmp_path / "c",
            **{"optim.steps": 4, "checkpoint.resume": ck, "checkpoint.eval_every": 2},
        )
    )
    assert r["steps"] == 4


def test_patience_stops_training_once_the_validation_loss_stops_falling(
    small_dataset, tmp_path, monkeypatch
):
    import trainers.train_gru as tg

    losses = iter([1.0, 0.5, 0.6, 0.7, 0.4, 0.3, 0.2])  # the 4th validation is the 2nd without gain
    real = tg._window_loss
    calls = []

    def scripted(model, w, *args):
        calls.append(1)
        return real(model, w, *args) if len(calls) == 1 else next(losses)  # 1st: initial loss

    monkeypatch.setattr(tg, "_window_loss", scripted)
    over = {"optim.steps": 70, "checkpoint.eval_every": 10, "checkpoint.patience": 2}
    r = train(tiny(small_dataset, tmp_path, **over))
    assert r["steps_run"] == 40 and r["stopped_early"] and r["best_val_loss"] == 0.5
    assert torch.load(tmp_path / "best.pt", weights_only=True)["step"] == 20
    assert torch.load(tmp_path / "last.pt", weights_only=True)["step"] == 40
    with pytest.raises(ValueError, match=r"checkpoint\.patience"):
        train(tiny(small_dataset, tmp_path / "b", **{"checkpoint.patience": 0}))


def test_vision_variant_needs_latents(small_dataset, depth_dataset, tmp_path):
    with pytest.raises(ValueError, match="encode it first"):
        train(tiny(small_dataset, tmp_path, **{"model.variant": "full"}))
    args = [f"data.dataset={small_dataset}", "model.variant=no_kf", f"logger.out={tmp_path}"]
    assert main(["train-gru", *args]) == 2
    # with latents attached (random here; `optistate encode` writes real ones) it trains
    ds_dir = tmp_path / "encoded"
    shutil.copytree(depth_dataset, ds_dir)
    n_frames = open_dataset(ds_dir).frames.shape[0]
    assert n_frames > 0
    write_latents(ds_dir, torch.randn(n_frames, 128), {"encoder": "random (test)"})
    over = {"model.variant": "full", "optim.steps": 3, "checkpoint.eval_every": 3}
    r = train(tiny(ds_dir, tmp_path / "full", **over))
    m = load_model(tmp_path / "full" / "last.pt")
    assert m.cfg.uses_vision and "latent_0" in m.input_names and r["steps"] == 3


def test_cli_train_gru_runs(small_dataset, tmp_path, capsys):
    rc = main(
        [
            "train-gru",
            f"config={CONFIGS / 'train_gru.yaml'}",
            f"data.dataset={small_dataset}",
            "model.variant=no_vision",
            "model.hidden=8",
            "model.layers=1",
            "optim.steps=3",
            "checkpoint.eval_every=3",
            "logger.progress=false",
            f"logger.out={tmp_path}",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 3 and "rmse_kf" in out["heldout"]


@pytest.fixture(scope="module")
def validation_dataset(tmp_path_factory):
    """One flat trajectory of 200 ticks, seeds of its own: another dataset to validate on."""
    from optistate_env.data.collect import collect
    from tests.learning.conftest import SMALL

    out = tmp_path_factory.mktemp("gru_val") / "val"
    collect({**SMALL, "terrains": "flat", "trajectories": 1, "seed": 77, "out": str(out)})
    return out


def test_a_validation_dataset_validates_and_every_training_trajectory_trains(
    small_dataset, validation_dataset, tmp_path
):
    from optistate_env.learning.checkpoint import load_checkpoint

    over = {"data.validation": str(validation_dataset), "optim.steps": 4,
            "checkpoint.eval_every": 2}  # fmt: skip
    r = train(tiny(small_dataset, tmp_path, **over))
    train_ids = open_dataset(small_dataset).trajectory_ids().tolist()
    val = open_dataset(validation_dataset)
    assert r["train_trajectories"] == train_ids and len(train_ids) == 4  # all of them train
    assert r["test_trajectories"] == val.trajectory_ids().tolist()
    assert r["heldout_last"]["n"] == val.ticks.shape[0] - 9  # every window of its one trajectory
    doc = load_checkpoint(tmp_path / "best.pt")
    assert doc["normaliser"]["fitted_on"]["traj_ids"] == train_ids
    fitted = doc["mu_calibration"]["fitted_on"]
    assert fitted["dataset"] == str(validation_dataset) and fitted["split"] == "validation"
    two = {"optim.steps": 2, "checkpoint.eval_every": 2}
    split = train(tiny(small_dataset, tmp_path / "split", **two))
    assert (
        len(split["train_trajectories"]) == 2
        and split["heldout_last"]["n"] != r["heldout_last"]["n"]
    )
    # a resume validated elsewhere is another run
    other = tmp_path / "val_copy"
    shutil.copytree(validation_dataset, other)
    resume = {**over, "optim.steps": 6, "checkpoint.resume": str(tmp_path / "last.pt")}
    with pytest.raises(ValueError, match=r"another data config.*validation"):
        train(tiny(small_dataset, tmp_path / "b", **{**resume, "data.validation": str(other)}))
    assert train(tiny(small_dataset, tmp_path / "c", **resume))["steps"] == 6


def test_a_validation_dataset_needs_the_training_datasets_latents(depth_dataset, tmp_path):
    enc, bare, narrow = tmp_path / "enc", tmp_path / "bare", tmp_path / "narrow"
    for d in (enc, bare, narrow):
        shutil.copytree(depth_dataset, d)
    n = open_dataset(enc).frames.shape[0]
    write_latents(enc, torch.randn(n, 128), {"encoder": "random (test)"})
    write_latents(narrow, torch.randn(n, 64), {"encoder": "random (test)"})
    full = {"model.variant": "full", "optim.steps": 2, "checkpoint.eval_every": 2}
    with pytest.raises(ValueError, match=r"data.validation: .*encode it first"):
        train(tiny(enc, tmp_path / "a", **full, **{"data.validation": str(bare)}))
    with pytest.raises(ValueError, match=r"data.validation .*latents \(64 wide\) differ"):
        train(tiny(enc, tmp_path / "b", **full, **{"data.validation": str(narrow)}))
    with pytest.raises(ValueError, match=r"data.validation: .*missing is not a dataset"):
        train(tiny(enc, tmp_path / "c", **{"data.validation": str(tmp_path / "missing")}))
