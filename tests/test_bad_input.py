"""Bad input gets a clear refusal (DESIGN §8): the key, what was expected and what came; on the
command line one line on stderr and exit status 2."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from optistate_env.cli import COMMANDS, command_settings, main, resolve_config
from optistate_env.overrides import flat_settings, with_config_file
from optistate_env.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]
SECOND_ROBOT = ROOT / "tests" / "assets" / "anymal_like.xml"
TINY = {"terrains": "flat", "seconds": 0.5, "trajectories": 2, "workers": 1,
        "frames_per_batch": 50, "progress": False, "baseline": False}  # fmt: skip


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """Two flat trajectories of 100 ticks without depth, and the same with depth frames."""
    from optistate_env.data.collect import collect

    root = tmp_path_factory.mktemp("bad_input")
    collect({**TINY, "depth": False, "out": str(root / "no_depth")})
    collect({**TINY, "depth": True, "out": str(root / "depth")})
    return root / "no_depth", root / "depth"


# -- typed settings, for every sub-command ---------------------------------------------------
def _typed_keys():
    """(command, key, expected-type words) for every setting whose default has a type."""
    out = []
    for cmd in COMMANDS:
        defaults, _, optional = command_settings(cmd)
        for key, value in {**flat_settings(defaults), **optional}.items():
            value = optional.get(key, value)
            if key.startswith("_"):
                continue
            if isinstance(value, bool):
                out.append((cmd, key, "true or false"))
            elif isinstance(value, int):
                out.append((cmd, key, "an integer"))
            elif isinstance(value, float):
                out.append((cmd, key, "a number"))
            elif isinstance(value, list) and value and not isinstance(value[0], str):
                out.append((cmd, key, "a list of"))
    return out


TYPED = _typed_keys()


def test_every_command_has_typed_settings_to_check():
    assert {cmd for cmd, _, _ in TYPED} >= set(COMMANDS) - {"bench"}  # bench: only=... (text)
    assert ("simulate", "seconds", "a number") in TYPED
    assert ("closed-loop", "seeds", "a list of") in TYPED
    assert ("train-gru", "optim.steps", "an integer") in TYPED


@pytest.mark.parametrize(("cmd", "key", "expected"), TYPED, ids=[f"{c}:{k}" for c, k, _ in TYPED])
def test_a_value_of_the_wrong_type_names_the_key_and_the_type(cmd, key, expected):
    with pytest.raises(ValueError, match=rf"^{key}: expected {expected}.*, got 'abc'$"):
        resolve_config(cmd, {key: "abc"})


@pytest.mark.parametrize("cmd", list(COMMANDS))
def test_the_defaults_pass_their_own_checks(cmd):
    defaults, _, _ = command_settings(cmd)
    assert flat_settings(resolve_config(cmd, {})) == flat_settings(defaults)


def test_values_are_converted_to_the_type_of_their_default():
    cfg = resolve_config("train-gru", {"optim.lr": "1e-3", "optim.steps": "2e3", "seed": 1.0})
    assert cfg["optim"]["lr"] == 1e-3 and cfg["optim"]["steps"] == 2000 and cfg["seed"] == 1
    assert isinstance(cfg["optim"]["steps"], int)
    assert resolve_config("closed-loop", {"seeds": "0,1,2"})["seeds"] == [0, 1, 2]
    assert resolve_config("closed-loop", {"seeds": 3})["seeds"] == [3]
    assert resolve_config("simulate", {"seconds": 2})["seconds"] == 2.0
    assert resolve_config("simulate", {"robot": 123})["robot"] == "123"
    assert resolve_config("walk", {"command": [0.3, 0, 0]})["command"] == [0.3, 0, 0]
    assert resolve_config("train-gru", {"optim.grad_clip": None})["optim"]["grad_clip"] is None
    assert resolve_config("train-vit", {"grad_clip": None})["optim"]["grad_clip"] is None
    with pytest.raises(ValueError, match=r"^seeds: expected a list of integers .*, got 'a,b'$"):
        resolve_config("closed-loop", {"seeds": "a,b"})
    with pytest.raises(ValueError, match=r"^seed: expected an integer, got 2.5$"):
        resolve_config("simulate", {"seed": 2.5})
    with pytest.raises(ValueError, match=r"^depth: expected true or false, got 1$"):
        resolve_config("simulate", {"depth": 1})
    with pytest.raises(ValueError, match=r"^seconds: expected a number, got None$"):
        resolve_config("simulate", {"seconds": None})
    with pytest.raises(ValueError, match=r"^optim: expected a group of settings \(optim.lr, "):
        resolve_config("train-gru", {"optim": 3})


def test_the_cli_refuses_a_wrong_type_before_any_work(caplog):
    assert main(["simulate", "seconds=abc"]) == 2
    assert "seconds: expected a number, got 'abc'" in caplog.text
    assert main(["closed-loop", "seeds=a,b"]) == 2
    assert "seeds: expected a list of integers (e.g. 0,1), got 'a,b'" in caplog.text


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["walk", "seconds=abc"], "seconds: expected a number, got 'abc'"),
        (["walk", "command=[a, 0, 0]"], "command: expected a string or a list of numbers, got"),
        (["collect", "workers=1.5"], "workers: expected an integer, got 1.5"),
        (["collect", "depth=yes please"], "depth: expected true or false, got 'yes please'"),
        (["closed-loop", "seeds=a,b"], "seeds: expected a list of integers (e.g. 0,1), got"),
        (["closed-loop", "terrain={a: 1}"], "terrain: expected a string or a list of strings"),
        (["evaluate", "split_seed=inf"], "split_seed: expected an integer, got 'inf'"),
        (["fit-noise", "seconds=1e400"], "seconds: expected a number, got '1e400'"),
        (["encode", "batch_size=true"], "batch_size: expected an integer, got True"),
        (["reproduce", "seed=x"], "seed: expected an integer, got 'x'"),
        (["simulate", "speed=3"], "unknown setting 'speed': expected one of ['depth', 'out',"),
        (["walk", "seed.x=1"], "unknown setting 'seed.x': expected one of ["),
        (["bench", "only=[1, [2]]"], "only: expected a string or a list of strings (or null)"),
    ],
)
def test_every_command_refuses_a_bad_setting_through_main(args, message, caplog):
    """Every command's settings go through one mechanism (OmegaConf structured configs): a
    wrong type or an unknown key is one line naming the key and the type, exit status 2."""
    assert main(args) == 2
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert line.startswith(message) and "\n" not in line, line


def test_a_config_file_is_typed_for_every_command_and_named_in_the_refusal(tmp_path, caplog):
    f = tmp_path / "c.yaml"
    f.write_text("seeds: [0, x]\n")
    assert main(["closed-loop", f"config={f}"]) == 2
    assert f"config file '{f}': seeds: expected a list of integers (e.g. 0,1), got [0, 'x']" in (
        caplog.text
    )
    f.write_text("estimators:\n  - optistate_kf\n  - {name: gru, label: g, options: {}}\n")
    cfg = resolve_config("closed-loop", {"config": str(f), "seeds": "4,5"})
    assert cfg["estimators"] == ["optistate_kf", {"name": "gru", "label": "g", "options": {}}]
    assert cfg["seeds"] == [4, 5] and cfg["terrain"] == "all"


# -- config files ----------------------------------------------------------------------------
def test_a_malformed_config_file_names_the_file_line_and_problem(tmp_path, caplog):
    bad = tmp_path / "bad.yaml"
    bad.write_text("terrain: flat\n  seconds: 3\n")
    msg = rf"^config file '{bad}', line 2, column 10: malformed YAML: mapping values are not"
    with pytest.raises(ValueError, match=msg):
        with_config_file({"terrain": "all", "seconds": 1.0}, {"config": str(bad)})
    assert main(["simulate", f"config={bad}"]) == 2
    assert f"config file '{bad}', line 2, column 10" in caplog.text
    bad.write_text("- a\n- b\n")
    with pytest.raises(ValueError, match="expected a mapping of settings"):
        with_config_file({"terrain": "all"}, {"config": str(bad)})
    bad.write_text("seconds: abc\n")
    msg = rf"^config file '{bad}': seconds: expected a number, got 'abc'$"
    with pytest.raises(ValueError, match=msg):
        resolve_config("simulate", {"config": str(bad)})


def test_refusals_reach_the_user_as_one_line_on_stderr(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("seconds: [1, 2\n")
    for args, expected in (
        (["simulate", "seconds=abc"], "ERROR optistate: seconds: expected a number, got 'abc'"),
        (["simulate", f"config={bad}"], f"ERROR optistate: config file '{bad}', line 2, column"),
    ):
        p = subprocess.run(
            [sys.executable, "-m", "optistate_env.cli", *args], capture_output=True, text=True
        )
        assert p.returncode == 2
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert p.stderr.startswith(expected)


def test_debug_shows_the_traceback_and_bugs_keep_theirs(monkeypatch):
    with pytest.raises(ValueError, match="seconds: expected a number"):
        main(["--debug", "simulate", "seconds=abc"])
    monkeypatch.setenv("OPTISTATE_DEBUG", "1")
    with pytest.raises(ValueError, match="seconds: expected a number"):
        main(["simulate", "seconds=abc"])
    monkeypatch.delenv("OPTISTATE_DEBUG")

    def bug(overrides):
        raise ZeroDivisionError("a genuine bug")

    monkeypatch.setitem(COMMANDS, "bench", ("benchmarks", bug))
    with pytest.raises(ZeroDivisionError):
        main(["bench"])


# -- trainers, encode ------------------------------------------------------------------------
def test_train_gru_refuses_steps_out_of_range_before_any_work(tmp_path, caplog):
    out = tmp_path / "gru"
    args = [f"data.dataset={tmp_path / 'none'}", f"logger.out={out}"]
    assert main(["train-gru", "optim.steps=-1", *args]) == 2
    assert "optim.steps: expected an integer ≥ 1, got -1" in caplog.text
    assert not out.exists()  # no metrics, no checkpoint
    assert main(["train-gru", "optim.steps=0", *args]) == 2
    assert main(["train-gru", "optim.lr=0", *args]) == 2
    assert "optim.lr: expected a number > 0, got 0.0" in caplog.text
    assert main(["train-vit", f"dataset={tmp_path}", "epochs=0", f"out={out}"]) == 2
    assert "optim.epochs: expected an integer ≥ 1, got 0" in caplog.text
    assert not out.exists()


def test_train_gru_refuses_to_resume_with_no_steps_left(datasets, tmp_path):
    from tests.learning.configs import tiny_config
    from trainers.train_gru import train

    no_depth, _ = datasets
    over = {"optim.steps": 2, "checkpoint.eval_every": 2}
    train(tiny_config(no_depth, tmp_path, **over))
    resume = {**over, "checkpoint.resume": str(tmp_path / "last.pt")}
    with pytest.raises(ValueError, match=r"optim.steps: expected more than the 2 steps of the"):
        train(tiny_config(no_depth, tmp_path / "b", **resume))


def test_encode_refuses_a_dataset_without_depth(datasets, tmp_path, caplog):
    no_depth, _ = datasets
    args = [f"dataset={no_depth}", f"checkpoint={tmp_path / 'vit.pt'}"]
    assert main(["encode", *args]) == 2
    assert f"dataset {no_depth} has no depth frames, nothing to encode" in caplog.text
    assert "depth=true" in caplog.text


# -- closed loop: a vision GRU needs its encoder -----------------------------------------------
def test_a_vision_gru_without_an_encoder_is_refused_naming_it(datasets, tmp_path, caplog):
    from optistate_env.data.dataset import open_dataset, write_latents
    from optistate_env.study.trial import _gru_policy
    from tests.learning.configs import tiny_config
    from trainers.train_gru import train

    _, depth = datasets
    ds_dir = tmp_path / "encoded"
    shutil.copytree(depth, ds_dir)
    n = open_dataset(ds_dir).frames.shape[0]
    write_latents(
        ds_dir, torch.randn(n, 128), {"checkpoint": "/x/vit/best.pt", "sha256": "ab" * 32}
    )
    over = {"model.variant": "full", "optim.steps": 2, "checkpoint.eval_every": 2}
    train(tiny_config(ds_dir, tmp_path / "gru", **over))
    ckpt = tmp_path / "gru" / "last.pt"
    assert torch.load(ckpt, weights_only=True)["encoder"]["checkpoint"] == "/x/vit/best.pt"

    rc = main(["closed-loop", "estimators=gru", f"checkpoint={ckpt}", "seconds=0.1",
               f"out={tmp_path / 'cl'}"])  # fmt: skip
    assert rc == 2
    assert f"GRU checkpoint {ckpt} is a vision variant (model.variant='full')" in caplog.text
    assert "encoder=PATH (it was trained with /x/vit/best.pt, sha256 abababababab)" in caplog.text
    assert not (tmp_path / "cl").exists()  # refused before any trial
    args = ["closed-loop", "estimators=gru", f"checkpoint={ckpt}", "encoder=/nope/vit.pt"]
    assert main(args) == 2
    assert "encoder: expected a ViT checkpoint file, got '/nope/vit.pt'" in caplog.text

    # the policy itself refuses an observation without latents (no KeyError)
    act = _gru_policy(str(ckpt), "optistate_kf")
    obs = {"sensor_window": torch.zeros(10, 58).numpy()}
    with pytest.raises(ValueError, match="encoder=PATH"):
        act(obs, {})

    # a checkpoint without the record: the training dataset's meta.json names the encoder
    doc = torch.load(ckpt, weights_only=True)
    del doc["encoder"]
    torch.save(doc, tmp_path / "old.pt")
    assert main(["closed-loop", "estimators=gru", f"checkpoint={tmp_path / 'old.pt'}"]) == 2
    assert "it was trained with /x/vit/best.pt" in caplog.text.splitlines()[-1]


def test_closed_loop_refuses_gru_without_a_checkpoint_before_the_other_trials(caplog):
    assert main(["closed-loop", "estimators=truth,gru", "seconds=0.1"]) == 2
    assert "estimator 'gru' (gru): expected a GRU checkpoint" in caplog.text


# -- robots ----------------------------------------------------------------------------------
URDF = """<?xml version="1.0"?>
<robot name="r">
  <link name="base"><inertial><mass value="1"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
