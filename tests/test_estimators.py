"""The estimator registry: names, instances and their short form, plugins through entry points
(seen by the env, evaluate, closed-loop and the held-out tables), refusals."""

from __future__ import annotations

import importlib
import json
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import optistate_env  # noqa: F401  (registers the envs)
from optistate_env import estimators
from optistate_env.estimators import EstimatorSpec, parse_specs

BUILTIN = ["gru", "linear_kf", "optistate_kf", "truth"]


def test_available_lists_the_builtins_sorted():
    names = estimators.available()
    assert names == sorted(names)
    assert set(BUILTIN) <= set(names)


def test_make_builds_estimators_with_the_interface(builtin_robot):
    for name in ("truth", "optistate_kf", "linear_kf"):
        est = estimators.make(name, builtin_robot)
        for attr in ("reset", "step", "state", "cov", "rejections"):
            assert hasattr(est, attr), (name, attr)
        est.reset(np.zeros(12))
        assert est.cov.shape == (12, 12)


@pytest.mark.parametrize(
    ("old", "new"),
    [("kf", "optistate_kf"), ("baseline", "linear_kf"), ("baseline_kf", "linear_kf"),
     ("oracle", "truth"), ("learned", "gru"), ("optistate", "gru")],
)  # fmt: skip
def test_old_names_say_the_new_one(builtin_robot, old, new):
    with pytest.raises(ValueError, match=f"renamed '{new}'"):
        estimators.make(old, builtin_robot)
    with pytest.raises(ValueError, match=f"renamed '{new}'"):
        parse_specs(old)


def test_unknown_names_list_available_everywhere(builtin_robot):
    listing = str(estimators.available()).replace("[", r"\[").replace("]", r"\]")
    with pytest.raises(ValueError, match=listing):
        estimators.make("nope", builtin_robot)
    with pytest.raises(ValueError, match=listing):
        gym.make("OptiState/Estimation-v0", estimator="nope")
    from optistate_env.data.policies import make_policy
    from optistate_env.study.closed_loop import run_trials
    from optistate_env.study.soak import soak

    for call in (lambda: make_policy("nope"), lambda: run_trials("nope", ["flat"], [0], 0.1),
                 lambda: soak(estimator="nope", seconds=0.1)):  # fmt: skip
        with pytest.raises(ValueError, match="unknown estimator 'nope'"):
            call()


def test_collection_policies_are_registry_names():
    from optistate_env.data.policies import make_policy

    assert make_policy("optistate_kf").in_keys == ["kf_state"]
    assert make_policy("truth").in_keys == ["true_state"]
    with pytest.raises(ValueError, match=r"policy: expected 'optistate_kf' \(the env's filter\)"):
        make_policy("linear_kf")  # registered, but a collection's env runs the OptiState KF
    # an env that runs another filter: its name is the pass-through, optistate_kf is refused
    assert make_policy("inekf", base="inekf").in_keys == ["kf_state"]
    with pytest.raises(ValueError, match=r"env runs 'inekf'.*use policy='inekf'"):
        make_policy("optistate_kf", base="inekf")
    with pytest.raises(ValueError, match="policy: estimator 'kf' was renamed 'optistate_kf'"):
        make_policy("kf")
    with pytest.raises(ValueError, match="checkpoint"):
        make_policy("gru")


