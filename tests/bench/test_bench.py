"""The bench wing (optistate_env/bench/): sections, the opt-in soak, the MPC section's
configuration, and that no library module keeps timing code."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import optistate_env
from optistate_env import bench
from optistate_env.control.locomotion import ControllerConfig
from optistate_env.robots import load_robot


def test_the_soak_and_endurance_benches_run_only_when_named(monkeypatch):
    ran = []
    fake = {name: (lambda name=name, **kw: ran.append((name, kw)) or {}) for name in bench.SECTIONS}
    monkeypatch.setattr(bench, "SECTIONS", fake)
    monkeypatch.setattr(bench, "machine_info", dict)
    out = bench.run_bench()
    assert not {"soak", "endurance"} & set(out) and not {"soak", "endurance"} & {r for r, _ in ran}
    assert "soak" in bench.run_bench(["soak"]) and ran[-1] == ("soak", {})
    bench.run_bench(["endurance"], {"endurance": {"seconds": 5.0}})
    assert ran[-1] == ("endurance", {"seconds": 5.0})


def test_an_unknown_section_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown bench section.*'physics'"):
        bench.run_bench(["physic"])


def test_every_section_names_a_function_of_the_wing():
    for section in bench.SECTIONS.values():
        module = Path(bench.__file__).parent / f"{section.module}.py"
        tree = ast.parse(module.read_text())
        assert section.function in {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}


def test_no_library_module_keeps_a_bench_function():
    root = Path(optistate_env.__file__).parent
    found = []
    for path in root.rglob("*.py"):
        if path.parent.name == "bench" or path.name == "cli.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and node.name.startswith("bench"):
                found.append(f"{path.relative_to(root)}:{node.name}")
    assert not found


def test_the_mpc_section_times_the_loops_mpc_on_the_robot_model():
    from optistate_env.bench.mpc import bench_mpc

    out = bench_mpc(n_iters=3, n_reference=1)
    loop = ControllerConfig().mpc
    robot = load_robot()
    assert out["dt"] == loop.dt and out["polish"] is loop.polish is False
    assert out["horizon"] == loop.horizon and out["robot"] == robot.name
    assert out["mass_kg"] == pytest.approx(robot.kinematics.centroidal(robot.stand_pose)[0])
    assert out["fallback_count"] == 0 and out["n_reference"] == 1
    # polishing off (as in the loop): within a few N of the exact optimum (m·g is about 125 N)
    assert out["max_abs_force_diff_vs_reference_N"] < 5.0


def test_online_bench_runs_the_whole_loop_on_one_core():
    """A short online bench: the loop renders, encodes, streams the GRU and walks without
    falling (the bench's GRU stays near the KF), pinned to one CPU, and restores affinity."""
    import os

    from optistate_env.bench.online import bench_online

    before = os.sched_getaffinity(0)
    out = bench_online(0.25)
    assert os.sched_getaffinity(0) == before
    assert out["one_core"] and out["ticks"] == 50 and out["falls"] == 0
    assert out["frames"] == 15  # 60 Hz over 0.25 s
    assert out["real_time_factor"] > 0 and out["render_ms_per_frame"] > 0
    parts = out["wall_s_per_sim_s"]
    assert sum(parts.values()) == pytest.approx(1.0 / out["real_time_factor"], rel=0.05)
