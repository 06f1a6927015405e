"""Proprioceptive sensors: an IMU (AHRS orientation, gyro, accelerometer) and joint encoders.

All noise comes from the :class:`numpy.random.Generator` the world passes in (the env's
``np_random``), so one seed gives bit-identical sensor streams. Each sensor samples at its own
rate (sample-and-hold: a read between two sample instants returns the last sample).

Noise model (per sample, SI units):

- gyro ``ω_b + b_g + n``, accelerometer ``a_b + b_a + n`` (specific force, body frame, includes
  gravity: ≈ +9.81 on z at rest); white noise ``n`` and biases ``b`` that follow a random walk
  (``σ_walk · sqrt(Δt)`` per sample).
- AHRS orientation (what an onboard attitude filter outputs): the true orientation rotated by a
  small tilt error (white, roll/pitch) and a yaw error that drifts slowly: a random walk plus a
  constant drift rate drawn per episode.
- encoders ``q + n_q`` quantised to the encoder resolution, ``q̇ + n_q̇``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba as nb
import numpy as np

from optistate_env.conventions import IMUReading
from optistate_env.rotations import (
    euler_matrix_kernel,
    matrix_euler_kernel,
    matrix_quat_kernel,
    quat_matrix_kernel,
)

__all__ = ["IMU", "EncoderConfig", "Encoders", "IMUConfig"]


def _check_fields(obj: object, bounds: dict[str, tuple[float, float]]) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        if f.name not in bounds:
            continue
        v = getattr(obj, f.name)
        lo, hi = bounds[f.name]
        if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
            raise ValueError(
                f"{type(obj).__name__}.{f.name}: expected a number in [{lo}, {hi}], got {v!r}"
            )


@dataclass(frozen=True)
class IMUConfig:
    """IMU noise and rate (defaults: a consumer MEMS IMU with an onboard AHRS)."""

    rate_hz: float = 1000.0
    gyro_noise: float = 0.004  # rad/s, white, per sample
    gyro_bias_walk: float = 2e-4  # rad/s/√s
    gyro_bias_init: float = 0.002  # rad/s, std of the initial bias
    accel_noise: float = 0.04  # m/s², white, per sample
    accel_bias_walk: float = 2e-3  # m/s²/√s
    accel_bias_init: float = 0.02  # m/s²
    tilt_noise: float = 0.002  # rad, white roll/pitch error of the AHRS
    yaw_walk: float = 1e-3  # rad/√s, yaw error random walk
    yaw_drift_rate: float = 2e-3  # rad/s, std of the per-episode constant yaw drift

    def __post_init__(self) -> None:
        _check_fields(
            self,
            {"rate_hz": (1.0, 1e5)}
            | {f.name: (0.0, 10.0) for f in fields(self) if f.name != "rate_hz"},
        )


@dataclass(frozen=True)
class EncoderConfig:
    """Joint encoder noise and rate."""

    rate_hz: float = 1000.0
    position_noise: float = 5e-4  # rad, white
    velocity_noise: float = 0.02  # rad/s, white
    resolution: float = 2 * math.pi / 2**14  # rad per count (14-bit); 0 disables quantisation

    def __post_init__(self) -> None:
        _check_fields(
            self,
            {
                "rate_hz": (1.0, 1e5),
                "position_noise": (0.0, 1.0),
                "velocity_noise": (0.0, 10.0),
                "resolution": (0.0, 0.1),
            },
        )


@nb.njit(cache=True)
def _imu_sample(n, sig, dt, yaw_error, yaw_rate, quat_true, gyro_true, accel_true, gyro_bias,
                accel_bias, quat, euler, gyro, accel):  # fmt: skip  # pragma: no cover
    """One IMU sample (the module's noise model) from the standard normals ``n`` (15,) and the
    noise levels ``sig`` (gyro/accel bias walk, yaw walk, tilt, gyro/accel white noise):
    updates the biases in place, writes the AHRS quaternion and Euler angles and the measured
    rates and specific force, and returns the new yaw error."""
    sq = np.sqrt(max(dt, 0.0))
    for k in range(3):
        gyro_bias[k] += sig[0] * sq * n[k]
        accel_bias[k] += sig[1] * sq * n[3 + k]
    yaw_error += yaw_rate * dt + sig[2] * sq * n[6]
    R_err, R_true = np.empty((3, 3)), np.empty((3, 3))
    euler_matrix_kernel(sig[3] * n[7], sig[3] * n[8], yaw_error, R_err)
    quat_matrix_kernel(quat_true, R_true)
    R = R_err @ R_true  # error applied in the world frame
    for k in range(3):
        gyro[k] = gyro_true[k] + gyro_bias[k] + sig[4] * n[9 + k]
        accel[k] = accel_true[k] + accel_bias[k] + sig[5] * n[12 + k]
    matrix_quat_kernel(R, quat)
    matrix_euler_kernel(R, euler)
    return yaw_error


class IMU:
    """Noisy IMU over true site quantities (orientation, angular velocity, specific force)."""

    def __init__(self, config: IMUConfig, rng: np.random.Generator) -> None:
        self.config = c = config
        self._sigmas = np.array(
            [c.gyro_bias_walk, c.accel_bias_walk, c.yaw_walk, c.tilt_noise, c.gyro_noise,
             c.accel_noise]
        )  # fmt: skip
        self.reset(rng)

    def reset(self, rng: np.random.Generator) -> None:
        c = self.config
        self.rng = rng
        self.gyro_bias = rng.normal(0.0, c.gyro_bias_init, 3)
        self.accel_bias = rng.normal(0.0, c.accel_bias_init, 3)
        self.yaw_error = 0.0
        self.yaw_rate = float(rng.normal(0.0, c.yaw_drift_rate))
        self._last: IMUReading | None = None

    def due(self, t: float) -> bool:
        """Whether a new sample is taken at time ``t`` (s)."""
        return self._last is None or t >= self._last.time + 1.0 / self.config.rate_hz - 1e-9

    def read(
        self, t: float, quat_wxyz: np.ndarray, gyro_b: np.ndarray, accel_b: np.ndarray
    ) -> IMUReading:
        """Sample at time ``t`` from the true values, or hold the last sample if not due."""
        if not self.due(t):
            assert self._last is not None
            return self._last
        c = self.config
        dt = 1.0 / c.rate_hz if self._last is None else t - self._last.time
        # one draw per sample: bias walks (3 + 3), yaw walk, tilt (2), white noise (3 + 3)
        n = self.rng.standard_normal(15)
        quat, euler, gyro, accel = np.empty(4), np.empty(3), np.empty(3), np.empty(3)
        self.yaw_error = _imu_sample(
            n, self._sigmas, dt, self.yaw_error, self.yaw_rate,
            np.asarray(quat_wxyz, dtype=float), np.asarray(gyro_b, dtype=float),
            np.asarray(accel_b, dtype=float), self.gyro_bias, self.accel_bias,
            quat, euler, gyro, accel,
        )  # fmt: skip
        self._last = IMUReading(t, quat, euler, gyro, accel)
        return self._last


class Encoders:
    """Noisy, quantised joint encoders (12 joints)."""

    def __init__(self, config: EncoderConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.reset(rng)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def read(self, t: float, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) readings (12,) each, rad and rad/s; held between samples."""
        c = self.config
        if self._last is not None and t < self._last[0] + 1.0 / c.rate_hz - 1e-9:
            return self._last[1], self._last[2]
        n = self.rng.standard_normal(24)  # one draw per sample: angles, then rates
        qm = np.asarray(q) + c.position_noise * n[:12]
        if c.resolution > 0:
            qm = np.round(qm / c.resolution) * c.resolution
        dqm = np.asarray(dq) + c.velocity_noise * n[12:]
        self._last = (t, qm, dqm)
        return qm, dqm
