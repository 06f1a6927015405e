"""Both environment ids on all terrains: the anchors' checks, seeding, reward terms, vector envs,
bad input."""

from __future__ import annotations

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import optistate_env  # noqa: F401  (registers the ids)
from optistate_env.envs import ENV_IDS, FEATURE_SLICES, REWARD_TERMS, ActionSubstitutedWarning
from optistate_env.sim import TERRAINS

# The one warning we accept: gymnasium recommends a [-1, 1] action Box, but the action is a
# physical state estimate by contract (DESIGN §10); see docs/envs.md.
_NORMALISED_ACTION_HINT = ".*recommend using a symmetric and normalized space"


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=_NORMALISED_ACTION_HINT)
        # multiprocessing's fork warning under threads is about the test runner, not the env
        warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
        yield


def _make(env_id, **kw):
    kw.setdefault("episode_seconds", 2.0)
    return gym.make(env_id, **kw)


# check_env renders every mode the instance lists; small frames keep the software GL quick
_SMALL_FRAMES = {"render_width": 64, "render_height": 48}


@pytest.mark.parametrize("terrain", TERRAINS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id, terrain):
    env = _make(env_id, terrain=terrain, **_SMALL_FRAMES)
    check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("terrain", TERRAINS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_torchrl_check_env_specs(env_id, terrain):
    from torchrl.envs.utils import check_env_specs

    from optistate_env.envs.torchrl import make_torchrl_env

    env = make_torchrl_env(env_id, terrain=terrain, episode_seconds=1.0)
    check_env_specs(env, seed=0)
    env.close()


def _rollout(env_id, seed, steps=60, **kw):
    env = _make(env_id, **kw)
    obs, info = env.reset(seed=seed)
    frames = [obs["sensor_window"].copy()]
    truths, rewards = [info["true_state"]], []
    for _ in range(steps):
        obs, r, term, _trunc, info = env.step(obs["kf_state"])
        frames.append(obs["sensor_window"].copy())
        truths.append(info["true_state"])
        rewards.append(r)
        assert not term
    env.close()
    return np.array(frames), np.array(truths), np.array(rewards)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_is_bit_identical_and_other_seeds_differ(env_id):
    a = _rollout(env_id, 3, terrain="rough")
    b = _rollout(env_id, 3, terrain="rough")
    c = _rollout(env_id, 4, terrain="rough")
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])


def test_reward_is_the_sum_of_its_terms_and_scores_the_truth():
    env = _make("OptiState/Estimation-v0", terrain="flat")
    obs, info = env.reset(seed=0)
    for k in range(30):
        truth = info["true_state"]
        action = obs["kf_state"] if k % 2 else truth.astype(np.float32)
        obs, r, _, _, info = env.step(action)
        terms = [info[name] for name in REWARD_TERMS]
        assert r == pytest.approx(sum(terms), abs=1e-12)
        assert all(t <= 0 for t in terms)
        if k % 2 == 0:
            assert r > -1e-10  # the truth (as float32) scores ~0
    # A position error of 1 m costs 1 (default weights).
    env2 = _make("OptiState/Estimation-v0", terrain="flat")
    obs, info = env2.reset(seed=0)
    a = info["true_state"].copy()
    a[3] += 1.0
    _, r, _, _, info2 = env2.step(a)
    assert info2["reward_position"] == pytest.approx(-1.0, rel=1e-6)


def test_observation_layout_and_window_shift():
    env = _make("OptiState/Estimation-v0", terrain="flat", window=10)
    obs, info = env.reset(seed=1)
    assert obs["sensor_window"].shape == (10, 58)
    prev = obs["sensor_window"]
    for _ in range(5):
        obs, _, _, _, info = env.step(obs["kf_state"])
        w = obs["sensor_window"]
        np.testing.assert_array_equal(w[:-1], prev[1:])
        np.testing.assert_array_equal(w[-1, FEATURE_SLICES["kf_state"]], obs["kf_state"])
        np.testing.assert_allclose(obs["kf_state"], info["kf_state"], rtol=1e-6, atol=1e-6)
        prev = w
    assert info["time"] == pytest.approx(5 * 0.005)


def test_depth_observation_at_camera_rate():
    env = _make("OptiState/Estimation-v0", terrain="flat", depth=True)
    obs, info = env.reset(seed=0)
    assert obs["depth"].shape == (224, 224) and info["depth_frame"] == 0
    new = 0
    for _ in range(40):  # 0.2 s: frames at 60 Hz -> 12 new frames
        obs, _, _, _, info = env.step(obs["kf_state"])
        new += bool(info["depth_new"])
    assert new == 12 and info["depth_frame"] == 12
    assert obs["depth"].max() > 0.1


def test_vector_envs_run():
    fns = [functools.partial(_make, "OptiState/ClosedLoop-v0", terrain=t, feedback="truth")
           for t in ("flat", "incline")]  # fmt: skip
    venv = gym.vector.AsyncVectorEnv(fns)
    obs, info = venv.reset(seed=0)
    for _ in range(5):
        obs, r, _term, _trunc, _info = venv.step(obs["kf_state"])
    assert obs["sensor_window"].shape == (2, 10, 58) and r.shape == (2,)
    venv.close()


