"""The training recipes: one source (``configs/``) read by the trainers and the study, merged
and validated by OmegaConf against the structured configs of ``trainers/config.py``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from optistate_env.learning.gru import GRUConfig
from optistate_env.overrides import setting_types
from optistate_env.perception.encoder import DEFAULT_MAX_RANGE
from optistate_env.perception.vit import ViTConfig
from trainers import train_gru, train_vit
from trainers.config import CONFIGS, GRURecipe, ViTRecipe, make_recipe

ROOT = Path(__file__).resolve().parents[1]


def test_the_configs_folder_is_the_repositorys():
    assert CONFIGS == ROOT / "configs"
    assert yaml.safe_load((CONFIGS / "train_vit.yaml").read_text()) == train_vit.TRAIN_VIT_DEFAULTS


def test_the_schemas_cover_the_model_configs():
    gru = {f.name for f in dataclasses.fields(GRUConfig)} - {"window", "latent_dim"}
    assert set(train_gru.DEFAULTS["model"]) == gru  # window: data.window; latent_dim: dataset
    assert train_vit.TRAIN_VIT_DEFAULTS["model"] == ViTConfig().to_dict()  # the paper's ViT
    assert train_vit.TRAIN_VIT_DEFAULTS["data"]["max_range"] == DEFAULT_MAX_RANGE


def test_command_line_spellings_are_read_as_before():
    cfg = train_gru.make_config({"optim.lr": "1e-5", "optim.steps": "2e3", "seed": 2.0})
    assert cfg["optim"]["lr"] == 1e-5 and isinstance(cfg["optim"]["lr"], float)
    assert cfg["optim"]["steps"] == 2000 and isinstance(cfg["optim"]["steps"], int)
    assert cfg["seed"] == 2
    assert train_vit.make_config({"zoom": "0.8,1.2"})["data"]["zoom"] == [0.8, 1.2]
    assert train_vit.make_config({"betas": [0.8, 0.9]})["optim"]["betas"] == [0.8, 0.9]
    assert train_gru.make_config({"checkpoint.dir": 7})["checkpoint"]["dir"] == "7"


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"optim.steps": "abc"}, "optim.steps: expected an integer, got 'abc'"),
        ({"optim.steps": 2.5}, "optim.steps: expected an integer, got 2.5"),
        ({"optim.lr": "inf"}, "optim.lr: expected a number, got 'inf'"),
        ({"model.contact": 1}, "model.contact: expected true or false, got 1"),
        ({"threads": "x"}, "threads: expected an integer (or null), got 'x'"),
        ({"seed": None}, "seed: expected an integer, got None"),
        ({"model.variant": [1]}, "model.variant: expected a string, got [1]"),
        ({"optim": 3}, "optim: expected a group of settings (optim.lr, optim.weight_decay,"),
        ({"optim.nope": 1}, "unknown setting 'optim.nope': expected one of ['address', 'check"),
    ],
)
def test_a_bad_key_or_type_is_one_line_naming_the_key_and_the_type(over, message):
    with pytest.raises(ValueError) as exc:
        train_gru.make_config(over)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_vit_list_refusal_shows_an_example():
    with pytest.raises(ValueError, match=r"^data.zoom: expected a list of numbers \(e.g. 0.9,1.1"):
        train_vit.make_config({"zoom": "a,b"})


def test_a_config_file_is_merged_group_by_group_and_named_in_its_refusals(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("optim:\n  lr: 1e-4\nmodel:\n  hidden: 16\n")
    cfg = train_gru.make_config({"config": str(f), "model.layers": 1})
    assert (
        cfg["optim"]["lr"] == 1e-4 and cfg["optim"]["steps"] == train_gru.DEFAULTS["optim"]["steps"]
    )
    assert cfg["model"]["hidden"] == 16 and cfg["model"]["layers"] == 1
    f.write_text("optim:\n  steps: many\n")
    with pytest.raises(ValueError, match=rf"^config file '{f}': optim.steps: expected an integer"):
        train_gru.make_config({"config": str(f)})
    f.write_text("optim: [1\n")
    with pytest.raises(ValueError, match=rf"^config file '{f}', line 2, column 1: malformed YAML"):
        train_gru.make_config({"config": str(f)})


def test_an_incomplete_recipe_is_refused():
    with pytest.raises(ValueError, match=r"no value for \[.*'seed'"):
        make_recipe(GRURecipe, {}, {})
    assert {"optim.grad_clip", "data.zoom", "model"} <= set(setting_types(ViTRecipe))


def test_the_study_trains_the_tuned_file_and_sets_only_what_a_study_must(tmp_path):
    from optistate_env.study.reproduce import _gru_cfg, settings_for

    class Study:
        out = tmp_path

    s = settings_for("quick")
    tuned = train_gru.make_config({"config": str(CONFIGS / "train_gru_tuned.yaml")})
    full, no_kf = _gru_cfg(Study, s, "full"), _gru_cfg(Study, s, "no_kf")
    for cfg in (full, no_kf):
        assert cfg["optim"]["scheduler"] == tuned["optim"]["scheduler"] == "cosine"
        assert cfg["optim"]["grad_clip"] == tuned["optim"]["grad_clip"]
        assert cfg["model"]["normaliser"] == tuned["model"]["normaliser"]
        assert cfg["model"]["mu_head"] == tuned["model"]["mu_head"]
        assert cfg["optim"]["steps"] == s["train_gru"]["steps"] and cfg["threads"] == 1
    assert full["model"]["relative_pose"] is True and full["model"]["residual"] == "all"
    assert no_kf["model"]["relative_pose"] is False and no_kf["model"]["residual"] == "none"
    assert full["data"]["dataset"] == str(tmp_path / "dataset")
