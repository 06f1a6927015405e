"""The env's ``disturbances=`` and ``faults=``: pushes from the seed flagged in ``info``, payload
unknown to the controller and the filter, slip restored, faults in what the KF sees and in
``info["inputs"]``, the KF finite through a NaN burst, bad settings refused."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

import optistate_env  # noqa: F401  (registers the ids)
from optistate_env.conventions import INPUT_SLICES
from optistate_env.envs.torchrl import INFO_SPECS
from optistate_env.sim.disturbances import Disturbances, Faults

_NORMALISED_ACTION_HINT = ".*recommend using a symmetric and normalized space"
DT = 0.005


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=_NORMALISED_ACTION_HINT)
        yield


def _make(env_id="OptiState/Estimation-v0", **kw):
    kw.setdefault("episode_seconds", 2.0)
    kw.setdefault("feedback", "truth")  # the motion does not depend on the (faulted) filter
    return gym.make(env_id, **kw)


def _run(env, seed, n):
    """(info of every step) of ``n`` steps from ``reset(seed)``, the truth as the action."""
    _, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(n):
        _, _, term, trunc, info = env.step(info["true_state"])
        infos.append(info)
        assert not (term or trunc)
    return infos


def test_pushes_come_from_the_seed_and_are_flagged():
    d = {"push_every": (0.1, 0.2), "push_start": 0.0, "push_duration": 0.02}
    env = _make("OptiState/ClosedLoop-v0", disturbances=d)
    runs = {}
    for key, seed in (("a", 3), ("b", 3), ("c", 4)):
        infos = _run(env, seed, 160)
        pushes = env.unwrapped.disturbance_run.pushes
        runs[key] = ([(p.time, p.impulse_w) for p in pushes], [bool(i["pushing"]) for i in infos])
    assert runs["a"] == runs["b"] and runs["a"][0] != runs["c"][0]
    pushes, flags = runs["a"]
    assert len(pushes) >= 3
    mass = env.unwrapped.world.total_mass
    ticks = 0
    for t, j in pushes:  # Δv 0.3 m/s of the whole robot, flagged from its first tick
        assert np.hypot(*j) == pytest.approx(0.3 * mass)
        k = round(t / DT) + 1  # infos[k] is the step that ran the tick starting at t
        expected = [False, True, True, True, True, False]  # 20 ms = 4 ticks
        assert flags[k - 1 : k + 5] == expected[: len(flags) - k + 1]
        ticks += min(4, len(flags) - k)
    assert sum(flags) == ticks
    _, info = env.reset(seed=0)
    assert isinstance(info["pushing"], np.bool_) and not info["pushing"]
    assert INFO_SPECS["pushing"] == ((), torch.bool)
    env.close()


def test_a_scenario_without_random_pushes_keeps_the_seeded_streams():
    # explicit pushes draw nothing from np_random: before the first one, bit-identical
    plain, late = _make(), _make(disturbances={"pushes": ((10.0, 1.0, 0.0),)})
    for seed in (0, 1):  # the second reset continues each env's stream
        a, b = _run(plain, seed, 20), _run(late, seed, 20)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x["true_state"], y["true_state"])
            np.testing.assert_array_equal(x["inputs"], y["inputs"])


def test_a_push_moves_the_trotting_robot():
    push = {"pushes": ((0.2, 0.0, 6.0),), "push_duration": 0.1}
    base, pushed = _make(), _make(disturbances=push)
    a, b = _run(base, 0, 80), _run(pushed, 0, 80)
    dvy = b[-1]["true_state"][10] - a[-1]["true_state"][10]
    assert dvy > 0.15  # 6 N s on a 12.7 kg robot: 0.47 m/s, less what the feet resist


def test_payload_is_unknown_to_the_controller_and_the_filter():
    plain = _make(terrain="rough").unwrapped
    env = _make(terrain="rough", disturbances={"payload": 0.2}).unwrapped
    robot_mass = env.robot.mass
    for seed in (0, 1, 2):  # rough ground recompiles the world at every reset
        env.reset(seed=seed)
        assert env.world.total_mass == pytest.approx(1.2 * robot_mass, rel=1e-12)
    assert env.controller.mass == plain.controller.mass == pytest.approx(robot_mass)
    assert env.kf.mass == plain.kf.mass
    np.testing.assert_array_equal(env.controller.inertia_b, plain.controller.inertia_b)
    np.testing.assert_array_equal(env.kf.inertia_b_inv, plain.kf.inertia_b_inv)
    assert plain.world.total_mass == pytest.approx(robot_mass)


def test_slip_patch_in_time_and_restored_after_and_on_reset():
    env = _make(disturbances={"slip_at": (0.1, 0.05)})
    u = env.unwrapped
    g = mujoco.mj_name2id(u.world.model, mujoco.mjtObj.mjOBJ_GEOM, "optistate_terrain")
    for _ in range(2):  # a second episode: the same patch again
        _, info = env.reset(seed=0)
        mu = float(u.world.model.geom_friction[g, 0])
        seen = []
        for _ in range(40):
            _, _, _, _, info = env.step(info["true_state"])
            seen.append(float(u.world.model.geom_friction[g, 0]))  # during the tick just run
        assert seen == [mu] * 20 + [0.1] * 10 + [mu] * 10
    env.reset(seed=0)
    for _ in range(25):
        _, _, _, _, info = env.step(info["true_state"])
    assert u.world.model.geom_friction[g, 0] == 0.1
    env.reset(seed=0)  # mid-patch: restored
    assert u.world.model.geom_friction[g, 0] == mu


def _seen_by_kf(env):
    """Wrap the env's filter so that every reading it steps on is kept."""
    kf, seen = env.unwrapped.kf, []
    step = kf.step

    def spy(reading, forces, contact):
        seen.append(reading)
        return step(reading, forces, contact)

    kf.step = spy
    return seen


