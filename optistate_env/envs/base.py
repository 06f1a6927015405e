"""The simulation base of the environments: world, controller, KF, camera, window, spaces.

One :meth:`step` is one estimator tick (5 ms by default): the MPC (re-planning at its own rate)
acts on the feedback state, the world advances at 1 kHz under the motor drivers, the sensors are
read, the OptiState KF steps, the camera renders when a frame is due (60 Hz), and the window of
features moves by one row. The task layers (:mod:`optistate_env.envs.estimation`) choose the
default feedback and how a non-finite action is handled; an action outside the action ``Box``
that would feed the MPC is replaced by the env's own filter estimate for that tick, counted and
warned about (:class:`ActionSubstitutedWarning`, once an episode).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numba as nb
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from optistate_env import estimators
from optistate_env.control.locomotion import LocomotionController
from optistate_env.conventions import N_FEATURES, pack_inputs
from optistate_env.envs.readings import READING_KEYS, RawReadings
from optistate_env.envs.render import RENDER_MODES, HumanViewer, TrackingCamera, display_available
from optistate_env.estimators import EstimatorSpec
from optistate_env.features import FeatureRows, FeatureWindow
from optistate_env.robots.robot import Robot, load_robot
from optistate_env.rotations import wrap_angle_kernel
from optistate_env.sim.commands import CommandConfig, CommandGenerator
from optistate_env.sim.disturbances import DisturbanceRun, Disturbances, Faults
from optistate_env.sim.terrain import TERRAINS
from optistate_env.sim.world import POSE_LIMIT, World, check_pose

__all__ = [
    "ENV_KWARGS",
    "FEEDBACKS",
    "RESET_OPTIONS",
    "REWARD_TERMS",
    "START_SPREAD",
    "ActionSubstitutedWarning",
    "OptiStateBaseEnv",
    "UnknownKeywordError",
    "check_start_pose",
]

FEEDBACKS = ("truth", "kf", "action")
# The reward's named terms and the state components each one scores.
REWARD_TERMS = {
    "reward_orientation": slice(0, 3),
    "reward_position": slice(3, 6),
    "reward_angular_velocity": slice(6, 9),
    "reward_linear_velocity": slice(9, 12),
}
assert [sl.start for sl in REWARD_TERMS.values()] == [0, 3, 6, 9]
# Every keyword both ids accept, with its default (None: the task's own default).
ENV_KWARGS: dict[str, Any] = {
    "terrain": "flat",
    "robot": None,
    "feedback": None,
    "command": "random",
    "episode_seconds": 30.0,
    "encoder": None,
    "depth": False,
    "window": 10,
    "dt": 0.005,
    "estimator": "optistate_kf",
    "baseline": False,
    "reward_weights": (1.0, 1.0, 1.0, 1.0),
    "render_mode": None,
    "render_width": 640,
    "render_height": 480,
    "disturbances": None,
    "faults": None,
    "start_pose": None,
}
# reset(options=...) keys: the start pose of that episode (x, y, yaw), m, m, rad
RESET_OPTIONS = ("start_pose",)
START_SPREAD = 5.0  # start_pose="random": x, y uniform in ±START_SPREAD m, yaw in [−π, π)
OBS_BOUND = 1e6  # observations are finite and clipped to ±OBS_BOUND
ERROR_CAP = 1e3  # the reward's per-component error cap (a non-finite component scores it)
_ACTION_BOUND = np.array(
    [10.0, 10.0, 1e4, 1e4, 1e4, 100.0, 100.0, 100.0, 100.0, 50.0, 50.0, 50.0], dtype=np.float32
)


def _estimator_spec(value: Any) -> EstimatorSpec:
    """The env's ``estimator=``: a registry name, one instance in the short form
    (``"gru:checkpoint=PATH"``) or an :class:`~optistate_env.estimators.EstimatorSpec`."""
    if isinstance(value, EstimatorSpec):
        return value
    if not isinstance(value, str):
        raise ValueError(f"estimator: expected one of {estimators.available()}, got {value!r}")
    specs = estimators.parse_specs(value)
    if len(specs) != 1:
        raise ValueError(f"estimator: expected one estimator, got {value!r}")
    return specs[0]


def _make_filter(value: Any, robot: Robot, truth: Callable[[], np.ndarray]):
    """The env's estimator (registry); one that reads the truth gets ``truth`` (the true state
    of the tick it estimates)."""
    est = _estimator_spec(value).make(robot)
    estimators.attach_truth(est, truth)
    return est


def _command_config(command: Any) -> CommandConfig:
    if isinstance(command, CommandConfig):
        return command
    if isinstance(command, str):
        if command not in ("random", "straight"):
            raise ValueError(
                f"command: expected 'random', 'straight' or a (vx, vy, yaw_rate) triple, "
                f"got {command!r}"
            )
        return CommandConfig(mode=command)
    try:
        fixed = tuple(float(v) for v in command)
    except (TypeError, ValueError):
        fixed = ()
    if len(fixed) != 3 or not all(math.isfinite(v) and abs(v) <= 3.0 for v in fixed):
        raise ValueError(
            f"command: expected 'random', 'straight' or a finite (vx, vy, yaw_rate) within ±3 "
            f"(m/s, rad/s), got {command!r}"
        )
    return CommandConfig(mode="fixed", fixed=fixed)


def check_start_pose(value: Any) -> tuple[float, float, float] | str | None:
    """The env's ``start_pose`` (and ``reset(options={"start_pose": ...})``): None or
    ``"origin"`` (the origin facing +x; returned as None), ``"random"`` (drawn at every reset),
    or a fixed ``(x, y, yaw)`` (returned as floats).

    Raises:
        ValueError: anything else, saying what was expected.
    """
    if value is None or (isinstance(value, str) and value == "origin"):
        return None
    if isinstance(value, str) and value == "random":
        return value
    try:
        return check_pose(value)
    except ValueError:
        raise ValueError(
            f"start_pose: expected None, 'origin', 'random' or (x, y, yaw): finite numbers, "
            f"|x|, |y| <= {POSE_LIMIT:g} m, yaw in rad, got {value!r}"
        ) from None


@nb.njit(cache=True)
def _reward_kernel(a, truth, weights, terms):  # pragma: no cover - compiled
    """The reward's four terms (REWARD_TERMS: the state's consecutive 3-blocks) into
    ``terms``: ``−w_k Σ e²`` with ``e = a − truth``, angle errors wrapped to (−π, π], each
    error capped at ±1000 and a non-finite component scored as an error of 1000 (so the reward
    is always finite)."""
    for k in range(4):
        s = 0.0
        for j in range(3 * k, 3 * k + 3):
            e = a[j] - truth[j]
            if k == 0:
                e = wrap_angle_kernel(e)
            if not np.isfinite(e):
                e = 1e3
            e = min(abs(e), 1e3)
            s += e * e
        terms[k] = -weights[k] * s


@nb.njit(cache=True)
def _in_box(a, lo, hi):  # pragma: no cover - compiled
    """Whether ``lo <= a <= hi`` everywhere (False for NaN)."""
    for i in range(a.size):
        if not (lo[i] <= a[i] <= hi[i]):
            return False
    return True


def _bounded(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip(a, lo, hi)`` as two ufunc calls (``np.clip``'s wrapper costs several µs)."""
    out = np.maximum(a, lo)
    return np.minimum(out, hi, out=out)


