"""One config mechanism for every command (``optistate_env/overrides.py``): structured configs
made from a command's defaults, merged and typed by OmegaConf, the command line's spellings
kept."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from optistate_env.cli import COMMANDS, command_schema, resolve_config
from optistate_env.overrides import (
    make_settings,
    optional_examples,
    parse_overrides,
    setting_types,
    settings_schema,
    with_config_file,
)

DEFAULTS = {"seed": 0, "seconds": 1.0, "depth": True, "seeds": [0, 1], "terrain": "all",
            "out": None, "command": "random", "group": {"lr": 1e-3, "steps": 10}}  # fmt: skip
TYPES = {"out": str | None, "command": str | list[float], "terrain": str | list[str]}


def test_a_schema_is_a_dataclass_typed_by_the_defaults_and_the_named_types():
    schema = settings_schema("S", DEFAULTS, TYPES)
    assert dataclasses.is_dataclass(schema)
    kinds = setting_types(schema)
    assert kinds["seed"].scalar is int and kinds["seconds"].scalar is float
    assert kinds["seeds"].items is int and kinds["seeds"].scalar is None
    assert kinds["out"].scalar is str and kinds["out"].optional
    assert kinds["command"].scalar is str and kinds["command"].items is float
    assert kinds["group"].group is not None and kinds["group.steps"].scalar is int
    assert make_settings(schema, {}) == DEFAULTS
    assert optional_examples(settings_schema("T", {"n": None}, {"n": int | None})) == {"n": 1}


def test_a_default_without_a_type_must_be_named():
    with pytest.raises(TypeError, match=r"setting 'out': its default None gives no type"):
        settings_schema("S", {"out": None})
    with pytest.raises(TypeError, match=r"types of no setting: \['nope'\]"):
        settings_schema("S", {"seed": 0}, {"nope": int})
    with pytest.raises(TypeError, match="no check for settings of type"):
        settings_schema("S", {"x": 1}, {"x": int | float})


def test_the_command_line_spellings_are_kept():
    over = parse_overrides(
        ["seed=2e3", "seconds=1e-5", "seeds=3,4", "terrain=flat,rough", "group.lr=1",
         "command=[0.3, 0, 0]", "out=123"]
    )  # fmt: skip
    cfg = with_config_file(DEFAULTS, over, TYPES)
    assert cfg["seed"] == 2000 and isinstance(cfg["seed"], int)
    assert cfg["seconds"] == 1e-5 and cfg["seeds"] == [3, 4]
    assert cfg["terrain"] == "flat,rough"  # text or a list: text stays text
    assert cfg["group"] == {"lr": 1.0, "steps": 10} and cfg["command"] == [0.3, 0.0, 0.0]
    assert cfg["out"] == "123"
    assert with_config_file(DEFAULTS, {"terrain": ["flat", 2]}, TYPES)["terrain"] == ["flat", "2"]
    assert with_config_file(DEFAULTS, {"out": None, "seeds": 5}, TYPES)["seeds"] == [5]


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"seed": 2.5}, "seed: expected an integer, got 2.5"),
        ({"seed": "1e999"}, "seed: expected an integer, got '1e999'"),
        ({"depth": 1}, "depth: expected true or false, got 1"),
        ({"depth": "yes"}, "depth: expected true or false, got 'yes'"),
        ({"seconds": "nan"}, "seconds: expected a number, got 'nan'"),
        ({"seconds": None}, "seconds: expected a number, got None"),
        ({"seeds": "a,b"}, "seeds: expected a list of integers (e.g. 0,1), got 'a,b'"),
        ({"command": None}, "command: expected a string or a list of numbers, got None"),
        ({"terrain": {"a": 1}}, "terrain: expected a string or a list of strings, got {'a': 1}"),
        ({"out": [1]}, "out: expected a string (or null), got [1]"),
        ({"group": 3}, "group: expected a group of settings (group.lr, group.steps), got 3"),
        ({"group.nope": 1}, "unknown setting 'group.nope': expected one of ['command', 'depth',"),
        ({"seed.x": 1}, "unknown setting 'seed.x'"),
    ],
)
def test_a_bad_value_is_one_line_naming_the_key_and_the_type(over, message):
    with pytest.raises(ValueError) as exc:
        with_config_file(DEFAULTS, over, TYPES)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)


def test_a_config_file_then_the_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("group:\n  steps: 20\nterrain: [flat, rough]\n")
    cfg = with_config_file(DEFAULTS, {"config": str(f), "group.lr": "1e-4"}, TYPES)
    assert cfg["group"] == {"lr": 1e-4, "steps": 20} and cfg["terrain"] == ["flat", "rough"]
    f.write_text("seeds: [0, x]\n")
    with pytest.raises(ValueError, match=rf"^config file '{f}': seeds: expected a list of"):
        with_config_file(DEFAULTS, {"config": str(f)}, TYPES)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_a_structured_config(command):
    schema = command_schema(command)
    assert dataclasses.is_dataclass(schema)
    kinds = setting_types(schema)
    assert all(k.anything or k.group or k.scalar or k.items for k in kinds.values())
    untyped = [key for key, kind in kinds.items() if kind.anything and not key.startswith("_")]
    assert not untyped, f"{command}: settings of no type {untyped}"


def test_internal_settings_are_of_any_type_and_not_listed():
    schema = command_schema("collect")
    assert setting_types(schema)["_timing"].anything
    with pytest.raises(ValueError) as exc:
        resolve_config("collect", {"wokers": 1})
    assert "'workers'" in str(exc.value) and "_timing" not in str(exc.value)


def test_values_of_any_type_pass_unchanged():
    schema = settings_schema("S", {"hook": None}, {"hook": Any})
    assert make_settings(schema, {"hook": {"a": [1, 2]}}) == {"hook": {"a": [1, 2]}}