def test_nan_burst_reaches_the_kf_and_the_inputs_and_the_kf_stays_finite():
    env = _make(faults={"nan_at": 0.1, "nan_seconds": 0.05})
    seen = _seen_by_kf(env)
    infos = _run(env, 0, 60)
    imu_and_joints = slice(INPUT_SLICES["imu_euler"].start, INPUT_SLICES["joint_vel"].stop)
    inside = 0
    for info, reading in zip(infos, seen, strict=True):
        t = float(info["time"])
        assert reading.time == t
        nan = 0.1 - 1e-9 <= t < 0.15 - 1e-9
        inside += nan
        values = info["inputs"][imu_and_joints]
        assert np.isnan(values).all() if nan else np.isfinite(values).all()
        assert np.isnan(reading.q).all() == nan and np.isnan(reading.imu.gyro_b).all() == nan
        assert np.isfinite(info["kf_state"]).all()
    assert inside == 10
    before = int(infos[20]["rejected_measurements"])  # t = 0.1, the burst's first tick
    assert int(infos[30]["rejected_measurements"]) - int(infos[19]["rejected_measurements"]) >= 10
    assert before > int(infos[19]["rejected_measurements"])
    assert int(infos[-1]["rejected_measurements"]) == int(infos[30]["rejected_measurements"])


def test_dead_encoder_holds_its_last_reading_for_half_a_second():
    j = 7  # RL thigh
    env = _make(faults={"encoder_dead_at": 0.05, "encoder_dead_joint": j})
    infos = _run(env, 0, 130)
    q = np.array([i["inputs"][INPUT_SLICES["joint_pos"]] for i in infos])
    dq = np.array([i["inputs"][INPUT_SLICES["joint_vel"]] for i in infos])
    dead = slice(10, 110)  # t = 0.05 .. 0.545: 100 ticks
    assert np.all(q[dead, j] == q[9, j]) and np.all(dq[dead, j] == 0.0)
    assert np.ptp(q[110:, j]) > 0 and np.all(dq[110:, j] != 0.0)  # alive again
    assert np.ptp(q[dead, j - 1]) > 0  # the other joints keep reading


def test_imu_bias_step_in_the_inputs_at_its_tick():
    # with the truth fed to the MPC, the IMU never moves the robot: the streams stay aligned
    bias = {"imu_bias_at": 0.1, "imu_bias": (0.5, -1.0, 2.0), "gyro_bias": (0.0, 0.1, 0.0)}
    a, b = _run(_make(), 0, 40), _run(_make(faults=bias), 0, 40)
    acc, gyr = INPUT_SLICES["accel_b"], INPUT_SLICES["gyro_b"]
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        on = k >= 20  # infos[k] at t = k dt
        np.testing.assert_allclose(
            y["inputs"][acc] - x["inputs"][acc], [0.5, -1.0, 2.0] if on else 0, atol=1e-12
        )
        np.testing.assert_allclose(
            y["inputs"][gyr] - x["inputs"][gyr], [0, 0.1, 0] if on else 0, atol=1e-12
        )
        np.testing.assert_array_equal(x["true_state"], y["true_state"])  # truth untouched


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("disturbances", {"push_speed": 5.0}, r"disturbances: .*push_speed.*\[0.0, 1.0\] m/s"),
        ("disturbances", {"bogus": 1}, r"unknown key 'bogus'; expected some of \['push_every'"),
        ("disturbances", "strong", r"disturbances: .*expected None, a dict"),
        ("faults", {"nan_at": -1}, r"faults: .*nan_at.*\[0.0, 3600.0\]"),
        ("faults", {"imu_bias_at": 1.0, "bias": 1}, r"unknown key 'bias'.*'imu_bias_at'"),
        ("faults", Disturbances(), r"faults: .*expected None, a dict"),
    ],
)
def test_bad_settings_are_refused_at_make(key, value, match):
    with pytest.raises(ValueError, match=match):
        gym.make("OptiState/ClosedLoop-v0", **{key: value})


def test_settings_instances_and_none_are_accepted():
    env = gym.make("OptiState/ClosedLoop-v0", disturbances=Disturbances(payload=0.1),
                   faults=Faults(nan_at=1.0))  # fmt: skip
    assert env.unwrapped.disturbances.payload == 0.1 and env.unwrapped.faults.nan_at == 1.0
    env = gym.make("OptiState/Estimation-v0", disturbances=None, faults=None)
    env.reset(seed=0)
    assert env.unwrapped.disturbance_run is None  # nothing to do a tick