def estimation_spaces(n: int) -> dict[str, spaces.Box]:
    """The observation entries every estimation env shares (a window of ``n`` feature rows):
    the filter's state and covariance diagonal, the feature window and the raw readings."""
    obs = {
        "kf_state": spaces.Box(-OBS_BOUND, OBS_BOUND, (12,), np.float32),
        "kf_cov": spaces.Box(0.0, OBS_BOUND, (12,), np.float32),
        "sensor_window": spaces.Box(-OBS_BOUND, OBS_BOUND, (n, N_FEATURES), np.float32),
    }
    for key, (_, size) in READING_KEYS.items():
        lo = 0.0 if key == "readings_valid" else -OBS_BOUND
        hi = 1.0 if key == "readings_valid" else OBS_BOUND
        obs[key] = spaces.Box(lo, hi, (size,), np.float32)
    return obs


class ActionSubstitutedWarning(UserWarning):
    """An action that would feed the MPC was outside the action ``Box`` or non-finite; the MPC
    got the env's own filter estimate for that tick instead (``info["action_fallbacks"]``
    counts every such tick; the warning comes once an episode)."""


class UnknownKeywordError(ValueError, TypeError):
    """An unknown ``gym.make`` keyword. A ``ValueError`` (the project's rule for bad input) and a
    ``TypeError`` (what Python raises for unexpected keywords, and what wrappers such as TorchRL's
    ``GymEnv`` probe for when they try optional keywords like ``frameskip``)."""


