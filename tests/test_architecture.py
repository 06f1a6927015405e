"""The floor plan (docs/architecture.md): the estimators and the learned estimator run without
MuJoCo, and the import-linter contracts of pyproject.toml hold."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from optistate_env.robots import load_robot, load_robot_model

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter where `import mujoco` fails, as on a robot without MuJoCo.
_NO_MUJOCO = textwrap.dedent(
    """
    import importlib.abc, sys

    class _NoMuJoCo(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "mujoco" or name.startswith("mujoco."):
                raise ImportError(f"{name} is not installed (blocked by the test)")
            return None

    sys.meta_path.insert(0, _NoMuJoCo())
    try:
        import mujoco  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("the blocker did not block mujoco")

    import numpy as np
    import torch

    from optistate_env.conventions import IMUReading, SensorReading
    from optistate_env.estimation import LinearKF, OptiStateKF
    from optistate_env.learning import GRUConfig, GRUEstimator, fit_normaliser
    from optistate_env.robots import load_robot_model

    robot = load_robot_model()  # the built-in MJCF through pinocchio alone
    forces = np.tile([0.0, 0.0, robot.mass * 9.81 / 4], 4)
    contact = np.ones(4)
    for kf in (OptiStateKF(robot), LinearKF(robot)):
        kf.reset(np.zeros(12))
        for k in range(40):
            t = 0.005 * k
            imu = IMUReading(t, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3),
                             np.array([0.0, 0.0, 9.81]))
            x = kf.step(SensorReading(t, imu, robot.stand_pose.copy(), np.zeros(12)),
                        forces, contact)
        assert x.shape == (12,) and np.all(np.isfinite(x)) and np.all(np.isfinite(kf.cov))
        assert np.max(np.abs(x[[0, 1, 2, 6, 7, 8, 9, 10, 11]])) < 0.05, (kf.name, x)

    cfg = GRUConfig(variant="no_vision", hidden=8, layers=1)
    g = torch.Generator().manual_seed(0)
    feats, truth = torch.randn(64, 58, generator=g), torch.randn(64, 12, generator=g).double()
    norm = fit_normaliser(cfg, feats, truth, None, traj_id=torch.zeros(64, dtype=torch.int64))
    with torch.no_grad():
        xbar, mu = GRUEstimator(cfg, norm).eval()(feats[:20].reshape(2, 10, 58))
    assert xbar.shape == (2, 12) and mu.shape == (2, 12) and bool(torch.isfinite(xbar).all())

    loaded = sorted(m for m in sys.modules if m == "mujoco" or m.startswith("optistate_env.sim"))
    assert not loaded, loaded
    print("ok")
    """
)


def test_estimation_and_learning_run_without_mujoco():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", _NO_MUJOCO],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def test_pinocchio_only_model_matches_the_mujoco_loader():
    robot, model = load_robot(), load_robot_model()
    assert model.legs == robot.legs
    assert model.joint_names == robot.joint_names and model.base_body == robot.base_body
    np.testing.assert_array_equal(model.joint_range, robot.joint_range)
    np.testing.assert_array_equal(model.stand_pose, robot.stand_pose)
    assert model.mass == pytest.approx(robot.mass, rel=1e-12)
    assert model.stand_height == pytest.approx(robot.stand_height, rel=1e-12)
    m1, c1, i1 = robot.kinematics.centroidal(robot.stand_pose)
    m2, c2, i2 = model.kinematics.centroidal(model.stand_pose)
    assert m1 == pytest.approx(m2, rel=1e-12)
    np.testing.assert_allclose(c2, c1, atol=1e-12)
    np.testing.assert_allclose(i2, i1, atol=1e-12)


def test_import_contracts_hold():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail(
            "lint-imports not found: pip install -c optistate_env/constraints.txt -e '.[test]'"
        )
    out = subprocess.run(
        [exe, "--config", str(ROOT / "pyproject.toml")],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr[-2000:]