@pytest.mark.parametrize("face", ["make_torchrl_env", "OptiStateTorchEnv"])
def test_torchrl_parallel_env_runs(face):
    """Both TorchRL faces of the env (GymEnv and the native one) run in ParallelEnv."""
    from torchrl.envs import ParallelEnv

    from optistate_env.envs import torchrl as faces

    penv = ParallelEnv(
        2, functools.partial(getattr(faces, face), "OptiState/Estimation-v0", episode_seconds=1.0)
    )
    penv.set_seed(0)
    td = penv.rollout(5, break_when_any_done=False)
    assert td["next", "true_state"].shape == (2, 5, 12)
    assert not torch.equal(td["true_state"][0], td["true_state"][1])  # seeded apart
    penv.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_native_torchrl_env_equals_gymenv(env_id):
    """OptiStateTorchEnv (what collect runs): check_env_specs passes, and its rollouts equal
    GymEnv's key for key, value for value, dtype for dtype, across an episode reset."""
    from torchrl.envs.utils import check_env_specs

    from optistate_env.data.policies import kf_policy
    from optistate_env.envs.torchrl import OptiStateTorchEnv, make_torchrl_env

    native = OptiStateTorchEnv(env_id, terrain="rough", episode_seconds=0.5)
    check_env_specs(native, seed=0)
    wrapped = make_torchrl_env(env_id, terrain="rough", episode_seconds=0.5)
    native.set_seed(3)
    wrapped.set_seed(3)
    a = native.rollout(130, kf_policy(), break_when_any_done=False)
    b = wrapped.rollout(130, kf_policy(), break_when_any_done=False)
    assert int(a["next", "done"].sum()) == 1  # the 100-tick episode ended and reset inside
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in b.keys(True, True):
        assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
    with pytest.raises(ValueError, match="unknown info key"):
        OptiStateTorchEnv(env_id, info_keys=["true_state", "nope"])
    native.close()
    wrapped.close()


def test_termination_is_exactly_a_fall():
    """collect stores ``fell`` from the transition's ``terminated``: the two must agree. A roll
    estimate 0.4 rad off makes the MPC topple the robot."""
    env = _make("OptiState/ClosedLoop-v0", terrain="flat", episode_seconds=3.0)
    obs, info = env.reset(seed=0)
    for _ in range(600):
        a = info["true_state"].copy()
        a[0] += 0.4
        obs, _, term, trunc, info = env.step(a)
        assert bool(info["fell"]) == bool(term)
        if term or trunc:
            break
    assert term and not trunc
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        env.step(a)


def test_unknown_keywords_and_values_are_refused():
    with pytest.raises(ValueError, match=r"expected some of .*terrain"):
        gym.make("OptiState/Estimation-v0", terrian="flat")
    with pytest.raises(ValueError, match="terrain: expected one of"):
        gym.make("OptiState/Estimation-v0", terrain="lava")
    with pytest.raises(ValueError, match="feedback"):
        gym.make("OptiState/ClosedLoop-v0", feedback="oracle")
    with pytest.raises(ValueError, match="command"):
        gym.make("OptiState/ClosedLoop-v0", command=(1.0, 2.0))
    with pytest.raises(ValueError, match="episode_seconds"):
        gym.make("OptiState/ClosedLoop-v0", episode_seconds=-1)


def test_bad_actions():
    env = _make("OptiState/Estimation-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        env.step(np.zeros(11))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(12, np.nan))
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        env.step("twelve numbers")
    cl = _make("OptiState/ClosedLoop-v0")
    obs, info = cl.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        cl.step(np.zeros(3))
    with pytest.warns(ActionSubstitutedWarning, match="non-finite") as caught:
        for k in range(20):
            a = np.full(12, np.nan) if k % 4 == 0 else info["true_state"]
            obs, r, term, _trunc, info = cl.step(a)
            assert np.isfinite(r) and np.all(np.isfinite(obs["sensor_window"]))
    assert len(caught) == 1  # once an episode
    assert info["action_fallbacks"] == 5
    assert not term


def test_a_bad_estimate_makes_the_closed_loop_robot_fall():
    env = _make("OptiState/ClosedLoop-v0", terrain="flat", episode_seconds=6.0)
    obs, info = env.reset(seed=0)
    for _ in range(1200):
        a = info["true_state"].copy()
        a[1] += 0.8  # the MPC believes the trunk is pitched by 0.8 rad more than it is
        _obs, _r, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert term and info["fell"]


def test_the_baseline_filter_can_feed_the_observation():
    env = _make("OptiState/ClosedLoop-v0", terrain="flat", estimator="linear_kf", feedback="kf")
    obs, info = env.reset(seed=0)
    for _ in range(100):
        obs, _, term, _, info = env.step(obs["kf_state"])
        assert not term
    err = np.abs(obs["kf_state"][9:12] - info["true_state"][9:12])
    assert np.all(err < 0.3)
    with pytest.raises(ValueError, match="estimator"):
        _make("OptiState/ClosedLoop-v0", estimator="ekf")


def test_reward_kernel_matches_the_written_formula():
    """−w_k Σ e² per 3-block, angles wrapped, errors capped at 1000 and non-finite components
    scored as the cap."""
    from optistate_env.envs.base import _reward_kernel
    from optistate_env.rotations import wrap_angle

    rng = np.random.default_rng(0)
    for _ in range(50):
        a, truth = rng.normal(0.0, 4.0, 12), rng.normal(0.0, 4.0, 12)
        a[rng.random(12) < 0.1] = rng.choice([np.nan, np.inf, -np.inf, 1e300, -3e3])
        w = rng.uniform(0.0, 2.0, 4)
        e = a - truth
        with np.errstate(invalid="ignore"):
            e[:3] = wrap_angle(e[:3])
        e = np.minimum(np.abs(np.where(np.isfinite(e), e, 1e3)), 1e3)
        expected = [-w[k] * np.sum(e[3 * k : 3 * k + 3] ** 2) for k in range(4)]
        terms = np.empty(4)
        _reward_kernel(a, truth, w, terms)
        np.testing.assert_allclose(terms, expected, rtol=1e-12)
