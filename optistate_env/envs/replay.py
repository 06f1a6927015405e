"""``OptiState/Replay-v0``: stepping through a recorded log, no physics.

A log is an imported robot log (``optistate import``, :mod:`optistate_env.logs`) or any
:class:`~optistate_env.estimation.recording.Recording` (a dataset trajectory's,
``open_dataset(DIR).recording(traj_id)``, or a trial's). Each step is one
recorded tick: the env's estimator (``estimator=``, any registry name or instance) steps on
the tick's recorded inputs, exactly as :func:`~optistate_env.estimation.recording.replay` does
(tested equal), and the observation is built from them as ``OptiState/Estimation-v0`` builds
its own.

**Observation.** The keys of ``OptiState/Estimation-v0`` (its manual:
:mod:`optistate_env.envs.estimation`): ``kf_state`` (12,), ``kf_cov`` (12,), ``sensor_window``
(N, 58), the raw readings ``imu_euler``, ``imu_quat_wxyz``, ``gyro_b``, ``accel_b``,
``joint_pos``, ``joint_vel`` and ``readings_valid``. A log has no depth frames, so
``depth=True``, ``encoder=`` and a vision GRU estimator are refused with the reason.

**Action.** ``Box(12,)``, the state estimate at the observation's tick (DESIGN §3), as in
``Estimation-v0``. **Reward**: minus the weighted, capped error of the action against the
recorded truth, the same named terms (``info["reward_orientation"]``, ...); on a log without
ground truth the reward is 0 and ``info["has_truth"]`` is False.

**Episode.** ``reset`` goes to the log's first tick (the estimator starts at the first true
state, or its own default without truth); the episode is truncated at the last tick, never
terminated (a log does not fall). ``seed`` is accepted and changes nothing: a replay has no
randomness.

**Arguments.** ``log`` (an imported-log folder), ``recording`` (instead of ``log``),
``robot`` (None: the robot the log records), ``estimator`` ("optistate_kf"), ``window`` (10),
``reward_weights`` ((1, 1, 1, 1)), ``depth`` (False), ``encoder`` (None).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from optistate_env import estimators
from optistate_env.envs.base import (
    _ACTION_BOUND,
    OBS_BOUND,
    REWARD_TERMS,
    _reward_kernel,
    estimation_spaces,
)
from optistate_env.envs.readings import RawReadings
from optistate_env.estimation.recording import Recording
from optistate_env.features import FeatureRows, FeatureWindow
from optistate_env.logs.format import is_log, open_log
from optistate_env.logs.needs import check_estimator
from optistate_env.robots import load_robot_model

__all__ = ["REPLAY_KWARGS", "ReplayEnv"]

REPLAY_KWARGS: dict[str, Any] = {
    "log": None,
    "recording": None,
    "robot": None,
    "estimator": "optistate_kf",
    "window": 10,
    "reward_weights": (1.0, 1.0, 1.0, 1.0),
    "depth": False,
    "encoder": None,
}


def _load(cfg: dict[str, Any]) -> tuple[Recording, dict[str, Any], Any]:
    """(recording, what the log lacks, the robot's path) of the env's source."""
    if (cfg["log"] is None) == (cfg["recording"] is None):
        raise ValueError("Replay-v0: expected one of log=PATH or recording=Recording")
    if cfg["recording"] is not None:
        rec = cfg["recording"]
        if not isinstance(rec, Recording):
            raise ValueError(f"recording: expected a Recording, got {type(rec).__name__}")
        lacks = dict(rec.meta.get("lacks") or {})
        lacks.setdefault("depth", "Replay-v0 replays a recording's inputs, not depth frames")
        return rec, lacks, rec.meta.get("robot")
    path = Path(cfg["log"])
    if not is_log(path):  # the datasets live a layer above the envs: their recordings come in
        raise ValueError(
            f"log: {path} is not an imported log (optistate import ...); for a dataset "
            "trajectory pass recording=open_dataset(DIR).recording(TRAJ_ID)"
        )
    lg = open_log(path)
    return lg.recording(), dict(lg.meta.get("lacks", {})), lg.meta.get("robot")


class ReplayEnv(gym.Env):
    __doc__ = __doc__

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "render_fps": 200}

    def __init__(self, **kwargs: Any) -> None:
        unknown = sorted(set(kwargs) - set(REPLAY_KWARGS))
        if unknown:
            raise ValueError(
                f"Replay-v0: unknown keyword arguments {unknown}; expected some of "
                f"{sorted(REPLAY_KWARGS)}"
            )
        cfg = {**REPLAY_KWARGS, **kwargs}
        self.config = cfg
        rec, lacks, robot_path = _load(cfg)
        self.recording = rec
        self.lacks = lacks
        if cfg["depth"] or cfg["encoder"] is not None:
            what = "depth=True" if cfg["depth"] else "encoder="
            raise ValueError(
                f"Replay-v0: {what} needs depth frames, and this log has none "
                f"({lacks.get('depth', 'no depth frames')})"
            )
        spec = estimators.parse_specs(cfg["estimator"])
        if len(spec) != 1:
            raise ValueError(f"estimator: expected one estimator, got {cfg['estimator']!r}")
        self.spec = spec[0]
        check_estimator(self.spec, {"lacks": lacks})
        robot = cfg["robot"]
        if robot is None or isinstance(robot, (str, Path)):
            robot = load_robot_model(robot if robot is not None else robot_path)
        self.robot = robot
        self.dt = float(rec.meta.get("dt", 0.005))
        self.metadata = {"render_modes": [], "render_fps": 1.0 / self.dt}
        self.has_truth = bool(np.isfinite(rec["true_state"]).all())
        self._k = 0
        self.kf = self.spec.make(robot)
        estimators.attach_truth(self.kf, lambda: rec["true_state"][self._k])
        self.window = FeatureWindow(int(cfg["window"]))
        self.rows = FeatureRows(robot.kinematics, robot.stand_pose, self.dt, OBS_BOUND)
        self.readings = RawReadings(OBS_BOUND)
        self._reward_w = np.asarray(cfg["reward_weights"], dtype=float)
        n = self.window.n
        self.observation_space = spaces.Dict(estimation_spaces(n))
        self.action_space = spaces.Box(-_ACTION_BOUND, _ACTION_BOUND, dtype=np.float32)
        self._needs_reset = True

    def _sense(self) -> None:
        reading, forces, contact = self.recording.inputs(self._k)
        self._inputs = (reading, forces, contact)
        self.readings.update(reading)
        self.kf.step(reading, forces, contact)
        self.window.push(self.rows.row(self.kf.state, reading, forces, contact))

    def _truth(self) -> np.ndarray:
        x = self.recording["true_state"][self._k]
        return x.copy() if self.has_truth else np.zeros(12)

    def _observation(self) -> dict[str, np.ndarray]:
        b = OBS_BOUND
        obs = {
            "kf_state": np.clip(self.kf.state, -b, b).astype(np.float32),
            "kf_cov": np.clip(np.diag(self.kf.cov), 0.0, b).astype(np.float32),
            "sensor_window": self.window.array(),
        }
        return obs | self.readings.observation()

    def _info(self, terms: dict[str, float] | None = None) -> dict[str, Any]:
        rec = self.recording
        info = {
            "true_state": self._truth(),
            "has_truth": np.bool_(self.has_truth),
            "kf_state": self.kf.state.copy(),
            "command": np.nan_to_num(rec["command"][self._k]),
            "time": np.float64(rec["time"][self._k]),
            "tick": np.int64(self._k),
            "rejected_measurements": np.int64(getattr(self.kf, "rejected_total", 0)),
            "fell": np.bool_(False),
        }
        for name in REWARD_TERMS:
            info[name] = np.float64(0.0 if terms is None else terms[name])
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._k = 0
        self.window.reset()
        self.readings.reset()
        self.rows.reset()
        self.kf.reset(self.recording["true_state"][0] if self.has_truth else None)
        self._sense()
        self._needs_reset = False
        return self._observation(), self._info()

    def step(self, action: Any):
        if self._needs_reset:
            raise gym.error.ResetNeeded("step: expected reset() first (or the log has ended)")
        a = np.asarray(action, dtype=float)
        if a.shape != (12,):
            raise ValueError(f"action: expected a state estimate of shape (12,), got {a.shape}")
        terms_arr = np.zeros(4)
        if self.has_truth:
            _reward_kernel(a, self.recording["true_state"][self._k], self._reward_w, terms_arr)
        terms = dict(zip(REWARD_TERMS, terms_arr.tolist(), strict=True))
        self._k += 1
        self._sense()
        truncated = self._k >= len(self.recording) - 1
        self._needs_reset = truncated
        return self._observation(), float(sum(terms.values())), False, truncated, self._info(terms)