class OptiStateBaseEnv(gym.Env):
    """Base of ``OptiState/Estimation-v0`` and ``OptiState/ClosedLoop-v0`` (see their manuals)."""

    # Every mode the env implements (so ``gym.make`` hands "human" to the env, which refuses it
    # clearly where there is no display, instead of wrapping it in Gymnasium's pygame
    # HumanRendering). An instance's ``metadata`` lists the modes usable on this machine.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES), "render_fps": 200}
    default_feedback = "kf"
    _robot_cache: ClassVar[dict[str, Robot]] = {}

    def __init__(self, **kwargs: Any) -> None:
        unknown = sorted(set(kwargs) - set(ENV_KWARGS))
        if unknown:
            raise UnknownKeywordError(
                f"__init__() got an unexpected keyword argument {unknown[0]!r} (unknown: "
                f"{unknown}); expected some of {sorted(ENV_KWARGS)}"
            )
        cfg = {**ENV_KWARGS, **kwargs}
        if cfg["feedback"] is None:
            cfg["feedback"] = self.default_feedback
        self._validate(cfg)
        self.config = cfg
        self.render_mode = cfg["render_mode"]
        self.dt = float(cfg["dt"])
        self.metadata = {
            "render_modes": [m for m in RENDER_MODES if m != "human" or display_available()],
            "render_fps": 1.0 / self.dt,
        }
        self.robot = self._load_robot(cfg["robot"])
        self.world = World(robot=self.robot, terrain=cfg["terrain"], seed=0)
        self.n_sub = max(1, round(self.dt / self.world.dt))
        self.disturbances = Disturbances.from_value(cfg["disturbances"])
        self.faults = Faults.from_value(cfg["faults"])
        if self.disturbances.payload:
            self.world.set_payload(self.disturbances.payload)  # the simulated model only
        self.disturbance_run: DisturbanceRun | None = None  # made at every reset
        self.controller = LocomotionController(self.robot)
        if abs(self.controller.config.control_dt - self.dt) > 1e-12:
            raise ValueError(
                f"dt: expected the controller's tick, {self.controller.config.control_dt} s, got "
                f"{self.dt}"
            )
        self.kf = _make_filter(cfg["estimator"], self.robot, lambda: self._truth)
        # the registry name of the estimator behind kf_state and the window's x̂ columns (what a
        # learned policy on sensor_window must have been trained over: its model.base)
        self.estimator_name = _estimator_spec(cfg["estimator"]).name
        # optionally the other filter too, on the same inputs, reported in info["baseline_state"]
        self.baseline = None
        if cfg["baseline"]:
            other = "linear_kf" if cfg["estimator"] == "optistate_kf" else "optistate_kf"
            self.baseline = _make_filter(other, self.robot, lambda: self._truth)
        self.command_config = _command_config(cfg["command"])
        self.window = FeatureWindow(int(cfg["window"]))
        self.rows = FeatureRows(self.robot.kinematics, self.robot.stand_pose, self.dt, OBS_BOUND)
        self.readings = RawReadings(OBS_BOUND)
        self.encoder = None
        if cfg["encoder"] is not None:
            self.encoder = self._load_encoder(cfg["encoder"])
        self._camera_on = bool(cfg["depth"]) or self.encoder is not None
        self._reward_w = np.asarray(cfg["reward_weights"], dtype=float)
        self.max_steps = round(float(cfg["episode_seconds"]) / self.dt)
        self._tracking: TrackingCamera | None = None
        self._viewer: HumanViewer | None = None

        n, dc = self.window.n, self.world.config.depth
        obs = estimation_spaces(n)
        if self.encoder is not None:
            obs["depth_latent"] = spaces.Box(
                -OBS_BOUND, OBS_BOUND, (n, self.encoder.latent_dim), np.float32
            )
        if cfg["depth"]:
            obs["depth"] = spaces.Box(0.0, dc.max_range * 2, (dc.height, dc.width), np.float32)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(-_ACTION_BOUND, _ACTION_BOUND, dtype=np.float32)
        self._action_lo = self.action_space.low.astype(float)
        self._action_hi = self.action_space.high.astype(float)
        self._steps = 0
        self._needs_reset = True  # until the first reset, and again once an episode has ended

    # -- construction helpers ---------------------------------------------------------------
    @staticmethod
    def _validate(cfg: dict[str, Any]) -> None:
        def is_number(v: Any) -> bool:
            return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
                v, (bool, np.bool_)
            )

        def is_int(v: Any) -> bool:
            return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

        for key, names in (("terrain", TERRAINS), ("feedback", FEEDBACKS)):
            if not isinstance(cfg[key], str) or cfg[key] not in names:
                raise ValueError(f"{key}: expected one of {list(names)}, got {cfg[key]!r}")
        _estimator_spec(cfg["estimator"])  # unknown names: a ValueError listing available()
        es = cfg["episode_seconds"]
        if not (is_number(es) and math.isfinite(es) and 0 < es <= 3600):
            raise ValueError(f"episode_seconds: expected a number in (0, 3600], got {es!r}")
        dt = cfg["dt"]
        if not (is_number(dt) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")
        for key in ("baseline", "depth"):
            if not isinstance(cfg[key], bool):
                raise ValueError(f"{key}: expected True or False, got {cfg[key]!r}")
        w = cfg["window"]
        if not (is_int(w) and 1 <= w <= 1000):
            raise ValueError(f"window: expected an int in [1, 1000], got {w!r}")
        for key in ("robot", "encoder"):
            v = cfg[key]
            ok = (
                v is None
                or isinstance(v, (str, os.PathLike))
                or (key == "robot" and isinstance(v, Robot))
            )
            if not ok:
                raise ValueError(f"{key}: expected None or a file path, got {v!r}")
        try:
            rw = np.asarray(cfg["reward_weights"], dtype=float)
        except (TypeError, ValueError):
            rw = np.full(0, np.nan)
        if rw.shape != (4,) or not np.isfinite(rw).all() or np.any(rw < 0) or np.any(rw > 1e6):
            raise ValueError(
                "reward_weights: expected 4 numbers in [0, 1e6] (orientation, position, angular "
                f"velocity, linear velocity), got {cfg['reward_weights']!r}"
            )
        mode = cfg["render_mode"]
        if mode is not None and (not isinstance(mode, str) or mode not in RENDER_MODES):
            raise ValueError(
                f"render_mode: expected None or one of {list(RENDER_MODES)}, got {mode!r}"
            )
        if mode == "human" and not display_available():
            raise ValueError(
                "render_mode='human': expected a display (DISPLAY or WAYLAND_DISPLAY set), found "
                "none; render_mode='rgb_array' draws the same tracking view offscreen"
            )
        for key in ("render_width", "render_height"):
            v = cfg[key]
            if not (is_int(v) and 1 <= v <= 4096):
                raise ValueError(f"{key}: expected an int in [1, 4096] pixels, got {v!r}")
        _command_config(cfg["command"])
        check_start_pose(cfg["start_pose"])
        for key, kind in (("disturbances", Disturbances), ("faults", Faults)):
            try:
                kind.from_value(cfg[key])
            except ValueError as exc:
                raise ValueError(f"{key}: {exc}") from exc

    @classmethod
    def _load_robot(cls, robot: Any) -> Robot:
        if isinstance(robot, Robot):
            return robot
        key = "builtin" if robot is None else str(robot)
        if key not in cls._robot_cache:
            cls._robot_cache[key] = load_robot(None if robot is None else robot)
        return cls._robot_cache[key]

    def _load_encoder(self, path: Any):
        from optistate_env.perception import load_encoder

        return load_encoder(path)

    # -- episode ----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        pose = self._episode_pose(options)  # refuses bad options before anything changes
        rng = self.np_random
        world_rng = np.random.default_rng(rng.integers(2**63))
        self.commands = CommandGenerator(
            self.command_config, np.random.default_rng(rng.integers(2**63))
        )
        # only a scenario with random pushes draws (so other episodes' streams are unchanged)
        push_rng = (
            np.random.default_rng(rng.integers(2**63))
            if self.disturbances.push_every is not None
            else None
        )
        if pose == "random":  # drawn last, and only then: the other streams are unchanged
            u = rng.uniform(-1.0, 1.0, size=3)
            pose = (START_SPREAD * u[0], START_SPREAD * u[1], math.pi * u[2])
        self.start_pose = (0.0, 0.0, 0.0) if pose is None else tuple(float(v) for v in pose)
        self.world.reset(rng=world_rng, pose=pose)
        self.disturbance_run = (
            DisturbanceRun(self.disturbances, self.faults, self.world, self.dt, push_rng)
            if self.disturbances.timed or self.faults.timed
            else None
        )
        self._pushing = False
        self.controller.reset()
        self.window.reset()
        self.readings.reset()
        self._steps = 0
        self._needs_reset = False
        self.action_fallbacks = 0
        self._warned_substitution = False
        self._frame = None
        self._frame_index = -1
        self._next_frame_t = 0.0
        self._latents = (
            None if self.encoder is None else FeatureWindow(self.window.n, self.encoder.latent_dim)
        )
        self._truth = self.world.true_state()
        self._command = np.zeros(3)
        self.kf.reset(self._truth)  # aligned with the motion-capture frame at t = 0
        if self.baseline is not None:
            self.baseline.reset(self._truth)
        self.rows.reset()
        self._sense(np.zeros(12))
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info()

    def _episode_pose(self, options: dict[str, Any] | None) -> tuple[float, ...] | str | None:
        """The start pose of the episode: ``options["start_pose"]``, else the ``start_pose``
        keyword's."""
        if options is None:
            return check_start_pose(self.config["start_pose"])
        if not isinstance(options, dict):
            raise ValueError(f"reset options: expected a dict or None, got {options!r}")
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(
                f"reset options: unknown key(s) {unknown}: expected some of {list(RESET_OPTIONS)}"
            )
        if "start_pose" not in options:
            return check_start_pose(self.config["start_pose"])
        return check_start_pose(options["start_pose"])

    def _sense(self, forces_w: np.ndarray) -> None:
        """Read the sensors at the current instant, step the KF, render when due, add a row."""
        w = self.world
        t = w.time
        reading = w.read_sensors()
        if self.disturbance_run is not None:  # sensor faults: everything downstream sees them
            reading = self.disturbance_run.reading(reading)
        self._reading = reading
        self.readings.update(reading)
        self._contact = self.controller.gait.contact(t)
        self._forces = np.asarray(forces_w, dtype=float)
        # the frame first: an estimator that reads depth latents (a vision gru) gets the
        # latest one before its step (rendering reads the stepped world only, so the order
        # changes no data)
        self._new_frame = False
        if self._camera_on and t >= self._next_frame_t - 1e-9:
            self._frame = w.render_depth(noisy=True)
            self._frame_index += 1
            self._next_frame_t += 1.0 / w.config.depth.rate_hz
            self._new_frame = True
            if self.encoder is not None:
                self._latent = self.encoder.encode(self._frame)
        if self.encoder is not None and getattr(self.kf, "uses_vision", False):
            self.kf.depth_latent = self._latent
        self.kf.step(reading, self._forces, self._contact)
        if self.baseline is not None:
            self.baseline.step(reading, self._forces, self._contact)
        self._inputs = pack_inputs(reading, self._forces, self._contact)  # a fresh row
        self.window.push(self.rows.row(self.kf.state, reading, self._forces, self._contact))
        if self._latents is not None:
            self._latents.push(self._latent)

    def _observation(self) -> dict[str, np.ndarray]:
        b = OBS_BOUND
        obs = {
            "kf_state": _bounded(self.kf.state, -b, b).astype(np.float32),
            "kf_cov": _bounded(np.diag(self.kf.cov), 0.0, b).astype(np.float32),
            "sensor_window": self.window.array(),  # rows are clipped to ±b when made
        }
        obs |= self.readings.observation()
        if self._latents is not None:
            obs["depth_latent"] = _bounded(self._latents.array(), -b, b)
        if self.config["depth"]:
            obs["depth"] = self._frame.astype(np.float32)
        return obs

    def _info(self, reward_terms: dict[str, float] | None = None) -> dict[str, Any]:
        # numpy scalars (not Python ones), so array-minded readers (TorchRL's) take them as is
        info: dict[str, Any] = {
            "true_state": self._truth.copy(),
            "kf_state": self.kf.state.copy(),
            "baseline_state": (
                np.zeros(12) if self.baseline is None else self.baseline.state.copy()
            ),
            "command": self._command.copy(),
            # this tick's estimator inputs, float64 (conventions.INPUT_COLUMNS): what a
            # recording stores so that any estimator can be replayed on it exactly
            "inputs": self._inputs,
            "time": np.float64(self.world.time),
            "rejected_measurements": np.int64(self.kf.rejected_total),
            "mpc_fallbacks": np.int64(self.controller.mpc_fallbacks),
            "action_fallbacks": np.int64(self.action_fallbacks),
            "depth_frame": np.int64(self._frame_index),
            "depth_new": np.bool_(self._new_frame),
            "fell": np.bool_(False),
            "left_terrain": np.bool_(False),
            "pushing": np.bool_(self._pushing),
        }
        for name in REWARD_TERMS:
            info[name] = np.float64(0.0 if reward_terms is None else reward_terms[name])
        return info

    # -- stepping ---------------------------------------------------------------------------
    def _check_action(self, action: Any) -> tuple[np.ndarray, bool]:
        """(action as float64 (12,), whether it lies in the action ``Box``: finite and within
        the bounds). Subclasses decide what a non-finite one does; a wrong shape (or something
        that is not numbers) is always an error."""
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"action: expected a state estimate of shape (12,), got {type(action).__name__}"
                f" ({exc})"
            ) from exc
        if a.shape != (12,):
            raise ValueError(f"action: expected a state estimate of shape (12,), got {a.shape}")
        return a, bool(_in_box(a, self._action_lo, self._action_hi))

    def _substitute(self, a: np.ndarray) -> np.ndarray:
        """The state the MPC gets in place of an unusable action: the env's own filter estimate
        at this observation's time (``obs["kf_state"]``); counted, warned about once."""
        self.action_fallbacks += 1
        if not self._warned_substitution:
            self._warned_substitution = True
            what = "non-finite" if not np.isfinite(a).all() else "outside the action Box"
            name = self.spec.id if self.spec is not None else type(self).__name__
            warnings.warn(
                f"{name}: the action at t = {self.world.time:.3f} s is {what} (expected a finite "
                f"state estimate within action_space, got {np.array2string(a, precision=3)}); "
                f"the MPC acts on the env's own {self.config['estimator']} estimate for that "
                "tick. Every such tick is counted in info['action_fallbacks']; this warning "
                "comes once an episode.",
                ActionSubstitutedWarning,
                stacklevel=3,
            )
        return self.kf.state

    def _reward(self, a: np.ndarray) -> tuple[float, dict[str, float]]:
        terms = np.empty(4)
        _reward_kernel(a, self._truth, self._reward_w, terms)
        named = dict(zip(REWARD_TERMS, terms.tolist(), strict=True))
        return float(sum(named.values())), named

    def step(self, action: Any):
        if self._needs_reset:
            raise ResetNeeded(
                "step: expected reset() first: "
                + (
                    "the env has not been reset yet"
                    if self._steps == 0
                    else f"the episode ended (terminated or truncated) at t = "
                    f"{self.world.time:.3f} s"
                )
            )
        a, in_box = self._check_action(action)
        reward, terms = self._reward(a)
        fb = self.config["feedback"]
        if fb == "truth":
            x_fb = self._truth
        elif fb == "kf":
            x_fb = self.kf.state
        else:
            x_fb = a if in_box else self._substitute(a)
        t = self.world.time
        self._command = self.commands(t)
        mc = self.controller.act(
            t, x_fb, self._reading.q, self._reading.dq, self._command, strict=False
        )
        if self.disturbance_run is not None:  # trunk force and ground friction of this tick
            self._pushing = self.disturbance_run.before_tick(t)
        self.world.step_motors(mc.q_des, mc.dq_des, mc.kp, mc.kd, mc.tau_ff, n=self.n_sub)
        self._steps += 1
        self._truth = self.world.true_state()
        self._sense(self.controller.last_forces)
        # off the simulated ground is the world's failure, never the robot's: no fall, truncated
        left = self.world.left_terrain(self._truth)
        fell = not left and self.world.fallen(self._truth)
        info = self._info(terms)
        info["fell"] = np.bool_(fell)
        info["left_terrain"] = np.bool_(left)
        truncated = (self._steps >= self.max_steps or left) and not fell
        self._needs_reset = fell or truncated
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, fell, truncated, info

    def render(self):
        """The frame of :attr:`render_mode`: ``"rgb_array"``, (render_height, render_width, 3)
        uint8 from the tracking camera; ``"depth_array"``, the depth camera's noise-free
        (224, 224) float32 image, m, 0 = missing; ``"human"``, draws in MuJoCo's viewer (called
        by reset and step) and returns None; ``None``: nothing."""
        mode = self.render_mode
        if mode == "rgb_array":
            if self._tracking is None:
                cfg = self.config
                self._tracking = TrackingCamera(
                    self.world, cfg["render_width"], cfg["render_height"]
                )
            return self._tracking.rgb()
        if mode == "depth_array":
            return self.world.render_depth(noisy=False)
        if mode == "human":
            if self._viewer is None:
                self._viewer = HumanViewer(self.world)
            self._viewer.show()
        return None

    def close(self) -> None:
        for r in (self._tracking, self._viewer):
            if r is not None:
                r.close()
        self._tracking = self._viewer = None
        self.world.close()
