"""The simulation base of the environments: world, controller, KF, camera, window, spaces.

One :meth:`step` is one estimator tick (5 ms by default): the MPC (re-planning at its own rate)
acts on the feedback state, the world advances at 1 kHz under the motor drivers, the sensors are
read, the OptiState KF steps, the camera renders when a frame is due (60 Hz), and the window of
features moves by one row. The task layers (:mod:`optistate_env.envs.estimation`) choose the
default feedback and how a bad action is handled.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numba as nb
import numpy as np
from gymnasium import spaces

from optistate_env.control.locomotion import LocomotionController
from optistate_env.envs.features import N_FEATURES, FeatureWindow, feature_row
from optistate_env.estimation.optistate_kf import OptiStateKF
from optistate_env.numerics import all_finite
from optistate_env.robots.robot import Robot, load_robot
from optistate_env.rotations import wrap_angle_kernel
from optistate_env.sim.commands import CommandConfig, CommandGenerator
from optistate_env.sim.terrain import TERRAINS
from optistate_env.sim.world import World

__all__ = ["ENV_KWARGS", "FEEDBACKS", "REWARD_TERMS", "OptiStateBaseEnv", "UnknownKeywordError"]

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
}
OBS_BOUND = 1e6  # observations are finite and clipped to ±OBS_BOUND
_ACTION_BOUND = np.array(
    [10.0, 10.0, 1e4, 1e4, 1e4, 100.0, 100.0, 100.0, 100.0, 50.0, 50.0, 50.0], dtype=np.float32
)


FILTERS = ("optistate_kf", "linear_kf")


def _make_filter(name: str, robot: Robot):
    if name == "optistate_kf":
        return OptiStateKF(robot)
    from optistate_env.estimation.linear_kf import LinearKF

    return LinearKF(robot)


def _command_config(command: Any) -> CommandConfig:
    if isinstance(command, str):
        if command not in ("random", "straight"):
            raise ValueError(
                f"command: expected 'random', 'straight' or a (vx, vy, yaw_rate) triple, "
                f"got {command!r}"
            )
        return CommandConfig(mode=command)
    try:
        fixed = tuple(float(v) for v in command)
    except TypeError:
        fixed = ()
    if len(fixed) != 3 or not all(math.isfinite(v) for v in fixed):
        raise ValueError(
            f"command: expected 'random', 'straight' or a finite (vx, vy, yaw_rate), "
            f"got {command!r}"
        )
    return CommandConfig(mode="fixed", fixed=fixed)


@nb.njit(cache=True)
def _reward_kernel(a, truth, weights, terms):  # pragma: no cover - compiled
    """The reward's four terms (REWARD_TERMS: the state's consecutive 3-blocks) into
    ``terms``: ``−w_k Σ e²`` with ``e = a − truth``, angle errors wrapped to (−π, π], and a
    non-finite component scored as an error of 1000."""
    for k in range(4):
        s = 0.0
        for j in range(3 * k, 3 * k + 3):
            e = a[j] - truth[j]
            if k == 0:
                e = wrap_angle_kernel(e)
            if not np.isfinite(e):
                e = 1e3
            s += e * e
        terms[k] = -weights[k] * s


def _bounded(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip(a, lo, hi)`` as two ufunc calls (``np.clip``'s wrapper costs several µs)."""
    out = np.maximum(a, lo)
    return np.minimum(out, hi, out=out)


class UnknownKeywordError(ValueError, TypeError):
    """An unknown ``gym.make`` keyword. A ``ValueError`` (the project's rule for bad input) and a
    ``TypeError`` (what Python raises for unexpected keywords, and what wrappers such as TorchRL's
    ``GymEnv`` probe for when they try optional keywords like ``frameskip``)."""