def test_short_form_and_config_lists():
    a, b, c = parse_specs("optistate_kf,linear_kf:baseline:config=none,gru:full:checkpoint=r/f.pt")
    assert (a.name, a.label, a.options) == ("optistate_kf", "optistate_kf", {})
    assert (b.name, b.label, b.options) == ("linear_kf", "baseline", {"config": None})
    assert (c.name, c.label, c.options) == ("gru", "full", {"checkpoint": "r/f.pt"})
    assert parse_specs(c.short()) == [c]
    d = parse_specs("gru:checkpoint=x.pt:dt=0.005")[0]
    assert (d.label, d.options) == ("gru", {"checkpoint": "x.pt", "dt": 0.005})
    listed = parse_specs([{"name": "gru", "label": "two", "options": {"checkpoint": "t.pt"}},
                          "truth", EstimatorSpec("linear_kf")])  # fmt: skip
    assert [s.label for s in listed] == ["two", "truth", "linear_kf"]
    with pytest.raises(ValueError, match="distinct"):
        parse_specs("gru:checkpoint=a.pt,gru:checkpoint=b.pt")
    with pytest.raises(ValueError, match="expected keys name"):
        parse_specs([{"name": "truth", "colour": "red"}])
    with pytest.raises(ValueError, match="after the options"):
        parse_specs("gru:checkpoint=a.pt:label")


def test_truth_needs_its_source(builtin_robot):
    est = estimators.make("truth", builtin_robot)
    assert est.needs_truth
    est.reset(np.zeros(12))
    with pytest.raises(RuntimeError, match="truth_source"):
        est.step(None, np.zeros(12), np.ones(4))
    x = np.arange(12.0)
    estimators.attach_truth(est, lambda: x)
    assert np.array_equal(est.step(None, np.zeros(12), np.ones(4)), x)


def test_env_runs_truth_as_its_estimator():
    env = gym.make("OptiState/Estimation-v0", estimator="truth", episode_seconds=0.05)
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.zeros(12, np.float32))
        assert np.array_equal(obs["kf_state"], info["true_state"].astype(np.float32))
    env.close()


def test_gru_refuses_without_checkpoint(builtin_robot):
    with pytest.raises(ValueError, match="checkpoint=PATH"):
        estimators.make("gru", builtin_robot)


# -- plugins -------------------------------------------------------------------------------

PLUGIN = '''
import numpy as np


class Dead:
    """A plugin estimator: the first state, forever."""

    rejections = {}

    def __init__(self, robot, gain=1.0):
        self.gain = gain
        self.state, self.cov = np.zeros(12), np.eye(12)

    def reset(self, x0=None):
        self.state = np.zeros(12) if x0 is None else np.array(x0, dtype=float)

    def step(self, reading, forces_w, contact):
        return self.state


def make(robot, **options):
    return Dead(robot, **options)


def not_an_estimator(robot, **options):
    return object()
'''


