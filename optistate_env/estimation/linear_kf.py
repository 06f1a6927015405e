"""Baseline: the IMU-driven linear Kalman filter of MIT Cheetah-class robots.

After Bledt et al. 2018 ("MIT Cheetah 3") and the open-source Cheetah-Software
``LinearKFPositionVelocityEstimator``. Orientation and angular velocity come straight from the
IMU (the AHRS attitude and the gyro); a linear KF estimates the trunk position and velocity
together with the four foot positions, all in the world frame::

    s = [r_w (3), v_w (3), p_foot_w (4 × 3)]                                  (18,)

    predict  r ← r + v ΔT,   v ← v + (w_R_b a_b + g) ΔT,   feet constant     g = (0, 0, −9.81)
             P ← F P Fᵀ + Q,   Q's foot block × ``swing_q_scale`` for legs out of contact
    measure  z = [p_rel (4 × 3), v_leg (4 × 3), foot_z (4)]                   (28,)
             p_rel,i = w_R_b p_b,i                 ≈ p_foot,i − r
             v_leg,i = −w_R_b (ṗ_b,i + ω_b × p_b,i) ≈ v          (a stance foot is still)
             foot_z,i = ground_height + ρ_i          ≈ (p_foot,i)_z  (optional, see below)
    update   Joseph form, R's rows of legs out of contact × ``swing_r_scale``

``a_b`` is the accelerometer's specific force (≈ +9.81 up at rest), ``ω_b`` the gyro, both body
frame; ``w_R_b`` is the AHRS orientation (its ZYX Euler angles); ``p_b``, ``ṗ_b`` come from the
robot model on the encoder readings; ``ρ_i`` is foot ``i``'s radius (``p`` is the foot centre).

Contact trust. The contact ``c`` (4,) is the gait's reference contact. Each leg's trust ``τ`` in
[0, 1] is ``c`` ramped up linearly over ``touchdown_ramp`` seconds after each reference
touchdown, and its noise is scaled by ``1 + (1 − τ) (scale − 1)``: a swing foot drifts freely
and re-anchors once the ramp ends (Cheetah-Software scales by its "high suspect number" and ramps
the trust over the first and last 20 % of the stance phase). The default ramp, 0.1 s of the
trot's 0.18 s stance, is long because in this simulator the foot lands moving at about 1 m/s,
sinks about 1 cm into the soft contact and rebounds for some 60 ms: not the still foot the
model assumes. On 4 s flat-trot logs (seeds 0–2, default noise) the velocity RMSE (norm) was
0.06 m/s without a ramp, 0.045 with 0.04 s and 0.026 with 0.1 s; the height RMSE 0.07, 0.10
and 0.013 m. A gait whose stance is shorter than the ramp gets almost no leg updates: shorten it
for such gaits.

Output in the paper's 12-state layout (DESIGN §3): θ = the IMU's Euler angles with the yaw
unwrapped continuously, r and v from the filter, ω_w = w_R_b ω_gyro. :attr:`cov` maps ``P``'s
(r, v) block onto it; θ and ω get the fixed variances ``theta_var`` and ``omega_var`` of the
config (they are not filtered).

Choices and limits:

- The foot-height rows (Cheetah's ``z_foot = 0``) assume flat ground at ``ground_height``; they
  are off by default (``foot_height_measurement=False``) because the terrains include an incline
  and rough ground, where they would bias the height. Without them ``r_z`` is, like ``r_x``,
  ``r_y``, only relative to where the feet touched down and drifts slowly.
- The accelerometer is taken to sit at the trunk origin (the built-in robot's IMU site does);
  the lever-arm terms of an offset IMU are not compensated.
- The MPC forces are accepted for interface parity with the other estimators but not used.

Screening (counted in :attr:`rejections`): an orientation, gyro or accelerometer reading that is
non-finite or outside :class:`~optistate_env.estimation.base.ScreeningConfig`'s range is not
used: the last valid orientation / gyro rate is held, and a rejected accelerometer reading makes
the prediction assume zero world acceleration for that tick. Rejected encoder readings skip the
kinematic update; a leg whose measurement is non-finite or absurd is left out of the update.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from optistate_env.conventions import LEG_NAMES, SensorReading
from optistate_env.estimation.base import (
    Estimator,
    ScreeningConfig,
    check_inputs,
    check_state,
    unwrap_to,
)
from optistate_env.estimation.noise import NoiseModel, default_noise_path, load_noise
from optistate_env.rotations import matrix_from_euler

if TYPE_CHECKING:  # either loader's robot: the estimators read the same fields of both
    from optistate_env.robots import Robot, RobotModel

__all__ = [
    "LINEAR_KF_MEAS_NAMES",
    "LINEAR_KF_STATE_NAMES",
    "LinearKF",
    "LinearKFConfig",
    "default_linear_kf_noise",
]

_LEGS = LEG_NAMES
_XYZ = ("x", "y", "z")
LINEAR_KF_STATE_NAMES = (
    *(f"r_{a}" for a in _XYZ),
    *(f"v_{a}" for a in _XYZ),
    *(f"p_{leg}_{a}" for leg in _LEGS for a in _XYZ),
)
LINEAR_KF_MEAS_NAMES = (
    *(f"p_rel_{leg}_{a}" for leg in _LEGS for a in _XYZ),
    *(f"v_leg_{leg}_{a}" for leg in _LEGS for a in _XYZ),
    *(f"foot_z_{leg}" for leg in _LEGS),
)

_NX, _NZ = 18, 28
_GRAVITY = np.array([0.0, 0.0, -9.81])
# Measurement rows of each leg: p_rel (3), v_leg (3), foot_z (1).
_LEG_ROWS = [np.r_[3 * i : 3 * i + 3, 12 + 3 * i : 15 + 3 * i, 24 + i] for i in range(4)]
# The leg of each state (index 4: none) and of each measurement row.
_STATE_LEG = np.r_[np.full(6, 4), np.repeat(np.arange(4), 3)]
_MEAS_LEG = np.r_[np.repeat(np.arange(4), 3), np.repeat(np.arange(4), 3), np.arange(4)]


def _measurement_matrix() -> np.ndarray:
    H = np.zeros((_NZ, _NX))
    for i in range(4):
        H[3 * i : 3 * i + 3, 0:3] = -np.eye(3)  # p_rel = p_foot − r
        H[3 * i : 3 * i + 3, 6 + 3 * i : 9 + 3 * i] = np.eye(3)
        H[12 + 3 * i : 15 + 3 * i, 3:6] = np.eye(3)  # v_leg = v
        H[24 + i, 8 + 3 * i] = 1.0  # foot_z = p_foot_z
    return H


def default_linear_kf_noise(dt: float = 0.005) -> NoiseModel:
    """Hand-set Q (per tick of ``dt``) and R of :class:`LinearKF`, as shipped in
    ``optistate_env/data/noise_linear_kf.json``.

    The figures, as standard deviations:

    - velocity process noise ``σ_a ΔT`` with ``σ_a`` = 1 m/s²: the accelerometer's white noise
      (0.04 m/s²), bias (0.02 m/s²) and AHRS tilt error (0.002 rad × g ≈ 0.02 m/s²) of
      :class:`~optistate_env.sim.sensors.IMUConfig` are small next to sampling one 1 kHz reading
      per 5 ms tick through the trot's foot impacts, which dominates;
    - position 0.1 mm per tick; stance foot 1 mm per tick (the foot sphere rolls: its centre
      moves a few mm over a stance);
    - relative foot position 2 mm (encoder noise 5e-4 rad × 0.2 m links is ≈ 0.2 mm; the rest
      is model error); foot height 5 mm;
    - leg velocity 0.3 m/s: far above the encoder rate noise (0.02 rad/s ≈ 6 mm/s at the foot),
      because its errors are not white (rolling feet, the soft contact's rebound after
      touchdown, slip). Cheetah-Software's defaults are of the same size (variance 0.1, and
      ``σ_a`` ≈ 1.4 m/s² at our tick); on flat-trot logs (seeds 0–2) the velocity error
      fell as this grew from 0.03 to 0.3 m/s.
    """
    q = np.concatenate([np.full(3, 1e-4**2), np.full(3, (1.0 * dt) ** 2), np.full(12, 1e-3**2)])
    r = np.concatenate([np.full(12, 2e-3**2), np.full(12, 0.3**2), np.full(4, 5e-3**2)])
    meta = {
        "source": "hand-set (default_linear_kf_noise): IMU and encoder noise figures; the "
        "leg-velocity sigma chosen on 4 s flat-trot logs, seeds 0-2",
        "dt": dt,
        "note": "Q per estimator tick; variances in SI units",
    }
    return NoiseModel(
        "linear_kf", LINEAR_KF_STATE_NAMES, LINEAR_KF_MEAS_NAMES, np.diag(q), np.diag(r), meta
    )


@dataclass(frozen=True)
class LinearKFConfig:
    """Settings of :class:`LinearKF`. ``noise``: a noise file path, or None for the shipped one."""

    dt: float = 0.005  # s, one estimator tick
    noise: str | None = None
    foot_height_measurement: bool = False  # Cheetah's z_foot rows; flat ground only
    ground_height: float = 0.0  # m, world height of the ground for the foot-height rows
    swing_q_scale: float = 1e3  # foot process noise factor out of contact
    swing_r_scale: float = 1e3  # leg measurement noise factor out of contact
    touchdown_ramp: float = 0.1  # s, trust rises linearly over this after a touchdown; 0: off
    p0_position: float = 1e-6  # m², initial variance of r
    p0_velocity: float = 1e-2  # (m/s)², of v
    p0_foot: float = 1e-4  # m², of the feet
    theta_var: tuple[float, float, float] = (4e-6, 4e-6, 1e-4)  # rad², AHRS roll, pitch, yaw
    omega_var: float = 2e-5  # (rad/s)², gyro white noise and bias
    screening: ScreeningConfig = field(default_factory=ScreeningConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, (int, float)) and 1e-4 <= self.dt <= 0.1):
            raise ValueError(
                f"LinearKFConfig.dt: expected a number in [1e-4, 0.1] s, got {self.dt!r}"
            )
        for name in ("swing_q_scale", "swing_r_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 1.0):
                raise ValueError(f"LinearKFConfig.{name}: expected a finite number >= 1, got {v!r}")
        if not (isinstance(self.touchdown_ramp, (int, float)) and 0 <= self.touchdown_ramp <= 1):
            raise ValueError(
                f"LinearKFConfig.touchdown_ramp: expected a number in [0, 1] s, got "
                f"{self.touchdown_ramp!r}"
            )
        for name in ("p0_position", "p0_velocity", "p0_foot", "omega_var"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"LinearKFConfig.{name}: expected a positive number, got {v!r}")
        tv = np.asarray(self.theta_var, dtype=float)
        if tv.shape != (3,) or not np.all(np.isfinite(tv)) or np.any(tv <= 0):
            raise ValueError("LinearKFConfig.theta_var: expected 3 positive numbers")
        if not np.isfinite(self.ground_height):
            raise ValueError("LinearKFConfig.ground_height: expected a finite number")


class LinearKF(Estimator):
    """The Cheetah-style linear KF (IMU-driven prediction, leg-kinematics update) for one robot.

    Args:
        robot: the robot model (foot kinematics and foot radii come from its MJCF).
        config: filter settings; ``config.noise`` picks the Q/R file.
        noise: a :class:`NoiseModel` for filter ``"linear_kf"`` to use instead of a file.

    After :meth:`step`: ``state`` (12,), ``cov`` (12, 12), ``s`` (18,) and ``P`` (18, 18) (the
    internal state and covariance), ``last_z`` (28,) and ``last_mask`` (28,) (rows used),
    ``rejections`` (per reason).
    """

    name = "linear_kf"
    rejection_reasons = ("orientation", "gyro", "accel", "joints", "odometry", "numerical")

    def __init__(
        self,
        robot: Robot | RobotModel,
        config: LinearKFConfig | None = None,
        noise: NoiseModel | None = None,
    ) -> None:
        super().__init__()
        self.robot = robot
        self.kin = robot.kinematics
        self.config = c = config or LinearKFConfig()
        if noise is None:
            path = Path(c.noise) if c.noise else default_noise_path(self.name)
            noise = load_noise(path, self.name, LINEAR_KF_STATE_NAMES, LINEAR_KF_MEAS_NAMES)
        elif not isinstance(noise, NoiseModel):
            raise ValueError(f"noise: expected a NoiseModel, got {type(noise).__name__}")
        else:
            noise.check_layout(self.name, LINEAR_KF_STATE_NAMES, LINEAR_KF_MEAS_NAMES)
        self.noise = noise
        self.Q = np.array(noise.Q)
        self.R = np.array(noise.R)
        self.H = _measurement_matrix()
        self._foot_radius = np.array([leg.foot_radius for leg in robot.legs], dtype=float)
        self._foot_z = c.ground_height + self._foot_radius
        self._p_stand = self.kin.foot_positions(robot.stand_pose)
        self._base_mask = np.ones(_NZ, dtype=bool)
        self._base_mask[24:] = c.foot_height_measurement
        self._n_base = int(self._base_mask.sum())  # the unmasked rows form a prefix
        self._H_base = np.ascontiguousarray(self.H[: self._n_base])
        self._eye = np.eye(_NX)
        self._cov_fixed = np.zeros((12, 12))
        self._cov_fixed[0:3, 0:3] = np.diag(np.asarray(c.theta_var, dtype=float))
        self._cov_fixed[6:9, 6:9] = c.omega_var * np.eye(3)
        self.reset()

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, x0: np.ndarray | None = None) -> None:
        """Forget the past. With ``x0`` (12,) the filter starts with its r and v (e.g. aligned
        with the motion-capture frame); without it, at rest above the origin at the height the
        stance feet give. The feet are placed from the first reading."""
        c = self.config
        self.rejections = dict.fromkeys(self.rejection_reasons, 0)
        self._x0 = None if x0 is None else check_state(x0)
        self._initialised = False
        self.s = np.zeros(_NX)
        if self._x0 is not None:
            self.s[0:3] = self._x0[3:6]
            self.s[3:6] = self._x0[9:12]
        self.P = np.diag(np.r_[np.full(3, c.p0_position), np.full(3, c.p0_velocity),
                               np.full(12, c.p0_foot)])  # fmt: skip
        self._theta = np.zeros(3) if self._x0 is None else self._x0[0:3].copy()
        self._w_R_b = matrix_from_euler(self._theta)
        self._gyro_b = np.zeros(3) if self._x0 is None else self._w_R_b.T @ self._x0[6:9]
        self.state = np.zeros(12) if self._x0 is None else self._x0.copy()
        self._set_output_cov()
        self.last_z = np.zeros(_NZ)
        self.last_mask = np.zeros(_NZ, dtype=bool)
        self._in_contact = np.zeros(4)
        self._since_touchdown = np.full(4, np.inf)  # s; a leg in contact at the start is settled

    # -- one tick -------------------------------------------------------------------------
    def step(self, reading: SensorReading, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Predict with the accelerometer, update with the leg kinematics of ``reading``;
        ``contact`` (4,) is the gait's reference contact now (``forces_w`` (12,) is checked for
        its shape only). Returns x̂ (12,)."""
        _, c = check_inputs(reading, forces_w, contact)
        trust = self._trust(c)
        scr, imu = self.config.screening, reading.imu

        euler = np.asarray(imu.euler, dtype=float)
        # One reduction checks range and finiteness: NaN and ±inf fail the comparison.
        if np.abs(euler[:2]).max() <= scr.tilt_limit and np.abs(euler[2]) < np.inf:
            self._theta = np.array([euler[0], euler[1], unwrap_to(self._theta[2], euler[2])])
            self._w_R_b = matrix_from_euler(euler)
        else:
            self._reject("orientation")  # hold the last valid orientation
        w_R_b = self._w_R_b
        gyro = np.asarray(imu.gyro_b, dtype=float)
        if np.abs(gyro).max() <= scr.gyro_limit:
            self._gyro_b = gyro.copy()
        else:
            self._reject("gyro")  # hold the last valid rate
        accel = np.asarray(imu.accel_b, dtype=float)
        if np.abs(accel).max() <= scr.accel_limit:
            a_w = w_R_b @ accel + _GRAVITY
        else:
            self._reject("accel")
            a_w = np.zeros(3)  # no valid reading: assume zero world acceleration this tick

        kin = self._kinematics(reading)
        if not self._initialised:
            self._initialise(kin)
        else:
            saved = (self.s.copy(), self.P.copy())
            leg_q = 1.0 + (1.0 - trust) * (self.config.swing_q_scale - 1.0)
            self._predict(a_w, np.sqrt(np.append(leg_q, 1.0))[_STATE_LEG])
            if kin is not None:
                leg_r = 1.0 + (1.0 - trust) * (self.config.swing_r_scale - 1.0)
                self._update(*kin, np.sqrt(leg_r)[_MEAS_LEG])
            if not (np.isfinite(self.s).all() and np.isfinite(self.P).all()):
                self.s, self.P = saved
                self._reject("numerical")
        x = self.state
        x[0:3] = self._theta
        x[3:6] = self.s[0:3]
        x[6:9] = w_R_b @ self._gyro_b
        x[9:12] = self.s[3:6]
        self._set_output_cov()
        return x.copy()

    def _trust(self, contact: np.ndarray) -> np.ndarray:
        """(4,) trust in each leg's contact: the reference contact clipped to [0, 1] (non-finite
        reads as swing), ramped up linearly over ``touchdown_ramp`` after each reference
        touchdown (the foot lands after the plan says, and sinks into and rebounds from the
        ground: a still-foot measurement it is not)."""
        c = np.fmin(np.fmax(contact, 0.0), 1.0)  # fmax/fmin map NaN to the bound: NaN -> 0
        if self._initialised:
            self._since_touchdown[(c > 0.5) & (self._in_contact <= 0.5)] = 0.0
        self._in_contact = c
        ramp = self.config.touchdown_ramp
        if ramp > 0:
            c = c * np.minimum(self._since_touchdown * (1.0 / ramp), 1.0)
        self._since_touchdown += self.config.dt
        return c

    def _kinematics(self, reading: SensorReading) -> tuple[np.ndarray, np.ndarray] | None:
        """Relative foot positions and leg velocities (4, 3) each, world frame, or None when
        the encoder readings are rejected."""
        scr = self.config.screening
        q, dq = np.asarray(reading.q, dtype=float), np.asarray(reading.dq, dtype=float)
        if not (np.abs(q).max() <= scr.joint_limit and np.abs(dq).max() <= scr.joint_rate_limit):
            self._reject("joints")
            return None
        p_b, pdot_b, _ = self.kin.foot_state(q, dq)
        w_R_b = self._w_R_b
        wx, wy, wz = self._gyro_b
        # ω × p for the four feet at once: p @ [ω]ₓᵀ.
        skew_t = np.array([[0.0, wz, -wy], [-wz, 0.0, wx], [wy, -wx, 0.0]])
        p_rel_w = p_b @ w_R_b.T
        v_leg_w = -(pdot_b + p_b @ skew_t) @ w_R_b.T
        return p_rel_w, v_leg_w

    def _initialise(self, kin: tuple[np.ndarray, np.ndarray] | None) -> None:
        p_rel_w = kin[0] if kin is not None else self._p_stand @ self._w_R_b.T
        if self._x0 is None:
            stance = self._in_contact > 0.5
            if not stance.any():
                stance = np.ones(4, dtype=bool)
            self.s[2] = float(np.mean(self._foot_radius[stance] - p_rel_w[stance, 2]))
        self.s[6:] = (self.s[0:3] + p_rel_w).ravel()
        self._initialised = True

    def _predict(self, a_w: np.ndarray, q_scale: np.ndarray) -> None:
        """``q_scale`` (18,): square roots of the per-state process-noise factors."""
        s, P, dt = self.s, self.P, self.config.dt
        s[0:3] += dt * s[3:6]
        s[3:6] += dt * a_w
        # P ← F P Fᵀ with F = I + ΔT E (E: ṙ = v), then + Q (swing feet inflated).
        P[0:3, :] += dt * P[3:6, :]
        P[:, 0:3] += dt * P[:, 3:6]
        P += self.Q * np.outer(q_scale, q_scale)

    def _update(self, p_rel_w: np.ndarray, v_leg_w: np.ndarray, r_scale: np.ndarray) -> None:
        """``r_scale`` (28,): square roots of the per-row measurement-noise factors."""
        scr = self.config.screening
        z = np.empty(_NZ)
        z[0:12] = p_rel_w.ravel()
        z[12:24] = v_leg_w.ravel()
        z[24:28] = self._foot_z
        mask = self._base_mask
        # A leg's rows are left out when absurd; NaN fails the comparisons too.
        ok = (np.abs(v_leg_w).max(axis=1) <= scr.velocity_limit) & (
            np.abs(p_rel_w).max(axis=1) <= scr.height_limit
        )
        if not ok.all():
            mask = mask.copy()
            for i in np.flatnonzero(~ok):
                mask[_LEG_ROWS[i]] = False
                self._reject("odometry")
        self.last_z, self.last_mask = z, mask
        if mask is self._base_mask:
            n = self._n_base
            H, z, rs = self._H_base, z[:n], r_scale[:n]
            R = self.R[:n, :n] * np.outer(rs, rs)
        else:
            idx = np.flatnonzero(mask)
            if idx.size == 0:
                return
            H, z, rs = self.H[idx], z[idx], r_scale[idx]
            R = self.R[np.ix_(idx, idx)] * np.outer(rs, rs)
        P = self.P
        HP = H @ P
        S = HP @ H.T
        S += R
        try:
            K = np.linalg.solve(S, HP).T  # P Hᵀ S⁻¹ (S and P symmetric)
        except np.linalg.LinAlgError:
            self._reject("numerical")
            return
        self.s += K @ (z - H @ self.s)
        A = self._eye - K @ H
        P = A @ P @ A.T  # Joseph form: (I − K H) P (I − K H)ᵀ + K R Kᵀ
        P += K @ R @ K.T
        self.P = 0.5 * (P + P.T)

    def _set_output_cov(self) -> None:
        """``cov`` (12, 12): P's (r, v) block in the 12-state layout, fixed θ and ω variances."""
        cov, P = self._cov_fixed.copy(), self.P
        cov[3:6, 3:6] = P[0:3, 0:3]
        cov[3:6, 9:12] = P[0:3, 3:6]
        cov[9:12, 3:6] = P[3:6, 0:3]
        cov[9:12, 9:12] = P[3:6, 3:6]
        self.cov = cov
