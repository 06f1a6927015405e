"""train-vit end to end (checkpoints, figures, logs), its configuration, checkpoint round trip
with ``weights_only=True`` and the refusals of foreign checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from optistate_env.perception import load_checkpoint, load_encoder, save_checkpoint
from optistate_env.perception.encoder import CHECKPOINT_SCHEMA
from trainers.train_vit import TRAIN_VIT_DEFAULTS, make_config, make_optimizer, make_split

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PNG = b"\x89PNG\r\n\x1a\n"


def test_a_tiny_training_run_writes_checkpoints_figures_and_logs(trained):
    out, summary = trained
    assert summary["steps"] == 2 and summary["epochs"] == 1
    assert summary["train_frames"] == 30 and summary["val_frames"] == 30  # split by trajectory
    assert np.isfinite(summary["train_loss_first"]) and np.isfinite(summary["best_val_loss"])
    for name in ("best.pt", "last.pt"):
        assert (out / name).is_file()
    for name in ("loss_curve.png", "reconstructions.png"):
        assert (out / name).read_bytes()[:8] == PNG
    rows = (out / "logs" / "train_vit" / "scalars" / "train" / "loss.csv").read_text().split()
    assert [r.split(",")[0] for r in rows] == ["1", "2"]
    assert (out / "logs" / "train_vit" / "scalars" / "val" / "loss.csv").is_file()
    train = torch.load(out / "best.pt", weights_only=True)["train"]
    assert sorted(train["train_trajectories"] + train["val_trajectories"]) == [0, 1]


def test_yaml_config_equals_the_trainers_defaults():
    assert yaml.safe_load((CONFIGS / "train_vit.yaml").read_text()) == TRAIN_VIT_DEFAULTS


def test_overrides_flat_dotted_and_from_a_file(tmp_path):
    cfg = make_config({"dataset": "d", "optim.lr": 1e-3, "epochs": 3, "depth": 2})
    assert cfg["data"]["dataset"] == "d" and cfg["optim"]["lr"] == 1e-3
    assert cfg["optim"]["epochs"] == 3 and cfg["model"]["depth"] == 2
    assert cfg["optim"]["betas"] == [0.9, 0.95] and cfg["optim"]["weight_decay"] == 0.1
    f = tmp_path / "c.yaml"
    f.write_text("optim:\n  lr: 2.0e-4\nlogger:\n  progress: false\n")
    cfg = make_config({"config": str(f), "batch_size": 8})
    assert cfg["optim"]["lr"] == 2e-4 and cfg["optim"]["epochs"] == 10  # group merged
    assert cfg["data"]["batch_size"] == 8 and not cfg["logger"]["progress"]
    with pytest.raises(ValueError, match="unknown setting 'nope'"):
        make_config({"nope": 1})
    with pytest.raises(ValueError, match=r"unknown setting 'optim\.nope'"):
        make_config({"optim.nope": 1})
    f.write_text("optim:\n  nope: 1\n")
    with pytest.raises(ValueError, match=r"unknown setting 'optim\.nope'"):
        make_config({"config": str(f)})


def test_split_is_by_trajectory_and_decay_skips_norms(vit_dataset):
    split = make_split(make_config({"dataset": str(vit_dataset)}))
    tid = split.ds.frames["traj_id"]
    assert set(tid[split.train].tolist()).isdisjoint(tid[split.val].tolist())
    from optistate_env.perception import ViTAutoencoder

    m = ViTAutoencoder()
    opt = make_optimizer(m, make_config({}))
    decayed = {id(p) for p in opt.param_groups[0]["params"]}
    assert opt.param_groups[0]["weight_decay"] == 0.1 and opt.param_groups[1]["weight_decay"] == 0
    assert id(m.norm.weight) not in decayed and id(m.blocks[0].attn.qkv.weight) in decayed
    assert opt.defaults["betas"] == (0.9, 0.95) and opt.defaults["lr"] == 4e-4


def test_checkpoint_round_trip_with_weights_only(checkpoint, tmp_path):
    raw = torch.load(checkpoint, weights_only=True)
    assert raw["schema"] == CHECKPOINT_SCHEMA and raw["normalisation"]["max_range_m"] == 5.0
    model, _ = load_checkpoint(checkpoint)
    for k, v in model.state_dict().items():
        assert torch.equal(v, raw["state_dict"][k]), k
    again = save_checkpoint(tmp_path / "again.pt", model, 5.0)
    frame = np.full((224, 224), 0.8, np.float32)
    np.testing.assert_array_equal(load_encoder(again).encode(frame),
                                  load_encoder(checkpoint).encode(frame))  # fmt: skip


def _variant(checkpoint: Path, tmp_path: Path, change) -> Path:
    ckpt = torch.load(checkpoint, weights_only=True)
    change(ckpt)
    path = tmp_path / "variant.pt"
    torch.save(ckpt, path)
    return path


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda c: c["config"].update(embed_dim=64), "weights do not match its config"),
        (lambda c: c["config"].update(depth=2), "weights do not match its config"),
        (lambda c: c["config"].update(width=3), r"bad config: .*unknown keys \['width'\]"),
        (lambda c: c["config"].update(num_heads=3), "bad config: .*divisible"),
        (lambda c: c.update(schema="something-else"), "schema 'something-else'"),
        (lambda c: c.update(schema_version=99), "schema version 99"),
        (lambda c: c.pop("normalisation"), r"missing entries \['normalisation'\]"),
        (lambda c: c["normalisation"].update(max_range_m=-1.0), "bad normalisation"),
        (lambda c: c["normalisation"].update(quantum_m=0.01), "input quantum"),
    ],
)
def test_a_checkpoint_of_another_config_or_schema_is_refused(checkpoint, tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        load_encoder(_variant(checkpoint, tmp_path, change))


def test_other_files_are_refused(checkpoint, tmp_path):
    with pytest.raises(ValueError, match="config differs: embed_dim 128 \\(expected 256\\)"):
        load_encoder(checkpoint, expected_config={"embed_dim": 256})
    with pytest.raises(ValueError, match="no such file"):
        load_encoder(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a loadable weights-only checkpoint"):
        load_encoder(junk)
    pickled = tmp_path / "pickled.pt"
    torch.save({"schema": CHECKPOINT_SCHEMA, "obj": Path("x")}, pickled)  # not weights-only
    with pytest.raises(ValueError, match="not a loadable weights-only checkpoint"):
        load_encoder(pickled)
