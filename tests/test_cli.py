"""The command line: sub-commands listed, overrides checked, every setting in --help, simulate
and bench run."""

from __future__ import annotations

import json

import pytest

from optistate_env.cli import COMMANDS, main
from optistate_env.overrides import parse_overrides, with_config_file


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in (
        "simulate",
        "collect",
        "train-vit",
        "train-gru",
        "evaluate",
        "closed-loop",
        "reproduce",
        "bench",
    ):
        assert name in out


def test_overrides_parse_and_reject_unknown_keys():
    o = parse_overrides(["seed=3", "terrain=rough", "depth=false", "x.y=0.5"])
    assert o == {"seed": 3, "terrain": "rough", "depth": False, "x.y": 0.5}
    merged = with_config_file({"seed": 0, "x": {"y": 1.0, "z": 2}}, {"x.y": 0.5})
    assert merged == {"seed": 0, "x": {"y": 0.5, "z": 2}}
    with pytest.raises(ValueError, match=r"unknown setting 'x.w'.*x\.y.*x\.z"):
        with_config_file({"x": {"y": 1, "z": 2}}, {"x.w": 1})
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["seed"])


def test_simulate_runs_and_writes_json(tmp_path, capsys):
    rc = main(["simulate", "terrain=slippery", "seconds=0.5", "depth=false", f"out={tmp_path}"])
    assert rc == 0
    assert "slippery" in capsys.readouterr().out
    report = json.loads((tmp_path / "simulate.json").read_text())
    (run,) = report["runs"]
    assert run["physics_steps"] == 500 and run["sensor_reads"] == 100 and not run["fell"]


def test_simulate_bad_values_exit_2(caplog):
    assert main(["simulate", "terrain=lava", "seconds=0.1"]) == 2
    assert "unknown terrain 'lava'" in caplog.text
    assert main(["simulate", "speed=3"]) == 2
    assert "unknown setting 'speed'" in caplog.text


def test_every_design_command_exists(capsys):
    from optistate_env.cli import _build_parser

    commands = set(_build_parser()._subparsers._group_actions[0].choices)
    design = {"collect", "train-vit", "train-gru", "evaluate", "closed-loop", "reproduce", "bench"}
    assert design <= commands
    assert main(["reproduce", "profile=huge"]) == 2  # a bad value: a clear error, exit 2


def test_every_command_is_dispatched_with_its_settings():
    """One table per concern: each sub-command has a summary, a function and its settings."""
    from optistate_env.cli import SETTINGS, command_settings

    assert set(SETTINGS) == set(COMMANDS)
    for name, (summary, run) in COMMANDS.items():
        assert summary and callable(run)
        defaults, meanings, _ = command_settings(name)
        assert defaults and meanings
    with pytest.raises(ValueError, match="unknown sub-command 'fly'"):
        command_settings("fly")


def test_bench_prints_json(capsys):
    assert main(["bench", "only=physics"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["physics"]["flat"]["mj_step_per_s"] > 0
    assert main(["bench", "only=nope"]) == 2


def test_walk_runs_and_reports(tmp_path, capsys):
    rc = main(["walk", "terrain=flat", "seconds=1.5", "command=[0.3, 0.0, 0.0]", f"out={tmp_path}"])
    assert rc == 0
    assert "vx_rmse" in capsys.readouterr().out
    (run,) = json.loads((tmp_path / "walk.json").read_text())["runs"]
    assert not run["fell"] and run["seconds"] == pytest.approx(1.5)


def test_config_file_then_overrides(tmp_path, capsys):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("terrain: rough\nseconds: 0.3\ndepth: false\n")
    assert main(["simulate", f"config={cfg}", "terrain=flat", f"out={tmp_path}"]) == 0
    run = json.loads((tmp_path / "simulate.json").read_text())["runs"][0]
    assert run["terrain"] == "flat" and run["physics_steps"] == 300
    assert main(["simulate", f"config={tmp_path / 'missing.yaml'}"]) == 2


def test_a_config_file_merges_group_by_group(tmp_path):
    defaults = {"seed": 0, "model": {"variant": "full", "hidden": 128}, "optim": {"lr": 1e-5}}
    path = tmp_path / "c.yaml"
    path.write_text("model:\n  hidden: 64\n")
    cfg = with_config_file(defaults, {"config": str(path), "model.variant": "no_vision"})
    assert cfg == {"seed": 0, "model": {"variant": "no_vision", "hidden": 64},
                   "optim": {"lr": 1e-5}}  # fmt: skip
    path.write_text("model:\n  hiden: 64\n")
    with pytest.raises(ValueError, match=r"unknown setting 'model.hiden'"):
        with_config_file(defaults, {"config": str(path)})


def test_bench_stdout_is_json_even_with_torchrl_logging():
    """TorchRL logs to stdout by default (the collector bench section made it log there); once
    the CLI has started, its log lines go to stderr and stdout stays parseable JSON."""
    import subprocess
    import sys

    code = (
        "from optistate_env.cli import main\n"
        "rc = main(['bench', 'only=physics'])\n"
        "from torchrl import torchrl_logger\n"  # first imported after main, as in the bench
        "torchrl_logger.warning('a torchrl log line')\n"
        "raise SystemExit(rc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "physics" in json.loads(out.stdout)
    assert "a torchrl log line" in out.stderr


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_each_command_help_lists_every_setting_with_default_and_meaning(command, capsys):
    from optistate_env.cli import _shown, command_settings
    from optistate_env.overrides import flat_settings

    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    defaults, meanings, _ = command_settings(command)
    keys = [k for k in flat_settings(defaults) if not k.startswith("_")]
    undescribed = [k for k in keys if not meanings.get(k)]
    assert not undescribed, f"{command}: add a one-line meaning for {undescribed}"
    if command != "collect":  # COLLECT_HELP may lead data/collect.py's defaults by a commit
        assert set(meanings) <= set(keys), f"{command}: meanings of no setting"
    lines = out.splitlines()
    for key in keys:
        shown = f"  {key}={_shown(flat_settings(defaults)[key])}"
        line = next((i for i, s in enumerate(lines) if s.startswith(shown)), None)
        assert line is not None, f"{command} --help lacks {shown.strip()!r}"
        first_word = meanings[key].split()[0]
        assert first_word in lines[line] or first_word in lines[line + 1]


def test_help_does_not_run_the_command(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["simulate", f"out={tmp_path / 'x'}", "--help"])
    assert not (tmp_path / "x").exists()
    assert "seconds=3.0" in capsys.readouterr().out