</robot>
"""


def test_a_urdf_that_is_not_a_quadruped_is_refused_with_what_is_needed(tmp_path, caplog):
    """URDF robots load (tests/robots/test_any_quadruped.py); one without four three-joint legs
    ending in a sphere foot is refused, naming what a leg needs, by suffix and by its root."""
    for name in ("r.urdf", "r.xml"):  # by suffix, and by its <robot> root
        (tmp_path / name).write_text(URDF)
        with pytest.raises(
            ValueError, match=r"expected 4 legs \(chains of three revolute joints.*found 0"
        ):
            load_robot(tmp_path / name)
    assert main(["simulate", f"robot={tmp_path / 'r.urdf'}", "seconds=0.1"]) == 2
    assert "expected 4 legs" in caplog.text


def test_an_mjcf_without_a_free_joint_says_what_to_add(tmp_path):
    path = tmp_path / "fixed.xml"
    path.write_text(SECOND_ROBOT.read_text().replace("<freejoint/>", ""))
    with pytest.raises(ValueError, match=r"found 0 in '.*fixed.xml': add <freejoint/> to the"):
        load_robot(path)


def test_leg_map_by_first_body_as_documented_and_clear_errors_otherwise():
    by_body = {"FL": "LF_HIP", "FR": "RF_HIP", "RL": "LH_HIP", "RR": "RH_HIP"}
    r = load_robot(SECOND_ROBOT, leg_map=by_body)
    assert r.legs[0].joints == ("LF_HAA", "LF_HFE", "LF_KFE") and r.legs[0].foot_geom == "LF_FOOT"
    assert [leg.joints for leg in r.legs] == [leg.joints for leg in load_robot(SECOND_ROBOT).legs]
    with pytest.raises(ValueError, match=r"leg_map\['FL'\]: 'leg_a' is not a body .* 'LF_HIP'"):
        load_robot(SECOND_ROBOT, leg_map={**by_body, "FL": "leg_a"})
    with pytest.raises(ValueError, match=r"body 'LF_THIGH' holds 2 hinge joints .*expected 3"):
        load_robot(SECOND_ROBOT, leg_map={**by_body, "FL": "LF_THIGH"})
    with pytest.raises(ValueError, match=r"leg_map\['FL'\]: expected the name of the leg's first"):
        load_robot(SECOND_ROBOT, leg_map={**by_body, "FL": 3})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['joint'\]"):
        load_robot(SECOND_ROBOT, leg_map={**by_body, "FL": {"joint": ["LF_HAA"]}})
    with pytest.raises(ValueError, match=r"leg_map: expected a mapping"):
        load_robot(SECOND_ROBOT, leg_map=["LF_HIP"])  # type: ignore[arg-type]
