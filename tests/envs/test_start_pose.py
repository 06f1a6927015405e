"""The start pose of the envs: ``reset(options={"start_pose": (x, y, yaw)})``, ``start_pose=``."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import optistate_env  # noqa: F401  (registers the envs)
from optistate_env.envs.base import START_SPREAD


def _run(env, seed, options=None, n=200):
    obs, info = env.reset(seed=seed, options=options)
    first = info["true_state"].copy()
    truths, fell = [first], False
    for _ in range(n):
        obs, _, terminated, _, info = env.step(obs["kf_state"])
        truths.append(info["true_state"].copy())
        if terminated:
            fell = True
            break
    return first, np.array(truths), fell


@pytest.mark.parametrize("terrain", ["flat", "slippery", "incline", "rough"])
def test_a_rotated_start_begins_at_that_pose_and_stands(terrain):
    env = gym.make("OptiState/Estimation-v0", terrain=terrain, feedback="truth",
                   episode_seconds=2.0)  # fmt: skip
    core = env.unwrapped
    pose = (3.7, -2.2, 2.5)
    first, truths, fell = _run(env, 4, {"start_pose": pose})
    assert first[3:5].tolist() == [3.7, -2.2]
    assert first[2] == pytest.approx(2.5, abs=1e-12) and abs(first[0]) + abs(first[1]) < 1e-12
    assert core.start_pose == pose
    world = core.world
    feet = core.robot.kinematics.foot_positions(core.robot.stand_pose)[:, :2]
    c, s = math.cos(2.5), math.sin(2.5)
    ground = max(world.terrain.height(3.7 + c * x - s * y, -2.2 + s * x + c * y) for x, y in feet)
    assert first[5] == pytest.approx(ground + core.robot.stand_height + 0.002, abs=1e-9)
    # it stands and walks: no fall in 1 s, the trunk at standing height over the ground
    assert not fell and len(truths) == 201
    last = truths[-1]
    height = last[5] - world.terrain.height(last[3], last[4])
    assert 0.8 * core.robot.stand_height < height < 1.2 * core.robot.stand_height
    _, info = env.reset(seed=4, options={"start_pose": pose})  # the filter starts there too
    np.testing.assert_allclose(info["kf_state"][2:5], [2.5, 3.7, -2.2], atol=0.02)
    env.close()


def test_the_same_seed_and_options_give_the_same_trajectory():
    kw = {"terrain": "rough", "feedback": "truth", "episode_seconds": 1.0}
    a, b = gym.make("OptiState/Estimation-v0", **kw), gym.make("OptiState/Estimation-v0", **kw)
    opts = {"start_pose": (-1.0, 4.0, -2.0)}
    _, ta, _ = _run(a, 11, opts, 100)
    _, tb, _ = _run(b, 11, opts, 100)
    np.testing.assert_array_equal(ta, tb)  # bit for bit
    _, origin, _ = _run(a, 11, None, 100)
    assert origin[0][2:5].tolist() == [0.0, 0.0, 0.0]
    # a yaw beyond π is kept as given (the true yaw is unwrapped from there on)
    first, _, _ = _run(a, 11, {"start_pose": (0.0, 0.0, 4.0)}, 1)
    assert first[2] == pytest.approx(4.0, abs=1e-12)
    a.close()
    b.close()


def test_the_origin_is_the_default_and_options_without_a_pose_change_nothing():
    env = gym.make("OptiState/Estimation-v0", terrain="incline", episode_seconds=1.0)
    _, plain, _ = _run(env, 2, None, 50)
    for opts in ({}, {"start_pose": None}, {"start_pose": "origin"}):
        _, again, _ = _run(env, 2, opts, 50)
        np.testing.assert_array_equal(plain, again)
    env.close()


def test_a_random_start_pose_comes_from_the_seed():
    env = gym.make("OptiState/Estimation-v0", start_pose="random", episode_seconds=1.0)
    poses = []
    for seed in (0, 0, 1):
        first, *_ = _run(env, seed, None, 1)
        poses.append(env.unwrapped.start_pose)
        assert first[3:5].tolist() == list(poses[-1][:2])
        assert first[2] == pytest.approx(poses[-1][2], abs=1e-12)
    assert poses[0] == poses[1] != poses[2]
    for x, y, yaw in poses:
        assert max(abs(x), abs(y)) <= START_SPREAD and -math.pi <= yaw < math.pi
    # an option overrides the keyword for that episode
    env.reset(seed=0, options={"start_pose": (1.0, 1.0, 0.0)})
    assert env.unwrapped.start_pose == (1.0, 1.0, 0.0)
    env.close()


def test_bad_start_poses_and_options_are_refused():
    env = gym.make("OptiState/Estimation-v0", episode_seconds=1.0)
    for bad in ((1.0, 2.0), (0.0, float("nan"), 0.0), (2000.0, 0.0, 0.0), "north", [1, 2, "x"]):
        with pytest.raises(ValueError, match="start_pose: expected"):
            env.reset(seed=0, options={"start_pose": bad})
    with pytest.raises(ValueError, match=r"reset options: unknown key\(s\) \['pose'\]"):
        env.reset(seed=0, options={"pose": (0, 0, 0)})
    with pytest.raises(ValueError, match="start_pose: expected"):
        gym.make("OptiState/ClosedLoop-v0", start_pose="anywhere")
    env.close()
