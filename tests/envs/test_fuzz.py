"""Fuzz both ids: random keyword values, actions and sensor faults. Only the documented
exceptions come out (``ValueError`` for bad keywords and actions, ``ResetNeeded`` never: the
loops reset), and no observation or reward is ever non-finite."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import optistate_env  # noqa: F401  (registers the ids)
from optistate_env.envs import ENV_IDS, ActionSubstitutedWarning

_NORMALISED_ACTION_HINT = ".*recommend using a symmetric and normalized space"
_FAST = settings(max_examples=25, suppress_health_check=[HealthCheck.too_slow])

_nasty_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e-300, 1e300, 0.005, 2.0]),
)
_junk = st.sampled_from([None, "", object(), [], {"a": 1}, b"xy", True])
# Each keyword: values it accepts, and values it refuses with a ValueError.
VALID = {
    "terrain": st.sampled_from(["flat", "slippery", "incline", "rough"]),
    "feedback": st.sampled_from([None, "truth", "kf", "action"]),
    "command": st.one_of(
        st.sampled_from(["random", "straight"]), st.tuples(*[st.floats(-3.0, 3.0)] * 3)
    ),
    "episode_seconds": st.one_of(st.floats(1e-6, 3600.0), st.integers(1, 3600)),
    "window": st.integers(1, 1000),
    "dt": st.sampled_from([0.005, np.float64(0.005)]),
    "estimator": st.sampled_from(["optistate_kf", "linear_kf"]),
    "baseline": st.booleans(),
    "depth": st.booleans(),
    "reward_weights": st.lists(st.floats(0.0, 1e6), min_size=4, max_size=4),
    "render_mode": st.sampled_from([None, "rgb_array", "depth_array"]),
    "render_width": st.integers(1, 80),
    "render_height": st.integers(1, 60),
    "robot": st.just(None),
    "encoder": st.just(None),
}
INVALID = {
    "terrain": st.one_of(st.sampled_from(["lava", "FLAT", 3, ("flat",)]), _junk),
    "feedback": st.one_of(st.sampled_from(["oracle", 1.5, b"kf"])),
    "command": st.one_of(
        st.sampled_from(["zigzag", 5, None, {"a": 1}, "xyz"]),
        st.tuples(_nasty_floats, _nasty_floats, _nasty_floats).filter(
            lambda c: not all(np.isfinite(v) and abs(v) <= 3 for v in c)),
        st.lists(st.floats(-1.0, 1.0), max_size=5).filter(lambda c: len(c) != 3),
    ),
    "episode_seconds": st.one_of(st.sampled_from([0, -1, np.nan, np.inf, 3601, "1"]), _junk),
    "window": st.one_of(st.sampled_from([0, -2, 1001, 2.0, "10"]), _junk),
    "dt": st.one_of(st.sampled_from([0.01, 0, -0.005, np.nan, "0.005"]), _junk),
    "estimator": st.one_of(st.sampled_from(["ekf", 0]), _junk),
    "baseline": st.sampled_from([0, 1, "yes", None]),
    "depth": st.sampled_from(["no", None, 1]),
    "reward_weights": st.one_of(
        st.lists(_nasty_floats, max_size=5).filter(
            lambda w: len(w) != 4 or not all(np.isfinite(v) and 0 <= v <= 1e6 for v in w)),
        st.sampled_from([None, "abcd", object(), 1.0]),
    ),
    "render_mode": st.sampled_from(["ansi", "", "rgb"]),
    "render_width": st.one_of(st.sampled_from([0, -5, 10_000, 64.0]), _junk),
    "render_height": st.one_of(st.sampled_from([0, 4097, 48.5]), _junk),
    "robot": st.sampled_from(["/nonexistent/robot.xml", 5, 2.5]),
    "encoder": st.sampled_from(["/nonexistent/vit.pt", 7]),
    "frameskip": st.integers(1, 4),  # not a keyword of ours: refused like any unknown one
}  # fmt: skip


@st.composite
def _keywords(draw):
    """(kwargs, the refused keyword or None): random valid values, sometimes one refused one."""
    kwargs = draw(st.fixed_dictionaries({}, optional=VALID))
    bad = draw(st.one_of(st.none(), st.sampled_from(sorted(INVALID))))
    if bad is not None:
        kwargs[bad] = draw(INVALID[bad])
    return kwargs, bad


def _finite_obs(obs) -> bool:
    return all(np.isfinite(v).all() for v in obs.values())


@pytest.fixture(autouse=True)
def _only_our_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=_NORMALISED_ACTION_HINT)
        warnings.filterwarnings("ignore", category=ActionSubstitutedWarning)
        # gym.make's own note about a render mode outside metadata (then we refuse the mode)
        warnings.filterwarnings("ignore", message=".*not in the possible render_modes")
        yield


@_FAST
@given(env_id=st.sampled_from(ENV_IDS), drawn=_keywords(), seed=st.integers(0, 2**31 - 1))
def test_random_keyword_values_construct_or_raise_value_error(env_id, drawn, seed):
    """Valid values construct and run (finite observations, rewards, frames); one refused value
    among them is a ValueError that says what was expected (or which file is missing)."""
    kwargs, bad = drawn
    if bad is not None:
        with pytest.raises(ValueError) as refusal:
            gym.make(env_id, **kwargs)
        assert "expected" in str(refusal.value) or "no such file" in str(refusal.value)
        return
    env = gym.make(env_id, **kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        assert _finite_obs(obs) and obs in env.observation_space
        for _ in range(3):
            obs, r, term, trunc, _ = env.step(obs["kf_state"])
            assert _finite_obs(obs) and np.isfinite(r)
            if term or trunc:
                obs, _ = env.reset()
        if env.unwrapped.render_mode in ("rgb_array", "depth_array"):
            frame = env.render()
            assert frame.ndim in (2, 3) and np.isfinite(frame).all()
    finally:
        env.close()


_ENVS: dict[str, gym.Env] = {}


def _env(env_id: str) -> gym.Env:
    """One env per id for all examples (each example resets it with its own seed)."""
    if env_id not in _ENVS:
        _ENVS[env_id] = gym.make(env_id, episode_seconds=0.1, terrain="rough")
    return _ENVS[env_id]


_vectors = st.one_of(
    st.lists(_nasty_floats, min_size=12, max_size=12).map(np.array),
    st.sampled_from([1e9, -1e9, np.nan, np.inf, -np.inf, 11.0]).map(lambda v: np.full(12, v)),
)
_wrong = st.one_of(
    st.lists(st.floats(-1, 1), min_size=0, max_size=24).filter(lambda a: len(a) != 12),
    st.sampled_from([None, "twelve", object(), {"a": 1}, [[0.0] * 12], np.zeros((3, 4))]),
)
# an action: the env's estimate (sometimes nudged in one component), a nasty vector, or junk
_actions = st.one_of(
    st.just("kf"),
    st.tuples(st.integers(0, 11), _nasty_floats),
    _vectors,
    _wrong,
)


@_FAST
@given(env_id=st.sampled_from(ENV_IDS), seed=st.integers(0, 2**31 - 1),
       actions=st.lists(_actions, min_size=1, max_size=30))  # fmt: skip
def test_random_actions_give_documented_behaviour(env_id, seed, actions):
    env = _env(env_id)
    core = env.unwrapped
    box = env.action_space
    obs, info = env.reset(seed=seed)
    substituted = 0
    for spec in actions:
        if isinstance(spec, str):
            a = obs["kf_state"]
        elif isinstance(spec, tuple):
            a = obs["kf_state"].astype(float)
            a[spec[0]] = spec[1]
        else:
            a = spec
        arr = None
        try:
            arr = np.asarray(a, dtype=float)
        except (TypeError, ValueError):
            pass
        if arr is None or arr.shape != (12,):
            with pytest.raises(ValueError, match=r"shape \(12,\)"):
                env.step(a)
            continue
        finite = bool(np.isfinite(arr).all())
        in_box = finite and bool(np.all(arr >= box.low) and np.all(arr <= box.high))
        if env_id == "OptiState/Estimation-v0" and not finite:
            with pytest.raises(ValueError, match="finite"):
                env.step(a)
            continue
        obs, r, term, trunc, info = env.step(a)
        assert _finite_obs(obs) and np.isfinite(r) and obs in env.observation_space
        if core.config["feedback"] == "action":
            substituted += not in_box
            assert info["action_fallbacks"] == substituted
        if term or trunc:
            obs, info = env.reset()
            substituted = 0


_GROUPS = ("orientation", "gyro", "accel", "q", "dq")
_faults = st.dictionaries(
    st.sampled_from(_GROUPS),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300]),
    max_size=3,
)


def _faulty(reading, fault: dict[str, float]):
    imu = reading.imu
    full = {name: np.full(np.shape(getattr(imu, name)), fault["orientation"])
            for name in ("euler", "quat_wxyz")} if "orientation" in fault else {}  # fmt: skip
    if "gyro" in fault:
        full["gyro_b"] = np.full(3, fault["gyro"])
    if "accel" in fault:
        full["accel_b"] = np.full(3, fault["accel"])
    imu = dataclasses.replace(imu, **full)
    joints = {k: np.full(12, fault[k]) for k in ("q", "dq") if k in fault}
    return dataclasses.replace(reading, imu=imu, **joints)


@_FAST
@given(env_id=st.sampled_from(ENV_IDS), seed=st.integers(0, 2**31 - 1),
       schedule=st.lists(_faults, min_size=5, max_size=30))  # fmt: skip
def test_sensor_faults_never_reach_the_observation_as_non_finite(env_id, seed, schedule):
    env = _env(env_id)
    world = env.unwrapped.world
    read = type(world).read_sensors
    tick = {"k": 0}

    def faulty_read(self=world):
        r = read(self)
        k = tick["k"]
        return _faulty(r, schedule[k]) if k < len(schedule) else r

    world.read_sensors = faulty_read
    try:
        obs, _ = env.reset(seed=seed)
        for k in range(len(schedule) + 2):
            tick["k"] = k + 1  # the reading taken inside this step
            obs, r, term, trunc, info = env.step(obs["kf_state"])
            assert _finite_obs(obs) and np.isfinite(r) and obs in env.observation_space
            fault = schedule[k + 1] if k + 1 < len(schedule) else {}
            nonfinite = {g for g, v in fault.items() if not np.isfinite(v)}
            expected = [0.0 if g in nonfinite else 1.0 for g in _GROUPS]
            np.testing.assert_array_equal(obs["readings_valid"], expected)
            if term or trunc:
                tick["k"] = len(schedule)  # the rest of this example runs clean
                obs, _ = env.reset()
    finally:
        del world.read_sensors
