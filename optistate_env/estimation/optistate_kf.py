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
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from optistate_env.conventions import STATE_NAMES, SensorReading
from optistate_env.estimation import kf_core
from optistate_env.estimation.base import (
    Estimator,
    ScreeningConfig,
    check_inputs,
    check_state,
)
from optistate_env.estimation.noise import NoiseModel, default_noise_path, load_noise
from optistate_env.estimation.odometry import (
    HEIGHT_FRAMES,
    LegOdometry,
    OdometryReading,
    odometry_kernel,
)
from optistate_env.numerics import all_finite
from optistate_env.robots.scale import length_ratio
from optistate_env.rotations import euler_matrix_kernel, wrap_angle_kernel

if TYPE_CHECKING:  # either loader's robot: the estimators read the same fields of both
    from optistate_env.robots import Robot, RobotModel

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


def _noise_scales(lam: float) -> tuple[np.ndarray, np.ndarray]:
    """The standard-deviation scales of the state (θ, r, ω, v) and of the measurements
    (AHRS orientation, odometry height, gyro, odometry velocity) for a robot λ times the
    built-in one's size, at equal Froude number: an angle 1, a length λ, a rate 1/√λ, a
    velocity √λ; the AHRS and the gyro are sensors, their noise does not scale."""
    r = np.sqrt(lam)
    state = np.repeat([1.0, lam, 1.0 / r, r], 3)
    meas = np.array([1.0, 1.0, 1.0, lam, 1.0, 1.0, 1.0, r, r, r])
    return state, meas


_ROWS["velocity"] = slice(7, 10)


# Bits of the screening verdict of :func:`_measure_kernel`.
_BAD_ORIENTATION, _BAD_GYRO, _BAD_JOINTS, _BAD_ODOMETRY, _NO_STANCE = 1, 2, 4, 8, 16
_VERDICTS = (
    (_BAD_ORIENTATION, "orientation"),
    (_BAD_GYRO, "gyro"),
    (_BAD_JOINTS, "joints"),
    (_BAD_ODOMETRY, "odometry"),
)


@nb.njit(cache=True)
def _measure_kernel(
    euler, gyro, q, dq, p_b, pdot_b, contact, x, lim, world_height, z, mask, R_imu, v_w
):  # pragma: no cover - compiled
    """The measurement ``z`` (10,) and its row mask from one reading, screened: the AHRS
    angles (yaw unwrapped to the estimate's), the gyro rotated to the world frame, and leg
    odometry. Writes ``z``, ``mask``, ``R_imu`` (the rotation used) and ``v_w``; returns
    ``(verdict bits, r_z, n_c)``. ``lim``: tilt, gyro, joint, joint-rate, velocity and height
    limits (:class:`~optistate_env.estimation.base.ScreeningConfig`)."""
    verdict = 0
    z[:] = 0.0
    mask[:] = False
    ok = np.isfinite(euler).all() and abs(euler[0]) <= lim[0] and abs(euler[1]) <= lim[0]
    if ok:
        z[0], z[1] = euler[0], euler[1]
        d = euler[2] - x[2]
        z[2] = x[2] + wrap_angle_kernel(d)
        mask[0:3] = True
        euler_matrix_kernel(euler[0], euler[1], euler[2], R_imu)
    else:
        verdict |= _BAD_ORIENTATION
        euler_matrix_kernel(x[0], x[1], x[2], R_imu)
    g = np.empty(3)
    if np.isfinite(gyro).all() and np.abs(gyro).max() <= lim[1]:
        g[:] = gyro
        for r in range(3):
            z[4 + r] = R_imu[r, 0] * g[0] + R_imu[r, 1] * g[1] + R_imu[r, 2] * g[2]
        mask[4:7] = True
    else:
        verdict |= _BAD_GYRO
        for r in range(3):  # the estimate's rate, in the body frame
            g[r] = R_imu[0, r] * x[6] + R_imu[1, r] * x[7] + R_imu[2, r] * x[8]
    joints_ok = (
        np.isfinite(q).all()
        and np.isfinite(dq).all()
        and np.abs(q).max() <= lim[2]
        and np.abs(dq).max() <= lim[3]
    )
    r_z, n_c = np.nan, 0
    if not joints_ok:
        verdict |= _BAD_JOINTS
        v_w[:] = np.nan
        return verdict, r_z, n_c
    r_z, n_c = odometry_kernel(p_b, pdot_b, g, R_imu, contact, world_height, v_w)
    if n_c == 0:
        verdict |= _NO_STANCE
    elif np.isfinite(v_w).all() and np.abs(v_w).max() <= lim[4] and 0.0 < r_z <= lim[5]:
        z[3] = r_z
        z[7:10] = v_w
        mask[3] = True
        mask[7:10] = True
    else:
        verdict |= _BAD_ODOMETRY
    return verdict, r_z, n_c