def _install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A distribution 'deadplug' on sys.path: good, bad (no reset/step) and broken (fails to
    import) estimators of the entry-point group optistate.estimators."""
    (tmp_path / "deadplug.py").write_text(textwrap.dedent(PLUGIN))
    info = tmp_path / "deadplug-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: deadplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[optistate.estimators]\ndead = deadplug:make\nbad = deadplug:not_an_estimator\n"
        "broken = deadplug_missing:make\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()


def test_plugins_appear_and_bad_ones_are_refused_by_name(tmp_path, monkeypatch, builtin_robot):
    _install(tmp_path, monkeypatch)
    assert {"dead", "bad", "broken"} <= set(estimators.available())
    est = estimators.make("dead", builtin_robot, gain=2.0)
    assert est.gain == 2.0
    with pytest.raises(ValueError, match=r"'broken'.*deadplug 0\.1.*failed to load"):
        estimators.make("broken", builtin_robot)
    with pytest.raises(ValueError, match=r"'bad'.*deadplug 0\.1.*without reset and step"):
        estimators.make("bad", builtin_robot)
    with pytest.raises(ValueError, match=r"'dead'.*deadplug 0\.1.*could not be made: TypeError"):
        estimators.make("dead", builtin_robot, colour="red")
    assert estimators.make("linear_kf", builtin_robot) is not None  # the others still work
    env = gym.make("OptiState/Estimation-v0", estimator="dead", episode_seconds=0.05)
    obs, info = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(12, np.float32))
    assert np.array_equal(obs["kf_state"], env.unwrapped.kf.state.astype(np.float32))
    env.close()


def test_plugin_in_evaluate_and_closed_loop(tmp_path, monkeypatch):
    _install(tmp_path, monkeypatch)
    from optistate_env.cli import main

    out = tmp_path / "eval"
    args = ["evaluate", "terrain=flat", "seconds=0.6", "plots=false", f"out={out}",
            "estimators=optistate_kf,dead:still,truth"]  # fmt: skip
    assert main(args) in (0, 1)  # 1: a run fell (the plugin never moves)
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["offline"]) == {"optistate_kf", "still", "truth"}
    assert set(m["closed_loop"]) == {"optistate_kf", "still", "truth"}
    assert m["offline"]["truth"]["flat"]["mean"] == 0.0
    assert "| still | flat |" in (out / "report.md").read_text()

    out = tmp_path / "cl"
    args = ["closed-loop", "terrain=flat", "seconds=0.2", "seeds=0", f"out={out}",
            "estimators=dead:still,linear_kf"]  # fmt: skip
    assert main(args) == 0
    table = (out / "closed_loop.md").read_text()
    assert "| still | flat |" in table and "| linear_kf | flat |" in table


def test_plugin_in_the_heldout_tables(tmp_path, monkeypatch):
    _install(tmp_path, monkeypatch)
    from optistate_env.data.collect import collect
    from optistate_env.study.heldout import evaluate_heldout
    from optistate_env.study.report import heldout_section

    ds = tmp_path / "ds"
    collect({"out": str(ds), "terrains": "flat", "seconds": 0.1, "trajectories": 2,
             "workers": 1, "frames_per_batch": 20, "progress": False, "depth": False,
             "baseline": True})  # fmt: skip
    specs = "optistate_kf,linear_kf,optistate_kf:again,dead:still,truth"
    m = evaluate_heldout(ds, None, tmp_path / "ho", estimators=specs)
    assert set(m["rmse"]) == {"optistate_kf", "linear_kf", "again", "still", "truth"}
    assert m["rmse"]["again"] == m["rmse"]["optistate_kf"]
    assert m["rmse"]["truth"]["all"]["mean"] == 0.0
    assert m["rmse"]["still"]["all"]["mean"] > 0.0
    assert "still" in m["improvement_over_kf_pct"]
    assert "| still |" in "\n".join(heldout_section(m))
    from optistate_env.cli import main

    out = tmp_path / "ev"
    assert (
        main(["evaluate", f"dataset={ds}", "estimators=optistate_kf,dead:still", f"out={out}"]) == 0
    )
    assert "| still |" in (out / "report.md").read_text()
    assert "still" in json.loads((out / "metrics.json").read_text())["heldout"]["rmse"]


# -- gru -----------------------------------------------------------------------------------


def _gru_checkpoint(tmp_path: Path, variant: str = "no_vision") -> str:
    import torch

    from optistate_env.conventions import N_FEATURES
    from optistate_env.learning import GRUConfig, GRUEstimator, fit_normaliser, save_checkpoint

    cfg = GRUConfig(variant=variant, hidden=8, layers=1)
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(100, N_FEATURES, generator=g)
    lat = torch.randn(100, 128, generator=g) if cfg.uses_vision else None
    norm = fit_normaliser(cfg, feats, feats[:, :12].double(), lat, fitted_on={"split": "train"})
    return str(save_checkpoint(tmp_path / f"{variant}.pt", GRUEstimator(cfg, norm)))


def test_gru_by_name_equals_the_checkpoint_on_the_envs_window(tmp_path):
    """The registry's gru builds the env's feature rows itself: with the MPC fed the truth (so
    both envs walk the same), its estimate is the checkpoint's x̄ on the window of the env
    that runs the OptiState KF."""
    from optistate_env.learning.policy import LearnedEstimator

    ckpt = _gru_checkpoint(tmp_path)
    kw = {"terrain": "flat", "feedback": "truth", "episode_seconds": 0.2}
    mine = gym.make("OptiState/Estimation-v0", estimator=f"gru:checkpoint={ckpt}", **kw)
    ref = gym.make("OptiState/Estimation-v0", **kw)
    learned = LearnedEstimator.load(ckpt)
    (a, _), (b, _) = mine.reset(seed=3), ref.reset(seed=3)
    for _ in range(15):
        xbar, _ = learned.estimate(b["sensor_window"])
        assert np.array_equal(a["kf_state"], xbar.astype(np.float32))
        a, *_ = mine.step(np.zeros(12, np.float32))
        b, *_ = ref.step(np.zeros(12, np.float32))
    assert mine.unwrapped.kf.rejected_total == ref.unwrapped.kf.rejected_total
    mine.close()
    ref.close()


def test_gru_vision_variant_needs_its_latent(tmp_path, builtin_robot):
    est = estimators.make("gru", builtin_robot, checkpoint=_gru_checkpoint(tmp_path, "full"))
    est.reset(np.zeros(12))
    env = gym.make("OptiState/Estimation-v0", episode_seconds=0.05)
    env.reset(seed=0)
    core = env.unwrapped
    with pytest.raises(ValueError, match="depth_latent"):
        est.step(core.world.read_sensors(), np.zeros(12), np.ones(4))
    est.depth_latent = np.zeros(128)
    assert est.step(core.world.read_sensors(), np.zeros(12), np.ones(4)).shape == (12,)
    assert est.cov.shape == (12, 12)
    env.close()


def test_config_files_give_instances_as_a_list(tmp_path):
    from optistate_env.cli import main

    cfg = tmp_path / "trials.yaml"
    cfg.write_text(
        "estimators:\n  - name: optistate_kf\n  - {name: linear_kf, label: baseline}\n"
        "  - {name: truth, label: reference, options: {}}\n"
    )
    out = tmp_path / "cl"
    args = ["closed-loop", f"config={cfg}", "terrain=flat", "seconds=0.2", "seeds=0", f"out={out}"]
    assert main(args) == 0
    metrics = json.loads((out / "closed_loop.json").read_text())["metrics"]
    assert list(metrics) == ["optistate_kf", "baseline", "reference"]


def test_gru_instances_replay_offline_under_their_labels(tmp_path, builtin_robot):
    from optistate_env.study.evaluate import offline_metrics, record_runs

    logs = record_runs(builtin_robot, ["flat"], 0.6, 0, progress=False)
    ckpt = _gru_checkpoint(tmp_path)
    specs = f"gru:first:checkpoint={ckpt},gru:second:checkpoint={ckpt},linear_kf"
    metrics, estimates = offline_metrics(builtin_robot, logs, specs)
    assert list(metrics) == ["first", "second", "linear_kf"]
    assert np.array_equal(estimates["first"]["flat"], estimates["second"]["flat"])
    assert np.isfinite(metrics["first"]["flat"]["mean"])


def test_dataset_records_of_the_old_policy_names_are_the_same_policies(tmp_path):
    """Datasets collected before the renaming record policy 'kf': the writer's repeat check
    (and resume, and the splitter) take it as 'optistate_kf'."""
    from optistate_env.data.collect import collect
    from optistate_env.data.dataset import DatasetWriter, open_dataset

    ds_dir = tmp_path / "d"
    collect({"out": str(ds_dir), "terrains": "flat", "seconds": 0.1, "trajectories": 1,
             "workers": 1, "frames_per_batch": 20, "progress": False, "depth": False,
             "baseline": False, "seed": 5})  # fmt: skip
    ds = open_dataset(ds_dir)
    ticks = ds.ticks.to_tensordict().exclude("traj_id", "step")
    settings = ds.meta["settings"][ds.trajectory_records()[0]["settings_key"]]
    writer = DatasetWriter(ds_dir, {}, len(ticks), 0)
    with pytest.raises(ValueError, match="already there"):
        writer.add_trajectory(ticks, None, seed=5, policy="kf", settings=settings)
    writer.close()
