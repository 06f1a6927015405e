"""Env conventions: render modes, no stepping past an episode's end, bad actions substituted by
the env's filter (counted, warned about once an episode), and the raw readings."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest

import optistate_env  # noqa: F401  (registers the ids)
from optistate_env.envs import READING_KEYS, ActionSubstitutedWarning
from optistate_env.envs.estimation import EstimationEnv


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def _make(env_id="OptiState/ClosedLoop-v0", **kw):
    kw.setdefault("episode_seconds", 2.0)
    return gym.make(env_id, **kw)


# -- rendering -------------------------------------------------------------------------------
def test_rgb_array_is_a_camera_tracking_the_trunk():
    env = _make(render_mode="rgb_array", render_width=64, render_height=48, terrain="rough")
    assert "rgb_array" in env.unwrapped.metadata["render_modes"]
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(200.0)
    obs, info = env.reset(seed=0)
    first = env.render()
    assert first.shape == (48, 64, 3) and first.dtype == np.uint8 and first.std() > 5
    for _ in range(40):
        obs, *_ = env.step(obs["kf_state"])
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first)  # the robot moved
    env.reset(seed=1)  # rough ground is recompiled: the camera follows the new model
    assert env.render().shape == (48, 64, 3)
    env.close()
    env.close()  # twice is fine


def test_rgb_and_depth_renderers_coexist():
    env = _make(render_mode="rgb_array", render_width=32, render_height=24, depth=True)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        assert env.render().shape == (24, 32, 3)
        obs, *_ = env.step(obs["kf_state"])
        assert obs["depth"].shape == (224, 224) and obs["depth"].max() > 0.1
    env.close()


def test_bad_render_settings_are_refused():
    with pytest.raises(ValueError, match="render_mode: expected None or one of"):
        EstimationEnv(render_mode="ansi")  # (gym.make would first warn about the mode)
    with pytest.raises(ValueError, match="render_mode: expected None or one of"):
        EstimationEnv(render_mode=b"rgb_array")
    with pytest.raises(ValueError, match="render_width"):
        _make(render_width=0)


def test_human_mode_needs_a_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(ValueError, match="expected a display"):
        _make(render_mode="human")
    env = _make()
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array", "depth_array"]
    env.close()


def test_human_mode_drives_the_passive_viewer(monkeypatch):
    """With a display, reset and step sync MuJoCo's passive viewer (a stand-in here), which is
    relaunched when the world recompiles its model and closed with the env."""
    import mujoco.viewer

    launched = []

    class FakeHandle:
        def __init__(self, model, data):
            self.model, self.cam, self.syncs, self.closed = model, mujoco.MjvCamera(), 0, False

        def lock(self):
            import contextlib

            return contextlib.nullcontext()

        def is_running(self):
            return not self.closed

        def sync(self):
            self.syncs += 1

        def close(self):
            self.closed = True

    def launch_passive(model, data, **kw):
        launched.append(FakeHandle(model, data))
        return launched[-1]

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(mujoco.viewer, "launch_passive", launch_passive)
    monkeypatch.setattr("optistate_env.envs.render.time.sleep", lambda s: None)
    env = _make(render_mode="human", terrain="rough")
    assert "human" in env.unwrapped.metadata["render_modes"]
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(obs["kf_state"])
    assert len(launched) == 1 and launched[0].syncs == 4
    assert launched[0].cam.type == mujoco.mjtCamera.mjCAMERA_TRACKING
    assert env.render() is None
    env.reset(seed=1)  # a new rough model: a new viewer on it
    assert len(launched) == 2 and launched[0].closed and launched[1].model is not launched[0].model
    env.close()
    assert launched[1].closed


# -- episode boundaries ----------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["OptiState/Estimation-v0", "OptiState/ClosedLoop-v0"])
def test_step_past_truncated_raises_until_reset(env_id):
    env = _make(env_id, episode_seconds=0.02)  # 4 ticks
    obs, _ = env.reset(seed=0)
    for k in range(4):
        obs, _, term, trunc, _ = env.step(obs["kf_state"])
        assert trunc == (k == 3) and not term
    with pytest.raises(gym.error.ResetNeeded, match=r"episode ended .* t = 0.020 s"):
        env.step(obs["kf_state"])
    obs, _ = env.reset(seed=0)
    env.step(obs["kf_state"])  # a new episode steps again
    env.close()


def test_step_before_reset_raises():
    env = EstimationEnv(episode_seconds=1.0)  # unwrapped: no OrderEnforcing wrapper
    with pytest.raises(gym.error.ResetNeeded, match="not been reset"):
        env.step(np.zeros(12))
    env.close()


# -- bad actions in the closed loop ------------------------------------------------------------
def _closed_loop_truths(actions, seconds=1.5, **kw):
    """True states, final info and warnings of a ClosedLoop-v0 episode whose action at tick k is
    ``actions(k, obs, info)``."""
    env = _make(episode_seconds=seconds, **kw)
    obs, info = env.reset(seed=0)
    truths, k = [], 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        while True:
            obs, r, term, trunc, info = env.step(actions(k, obs, info))
            assert np.isfinite(r)
            truths.append(info["true_state"])
            k += 1
            if term or trunc:
                break
    env.close()
    return np.array(truths), info, [w for w in caught if w.category is ActionSubstitutedWarning]


@pytest.mark.parametrize("bad", [1e9, np.nan, np.inf], ids=["1e9", "nan", "inf"])
def test_a_bad_action_feeds_the_mpc_the_envs_own_filter(bad):
    """Issue rows: a 1e9 action (outside the Box) was accepted without a word and the robot
    fell; NaN actions were counted but the controller froze on its last state and the robot
    fell. Now every such tick is fed the env's filter estimate, exactly as feedback="kf"
    would, counted, and warned about once an episode."""
    ref, ref_info, none = _closed_loop_truths(lambda k, obs, info: obs["kf_state"], feedback="kf")
    assert not none and not ref_info["fell"]
    truths, info, caught = _closed_loop_truths(lambda k, obs, info: np.full(12, bad))
    assert not info["fell"] and info["action_fallbacks"] == len(truths) == 300
    np.testing.assert_array_equal(truths, ref)  # the same robot motion, tick for tick
    assert len(caught) == 1
    what = "outside the action Box" if np.isfinite(bad) else "non-finite"
    assert what in str(caught[0].message) and "action_fallbacks" in str(caught[0].message)


def test_one_out_of_box_component_is_substituted_and_counted():
    def act(k, obs, info):
        a = info["true_state"].astype(np.float32)
        if k % 10 == 0:
            a[9] = 51.0  # |vx| ≤ 50 m/s in the Box
        return a

    _, info, caught = _closed_loop_truths(act, seconds=0.5)
    assert info["action_fallbacks"] == 10 and len(caught) == 1 and not info["fell"]


def test_the_warning_comes_once_an_episode():
    env = _make(episode_seconds=0.05)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")  # Python's usual dedup: the message names the time
        for seed in (0, 1):
            env.reset(seed=seed)
            for k in range(10):
                _, _, _, trunc, info = env.step(np.full(12, np.nan if k > 2 else 1e9))
            assert trunc and info["action_fallbacks"] == 10
    assert sum(w.category is ActionSubstitutedWarning for w in caught) == 2
    env.close()


def test_estimation_env_scores_an_out_of_box_action_and_refuses_a_non_finite_one():
    env = _make("OptiState/Estimation-v0")
    obs, info = env.reset(seed=0)
    _, r, _, _, info = env.step(np.full(12, 1e300))
    assert np.isfinite(r) and info["action_fallbacks"] == 0  # the MPC follows the KF anyway
    assert info["reward_position"] == pytest.approx(-3e6)  # errors capped at 1e3
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(12, -np.inf))
    env.close()


# -- raw readings ------------------------------------------------------------------------------
def test_raw_readings_are_the_filters_inputs():
    env = _make("OptiState/Estimation-v0")
    core = env.unwrapped
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        r = core._reading
        expected = {
            "imu_euler": r.imu.euler, "imu_quat_wxyz": r.imu.quat_wxyz, "gyro_b": r.imu.gyro_b,
            "accel_b": r.imu.accel_b, "joint_pos": r.q, "joint_vel": r.dq,
        }  # fmt: skip
        for key, value in expected.items():
            assert obs[key].dtype == np.float32 and obs[key].shape == (READING_KEYS[key][1],)
            np.testing.assert_array_equal(obs[key], np.asarray(value, dtype=np.float32), key)
        np.testing.assert_array_equal(obs["readings_valid"], np.ones(5, np.float32))
        assert obs in env.observation_space
        obs, *_ = env.step(obs["kf_state"])
    # at rest on the ground after 0.15 s: gravity on the accelerometer's z, level trunk
    assert 8.0 < obs["accel_b"][2] < 11.5 and np.all(np.abs(obs["imu_euler"][:2]) < 0.1)
    env.close()


def test_a_non_finite_reading_is_held_and_flagged(monkeypatch):
    env = _make("OptiState/ClosedLoop-v0", feedback="kf")
    core = env.unwrapped
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(obs["kf_state"])
    read = core.world.read_sensors
    faults = {"gyro": np.nan, "q": np.inf}

    def faulty():
        r = read()
        imu = dataclasses.replace(r.imu, gyro_b=np.full(3, faults["gyro"]))
        return dataclasses.replace(r, imu=imu, q=np.full(12, faults["q"]))

    monkeypatch.setattr(core.world, "read_sensors", faulty)
    before = obs
    obs, r, *_ = env.step(obs["kf_state"])
    np.testing.assert_array_equal(obs["readings_valid"], [1, 0, 1, 0, 1])
    np.testing.assert_array_equal(obs["gyro_b"], before["gyro_b"])  # held
    np.testing.assert_array_equal(obs["joint_pos"], before["joint_pos"])
    assert not np.array_equal(obs["accel_b"], before["accel_b"])  # the rest is fresh
    assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(r)
    faults.update(gyro=1e300, q=0.5)  # finite again: clipped to the observation bound
    obs, *_ = env.step(obs["kf_state"])
    np.testing.assert_array_equal(obs["readings_valid"], np.ones(5))
    np.testing.assert_array_equal(obs["gyro_b"], np.full(3, 1e6, np.float32))
    np.testing.assert_array_equal(obs["joint_pos"], np.full(12, 0.5, np.float32))
    env.close()


def test_feature_row_kernel_matches_the_plain_concatenation():
    from optistate_env.conventions import N_FEATURES
    from optistate_env.features import feature_row

    rng = np.random.default_rng(0)
    shapes = [(12,), (4, 3), (4, 3), (3,), (3,), (12,), (4,)]
    for _ in range(20):
        parts = [rng.normal(0.0, 10.0, s) * rng.choice([1.0, 1e40, 1e300]) for s in shapes]
        expected = np.clip(np.concatenate([p.ravel() for p in parts]), -1e6, 1e6)
        np.testing.assert_array_equal(feature_row(*parts, 1e6), expected.astype(np.float32))
        assert np.isfinite(feature_row(*parts)).all() and feature_row(*parts).shape == (N_FEATURES,)
    with pytest.raises(ValueError, match="expected parts of sizes"):
        feature_row(*[np.zeros(s) for s in shapes[:-1]], np.zeros(5))