@dataclass(frozen=True)
class KFConfig:
    """Filter settings. ``noise``: a noise file path (``optistate fit-noise robot=...`` writes
    one for a robot), or None for the shipped defaults, fitted on the built-in robot and scaled
    to another robot's size at equal Froude number (:meth:`NoiseModel.scaled`)."""

    dt: float = 0.005  # s, one estimator tick
    height_frame: str = "body"  # leg-odometry height: "body" (paper) or "world"
    noise: str | None = None
    p0_diag: tuple[float, ...] = (1e-4,) * 3 + (1e-6,) * 3 + (1e-2,) * 3 + (1e-2,) * 3
    innovation_gate: float | None = None  # squared Mahalanobis distance per block, or off
    # per-leg slip gate: a stance leg whose own odometry velocity (x, y) lies further than this
    # squared Mahalanobis distance from the prediction is left out of the velocity measurement
    # (all legs are kept when none passes); None: off, every stance leg counts (the paper's)
    slip_gate: float | None = 9.0
    screening: ScreeningConfig = field(default_factory=ScreeningConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, (int, float)) and 1e-4 <= self.dt <= 0.1):
            raise ValueError(f"KFConfig.dt: expected a number in [1e-4, 0.1] s, got {self.dt!r}")
        if self.height_frame not in HEIGHT_FRAMES:
            raise ValueError(f"KFConfig.height_frame: expected one of {HEIGHT_FRAMES}")
        p0 = np.asarray(self.p0_diag, dtype=float)
        if p0.shape != (12,) or not np.isfinite(p0).all() or np.any(p0 <= 0):
            raise ValueError("KFConfig.p0_diag: expected 12 positive numbers")
        for name in ("innovation_gate", "slip_gate"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v > 0):
                raise ValueError(f"KFConfig.{name}: expected a positive number or None, got {v!r}")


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
        self,
        robot: Robot | RobotModel,
        config: KFConfig | None = None,
        noise: NoiseModel | None = None,
    ) -> None:
        super().__init__()
        self.robot = robot
        self.config = c = config or KFConfig()
        if noise is None:
            path = Path(c.noise) if c.noise else default_noise_path(self.name)
            noise = load_noise(path, self.name, STATE_NAMES, MEAS_NAMES)
            lam = length_ratio(robot)
            if not c.noise and lam != 1.0:  # the shipped defaults were fitted on the built-in
                noise = noise.scaled(lam, *_noise_scales(lam))
        else:
            noise.check_layout(self.name, STATE_NAMES, MEAS_NAMES)
        self.noise = noise
        self.Q = np.ascontiguousarray(noise.Q)
        self.R = np.ascontiguousarray(noise.R)
        self.odometry = LegOdometry(robot, c.height_frame)
        scr = c.screening
        self._limits = np.array(
            [
                scr.tilt_limit, scr.gyro_limit, scr.joint_limit, scr.joint_rate_limit,
                scr.velocity_limit, scr.height_limit,
            ]
        )  # fmt: skip
        self._world_height = c.height_frame == "world"
        self._zeros_43 = np.zeros((4, 3))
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
        self.slip_rejections = 0  # stance legs left out of the odometry by the slip gate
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
        if all_finite(f) and np.all((f * f).reshape(4, 3).sum(axis=1) <= scr.force_limit**2):
            self._f_prev = f.copy()
        else:
            self._reject("forces")  # keep the last valid forces
        z, mask, odo = self._measure(reading, c)
        if not self._initialised:
            self._initialise(z, mask)
        else:
            saved = (self.state.copy(), self.cov.copy())
            self._predict()
            if self.config.slip_gate is not None and mask[7]:
                self._gate_slipping_legs(odo, c, z)
            self._update(z, mask)
            if not (all_finite(self.state) and all_finite(self.cov)):
                self.state, self.cov = saved
                self._reject("numerical")
        if odo is not None:
            self._p_prev = odo.p_b
        return self.state.copy()

    def _gate_slipping_legs(self, odo: OdometryReading, contact: np.ndarray, z: np.ndarray) -> None:
        """Replace the odometry velocity ``z[7:10]`` by the mean over the stance legs whose own
        velocity (x, y) is within ``slip_gate`` (squared Mahalanobis distance, covariance
        ``P_v + R_v``) of the predicted one; a slipping foot's velocity is the trunk's minus
        the foot's. Keeps ``z`` when every leg or none passes."""
        legs = np.flatnonzero(contact > 0.5)
        v = np.empty((len(legs), 3))
        one, v_i = np.zeros(4), np.empty(3)
        for k, i in enumerate(legs):  # each leg's odometry alone, by the same kernel
            one[:] = 0.0
            one[i] = 1.0
            odometry_kernel(odo.p_b, odo.pdot_b, self._odo_gyro_b, self._odo_R, one, False, v_i)
            v[k] = v_i
        S = self.cov[9:11, 9:11] + self.R[7:9, 7:9]
        d = v[:, :2] - self.state[9:11]
        keep = np.einsum("ij,ij->i", d @ np.linalg.inv(S), d) <= self.config.slip_gate
        if keep.all() or not keep.any():
            return
        self.slip_rejections += int((~keep).sum())
        z[7:10] = v[keep].mean(axis=0)

    def _measure(
        self, reading: SensorReading, contact: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, OdometryReading | None]:
        imu = reading.imu
        q, dq = np.asarray(reading.q, dtype=float), np.asarray(reading.dq, dtype=float)
        if all_finite(q) and all_finite(dq):
            p_b, pdot_b, _ = self.odometry.kin.foot_state(q, dq)
        else:
            p_b = pdot_b = self._zeros_43
        z, mask = np.empty(10), np.empty(10, dtype=bool)
        R_imu, v_w = np.empty((3, 3)), np.empty(3)
        verdict, r_z, n_c = _measure_kernel(
            np.asarray(imu.euler, dtype=float), np.asarray(imu.gyro_b, dtype=float), q, dq,
            p_b, pdot_b, contact, self.state, self._limits, self._world_height, z, mask,
            R_imu, v_w,
        )  # fmt: skip
        # the rotation and body rate the odometry used (the gyro, or the estimate's rate)
        self._odo_R = R_imu
        self._odo_gyro_b = (
            np.asarray(imu.gyro_b, dtype=float) if mask[4] else R_imu.T @ self.state[6:9]
        )
        odo = None
        if verdict:
            for bit, reason in _VERDICTS:
                if verdict & bit:
                    self._reject(reason)
            if verdict & _NO_STANCE:
                self.odometry_skipped += 1
        if not verdict & _BAD_JOINTS:
            odo = OdometryReading(v_w, float(r_z), p_b, pdot_b, int(n_c))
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
        kf_core.predict_body(
            self.state, self.cov, self.inertia_b_inv, np.ascontiguousarray(self._p_prev),
            self.com_b, self._f_prev, self.mass, self.config.dt, self.Q,
        )  # fmt: skip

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
