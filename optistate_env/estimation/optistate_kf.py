"""The OptiState Kalman filter (paper §II-B–§II-D), on sensor readings, MPC forces and contact.

Per tick ``k`` (``ΔT`` = 5 ms by default)::

    predict  x̂ ← Dyn(x̂, f_{k−1})  with the feet p_{k−1}      (the forces applied over the tick)
             P ← F P Fᵀ + Q,  F = I₁₂ + A ΔT = expm(A ΔT)
    measure  z = [θ_imu, r_z odom, ω_imu, v_odom]               (10,), rows may be masked
    update   Joseph form, H selects all of x but r_x, r_y

Frames and choices (see ``docs/estimation.md``):

- ``A``'s block is ``w_R_bᵀ`` of the current estimate, as the paper writes it (Di Carlo's MPC uses
  only the yaw rotation; with small roll and pitch they agree).
- The lever arms ``l_i`` are CoM-to-foot vectors ``w_R_b (p_i − c_b)`` in world coordinates,
  and ``Î = w_R_b I_b w_R_bᵀ`` about the CoM (whole-robot inertia at the standing pose from the
  robot model): the cross product with world-frame forces needs world coordinates.
- The gyro reads ``ω`` in the body frame; the state's ``ω`` is world-frame, so the measurement is
  ``w_R_b,imu ω_gyro``. The IMU yaw is unwrapped to the estimate's before the innovation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optistate_env.estimation import kf_core
from optistate_env.estimation.base import (
    Estimator,
    ScreeningConfig,
    check_inputs,
    check_state,
    unwrap_to,
)
from optistate_env.estimation.noise import STATE_NAMES, NoiseModel, default_noise_path, load_noise
from optistate_env.estimation.odometry import HEIGHT_FRAMES, LegOdometry, OdometryReading
from optistate_env.robots.robot import Robot
from optistate_env.rotations import matrix_from_euler
from optistate_env.sim.world import SensorReading

__all__ = ["MEAS_NAMES", "KFConfig", "OptiStateKF"]

MEAS_NAMES = (
    "theta_x_imu",
    "theta_y_imu",
    "theta_z_imu",
    "r_z_odom",
    "omega_x_imu",
    "omega_y_imu",
    "omega_z_imu",
    "v_x_odom",
    "v_y_odom",
    "v_z_odom",
)
_ROWS = {"orientation": slice(0, 3), "height": slice(3, 4), "gyro": slice(4, 7)}
_ROWS["velocity"] = slice(7, 10)


@dataclass(frozen=True)
class KFConfig:
    """Filter settings. ``noise``: a noise file path, or None for the shipped defaults."""

    dt: float = 0.005  # s, one estimator tick
    height_frame: str = "body"  # leg-odometry height: "body" (paper) or "world"
    noise: str | None = None
    p0_diag: tuple[float, ...] = (1e-4,) * 3 + (1e-6,) * 3 + (1e-2,) * 3 + (1e-2,) * 3
    innovation_gate: float | None = None  # squared Mahalanobis distance per block, or off
    screening: ScreeningConfig = field(default_factory=ScreeningConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, (int, float)) and 1e-4 <= self.dt <= 0.1):
            raise ValueError(f"KFConfig.dt: expected a number in [1e-4, 0.1] s, got {self.dt!r}")
        if self.height_frame not in HEIGHT_FRAMES:
            raise ValueError(f"KFConfig.height_frame: expected one of {HEIGHT_FRAMES}")
        p0 = np.asarray(self.p0_diag, dtype=float)
        if p0.shape != (12,) or not np.isfinite(p0).all() or np.any(p0 <= 0):
            raise ValueError("KFConfig.p0_diag: expected 12 positive numbers")
        if self.innovation_gate is not None and not self.innovation_gate > 0:
            raise ValueError("KFConfig.innovation_gate: expected a positive number or None")


class OptiStateKF(Estimator):
    """The paper's Kalman filter for one robot.

    Args:
        robot: the robot model (kinematics, mass and inertia come from its MJCF).
        config: filter settings; ``config.noise`` picks the Q/R file.
        noise: a :class:`NoiseModel` to use instead of a file.

    After :meth:`step`: ``state`` (12,), ``cov`` (12, 12), ``last_odometry``, ``last_z`` (10,),
    ``last_mask`` (10,) (rows used), ``rejections`` (per reason). With ``track_innovations``
    set, ``last_nis`` holds each measured block's normalised innovation squared.
    """

    name = "optistate_kf"
    rejection_reasons = ("forces", "orientation", "gyro", "joints", "odometry", "gate", "numerical")

    def __init__(
        self, robot: Robot, config: KFConfig | None = None, noise: NoiseModel | None = None
    ) -> None:
        super().__init__()
        self.robot = robot
        self.config = c = config or KFConfig()
        if noise is None:
            path = Path(c.noise) if c.noise else default_noise_path(self.name)
            noise = load_noise(path, self.name, STATE_NAMES, MEAS_NAMES)
        else:
            noise.check_layout(self.name, STATE_NAMES, MEAS_NAMES)
        self.noise = noise
        self.Q = np.ascontiguousarray(noise.Q)
        self.R = np.ascontiguousarray(noise.R)
        self.odometry = LegOdometry(robot, c.height_frame)
        mass, com_b, inertia_b = robot.kinematics.centroidal(robot.stand_pose)
        self.mass, self.com_b = mass, com_b
        self.inertia_b_inv = np.linalg.inv(inertia_b)
        self._p_stand = robot.kinematics.foot_positions(robot.stand_pose)
        self.track_innovations = False
        self.reset()

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, x0: np.ndarray | None = None) -> None:
        """Forget the past. With ``x0`` (12,) the filter starts there (e.g. aligned with the
        motion-capture frame); without it, from the first reading at the origin."""
        self.rejections = dict.fromkeys(self.rejection_reasons, 0)
        self.odometry_skipped = 0  # ticks without any stance leg (not a rejection)
        self._x0 = None if x0 is None else check_state(x0)
        self._initialised = False
        self.state = np.zeros(12) if self._x0 is None else self._x0.copy()
        self.cov = np.diag(np.asarray(self.config.p0_diag, dtype=float))
        self._p_prev = self._p_stand.copy()
        self._f_prev = np.zeros(12)
        self.last_odometry: OdometryReading | None = None
        self.last_z = np.zeros(10)
        self.last_mask = np.zeros(10, dtype=bool)
        self.last_nis: dict[str, float] = {}

    # -- one tick -------------------------------------------------------------------------
    def step(self, reading: SensorReading, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Predict with ``forces_w`` (the forces applied since the last tick), update with
        ``reading``; ``contact`` (4,) is the gait's reference contact now. Returns x̂ (12,)."""
        f, c = check_inputs(reading, forces_w, contact)
        scr = self.config.screening
        if np.isfinite(f).all() and np.all(
            np.linalg.norm(f.reshape(4, 3), axis=1) <= scr.force_limit
        ):
            self._f_prev = f.copy()
        else:
            self._reject("forces")  # keep the last valid forces
        z, mask, odo = self._measure(reading, c)
        if not self._initialised:
            self._initialise(z, mask)
        else:
            saved = (self.state.copy(), self.cov.copy())
            self._predict()
            self._update(z, mask)
            if not (np.isfinite(self.state).all() and np.isfinite(self.cov).all()):
                self.state, self.cov = saved
                self._reject("numerical")
        if odo is not None:
            self._p_prev = odo.p_b
        return self.state.copy()

    def _measure(
        self, reading: SensorReading, contact: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, OdometryReading | None]:
        scr, imu = self.config.screening, reading.imu
        z = np.zeros(10)
        mask = np.zeros(10, dtype=bool)
        euler = np.asarray(imu.euler, dtype=float)
        if np.isfinite(euler).all() and (np.abs(euler[:2]) <= scr.tilt_limit).all():
            z[0:3] = euler
            z[2] = unwrap_to(self.state[2], euler[2])
            mask[0:3] = True
            R_imu = matrix_from_euler(euler)
        else:
            self._reject("orientation")
            R_imu = matrix_from_euler(self.state[:3])
        gyro = np.asarray(imu.gyro_b, dtype=float)
        if np.isfinite(gyro).all() and (np.abs(gyro) <= scr.gyro_limit).all():
            z[4:7] = R_imu @ gyro
            mask[4:7] = True
            gyro_b = gyro
        else:
            self._reject("gyro")
            gyro_b = R_imu.T @ self.state[6:9]
        q, dq = np.asarray(reading.q, dtype=float), np.asarray(reading.dq, dtype=float)
        odo = None
        if not (
            np.isfinite(q).all()
            and np.isfinite(dq).all()
            and (np.abs(q) <= scr.joint_limit).all()
            and (np.abs(dq) <= scr.joint_rate_limit).all()
        ):
            self._reject("joints")
        else:
            odo = self.odometry.measure(q, dq, gyro_b, R_imu, contact)
            if odo.n_contact == 0:
                self.odometry_skipped += 1
            elif (
                np.isfinite(odo.v_w).all()
                and (np.abs(odo.v_w) <= scr.velocity_limit).all()
                and 0.0 < odo.r_z <= scr.height_limit
            ):
                z[3] = odo.r_z
                z[7:10] = odo.v_w
                mask[3] = True
                mask[7:10] = True
            else:
                self._reject("odometry")
        self.last_odometry = odo
        self.last_z, self.last_mask = z, mask
        return z, mask, odo

    def _initialise(self, z: np.ndarray, mask: np.ndarray) -> None:
        if self._x0 is None:
            x = np.zeros(12)
            x[5] = -float(np.mean(self._p_stand[:, 2]))
            x[kf_core.MEAS_TO_STATE[mask]] = z[mask]
            self.state = x
        self._initialised = True

    def _predict(self) -> None:
        x = self.state
        w_R_b = matrix_from_euler(x[:3])
        Iinv_w = w_R_b @ self.inertia_b_inv @ w_R_b.T
        lever_w = (self._p_prev - self.com_b) @ w_R_b.T
        kf_core.predict(
            x, self.cov, w_R_b, Iinv_w, lever_w, self._f_prev, self.mass, self.config.dt, self.Q
        )

    def _update(self, z: np.ndarray, mask: np.ndarray) -> None:
        gate = self.config.innovation_gate
        if gate is not None or self.track_innovations:
            self.last_nis = {}
            for name, rows in _ROWS.items():
                if not mask[rows].all():
                    continue
                sx = kf_core.MEAS_TO_STATE[rows]
                S = self.cov[np.ix_(sx, sx)] + self.R[rows, rows]
                y = z[rows] - self.state[sx]
                nis = float(y @ np.linalg.solve(S, y))
                self.last_nis[name] = nis
                if gate is not None and nis > gate:
                    mask[rows] = False
                    self._reject("gate")
        if mask.any() and kf_core.update(self.state, self.cov, z, mask, self.R) < 0:
            self._reject("numerical")