class OptiStateBaseEnv(gym.Env):
    """Base of ``OptiState/Estimation-v0`` and ``OptiState/ClosedLoop-v0`` (see their manuals)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["depth_array"], "render_fps": 60}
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
        self.robot = self._load_robot(cfg["robot"])
        self.world = World(robot=self.robot, terrain=cfg["terrain"], seed=0)
        self.n_sub = max(1, round(self.dt / self.world.dt))
        self.controller = LocomotionController(self.robot)
        if abs(self.controller.config.control_dt - self.dt) > 1e-12:
            raise ValueError(
                f"dt: the controller runs at {self.controller.config.control_dt} s; got {self.dt}"
            )
        self.kf = _make_filter(cfg["estimator"], self.robot)
        # optionally the other filter too, on the same inputs, reported in info["baseline_state"]
        self.baseline = None
        if cfg["baseline"]:
            other = "linear_kf" if cfg["estimator"] == "optistate_kf" else "optistate_kf"
            self.baseline = _make_filter(other, self.robot)
        self.command_config = _command_config(cfg["command"])
        self.window = FeatureWindow(int(cfg["window"]))
        self.encoder = None
        if cfg["encoder"] is not None:
            self.encoder = self._load_encoder(cfg["encoder"])
        self._camera_on = bool(cfg["depth"]) or self.encoder is not None
        self._reward_w = np.asarray(cfg["reward_weights"], dtype=float)
        self.max_steps = round(float(cfg["episode_seconds"]) / self.dt)

        n, dc = self.window.n, self.world.config.depth
        obs = {
            "kf_state": spaces.Box(-OBS_BOUND, OBS_BOUND, (12,), np.float32),
            "kf_cov": spaces.Box(0.0, OBS_BOUND, (12,), np.float32),
            "sensor_window": spaces.Box(-OBS_BOUND, OBS_BOUND, (n, N_FEATURES), np.float32),
        }
        if self.encoder is not None:
            obs["depth_latent"] = spaces.Box(
                -OBS_BOUND, OBS_BOUND, (n, self.encoder.latent_dim), np.float32
            )
        if cfg["depth"]:
            obs["depth"] = spaces.Box(0.0, dc.max_range * 2, (dc.height, dc.width), np.float32)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(-_ACTION_BOUND, _ACTION_BOUND, dtype=np.float32)
        self._steps = 0

    # -- construction helpers ---------------------------------------------------------------
    @staticmethod
    def _validate(cfg: dict[str, Any]) -> None:
        if cfg["terrain"] not in TERRAINS:
            raise ValueError(f"terrain: expected one of {list(TERRAINS)}, got {cfg['terrain']!r}")
        if cfg["estimator"] not in FILTERS:
            raise ValueError(f"estimator: expected one of {FILTERS}, got {cfg['estimator']!r}")
        if cfg["feedback"] not in FEEDBACKS:
            raise ValueError(f"feedback: expected one of {FEEDBACKS}, got {cfg['feedback']!r}")
        es = cfg["episode_seconds"]
        if not (isinstance(es, (int, float)) and math.isfinite(es) and 0 < es <= 3600):
            raise ValueError(f"episode_seconds: expected a number in (0, 3600], got {es!r}")
        if not isinstance(cfg["baseline"], bool):
            raise ValueError(f"baseline: expected True or False, got {cfg['baseline']!r}")
        if not isinstance(cfg["depth"], bool):
            raise ValueError(f"depth: expected True or False, got {cfg['depth']!r}")
        w = cfg["window"]
        if not (isinstance(w, int) and 1 <= w <= 1000):
            raise ValueError(f"window: expected an int in [1, 1000], got {w!r}")
        rw = np.asarray(cfg["reward_weights"], dtype=float)
        if rw.shape != (4,) or not np.isfinite(rw).all() or np.any(rw < 0):
            raise ValueError(
                "reward_weights: expected 4 non-negative numbers (orientation, position, angular "
                f"velocity, linear velocity), got {cfg['reward_weights']!r}"
            )
        if cfg["render_mode"] not in (None, "depth_array"):
            raise ValueError(
                f"render_mode: expected None or 'depth_array', got {cfg['render_mode']!r}"
            )
        _command_config(cfg["command"])

    @classmethod
    def _load_robot(cls, robot: Any) -> Robot:
        if isinstance(robot, Robot):
            return robot
        key = "builtin" if robot is None else str(robot)
        if key not in cls._robot_cache:
            cls._robot_cache[key] = load_robot(None if robot is None else robot)
        return cls._robot_cache[key]

    def _load_encoder(self, path: Any):
        from optistate_env.perception import load_encoder  # arrives with the learning stage

        return load_encoder(path)

    # -- episode ----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        self.world.reset(rng=np.random.default_rng(rng.integers(2**63)))
        self.commands = CommandGenerator(
            self.command_config, np.random.default_rng(rng.integers(2**63))
        )
        self.controller.reset()
        self.window.reset()
        self._steps = 0
        self.action_fallbacks = 0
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
        self._prev_gyro: np.ndarray | None = None
        self._p = self.robot.kinematics.foot_positions(self.robot.stand_pose)
        self._pdot = np.zeros((4, 3))
        self._sense(np.zeros(12))
        return self._observation(), self._info()

    def _sense(self, forces_w: np.ndarray) -> None:
        """Read the sensors at the current instant, step the KF, render when due, add a row."""
        w = self.world
        t = w.time
        self._reading = reading = w.read_sensors()
        self._contact = self.controller.gait.contact(t)
        self._forces = np.asarray(forces_w, dtype=float)
        self.kf.step(reading, self._forces, self._contact)
        if self.baseline is not None:
            self.baseline.step(reading, self._forces, self._contact)
        q, dq = np.asarray(reading.q, dtype=float), np.asarray(reading.dq, dtype=float)
        if all_finite(q) and all_finite(dq):  # else: keep the last feet
            self._p, self._pdot, _ = self.robot.kinematics.foot_state(q, dq)
        gyro = np.asarray(reading.imu.gyro_b, dtype=float)
        alpha = np.zeros(3) if self._prev_gyro is None else (gyro - self._prev_gyro) / self.dt
        if not all_finite(alpha):
            alpha = np.zeros(3)
        self._prev_gyro = gyro if all_finite(gyro) else self._prev_gyro
        accel = np.asarray(reading.imu.accel_b, dtype=float)
        if not all_finite(accel):
            accel = np.nan_to_num(accel)
        row = feature_row(
            self.kf.state, self._p, self._pdot, accel, alpha, self._forces, self._contact
        )
        self.window.push(row)
        self._new_frame = False
        if self._camera_on and t >= self._next_frame_t - 1e-9:
            self._frame = w.render_depth(noisy=True)
            self._frame_index += 1
            self._next_frame_t += 1.0 / w.config.depth.rate_hz
            self._new_frame = True
            if self.encoder is not None:
                self._latent = self.encoder.encode(self._frame)
        if self._latents is not None:
            self._latents.push(self._latent)

    def _observation(self) -> dict[str, np.ndarray]:
        b = OBS_BOUND
        obs = {
            "kf_state": _bounded(self.kf.state, -b, b).astype(np.float32),
            "kf_cov": _bounded(np.diag(self.kf.cov), 0.0, b).astype(np.float32),
            "sensor_window": _bounded(self.window.array(), -b, b),
        }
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
            "time": np.float64(self.world.time),
            "rejected_measurements": np.int64(self.kf.rejected_total),
            "mpc_fallbacks": np.int64(self.controller.mpc_fallbacks),
            "action_fallbacks": np.int64(self.action_fallbacks),
            "depth_frame": np.int64(self._frame_index),
            "depth_new": np.bool_(self._new_frame),
            "fell": np.bool_(False),
        }
        for name in REWARD_TERMS:
            info[name] = np.float64(0.0 if reward_terms is None else reward_terms[name])
        return info

    # -- stepping ---------------------------------------------------------------------------
    def _check_action(self, action: Any) -> tuple[np.ndarray, bool]:
        """(action as float64 (12,), whether it is usable). Subclasses decide what to do with a
        non-finite one; a wrong shape is always an error."""
        a = np.asarray(action, dtype=float)
        if a.shape != (12,):
            raise ValueError(f"action: expected a state estimate of shape (12,), got {a.shape}")
        return a, bool(np.isfinite(a).all())

    def _reward(self, a: np.ndarray) -> tuple[float, dict[str, float]]:
        terms = np.empty(4)
        _reward_kernel(a, self._truth, self._reward_w, terms)
        named = dict(zip(REWARD_TERMS, terms.tolist(), strict=True))
        return float(sum(named.values())), named

    def step(self, action: Any):
        a, usable = self._check_action(action)
        reward, terms = self._reward(a)
        fb = self.config["feedback"]
        if fb == "truth":
            x_fb = self._truth
        elif fb == "kf":
            x_fb = self.kf.state
        else:
            x_fb = a
            if not usable:
                self.action_fallbacks += 1
        t = self.world.time
        self._command = self.commands(t)
        mc = self.controller.act(
            t, x_fb, self._reading.q, self._reading.dq, self._command, strict=False
        )
        self.world.step_motors(mc.q_des, mc.dq_des, mc.kp, mc.kd, mc.tau_ff, n=self.n_sub)
        self._steps += 1
        self._truth = self.world.true_state()
        self._sense(self.controller.last_forces)
        fell = self.world.fallen(self._truth)
        info = self._info(terms)
        info["fell"] = np.bool_(fell)
        truncated = (self._steps >= self.max_steps) and not fell
        return self._observation(), reward, fell, truncated, info

    def render(self):
        if self.render_mode == "depth_array":
            return self.world.render_depth(noisy=False)
        return None

    def close(self) -> None:
        self.world.close()
