"""How much of a filter's drift its heading costs: the heading a gyro and an AHRS allow alone.

Over a long walk the horizontal drift of a proprioceptive filter is mostly heading: a yaw error
``δψ`` turns the whole remaining path, ``e = ∫ (Rz(δψ) − I) v dt``. Two sensors here say
something about yaw, and both drift (``sim/sensors.py``): the gyro (its z bias, a random walk
from a spread of 0.002 rad/s) and the AHRS (its yaw error walks and grows at a rate drawn per
run). :func:`heading_oracle` is the best causal heading from these two alone: a Kalman filter
on the linear-Gaussian model of exactly the simulated noise, with the state
``[ψ, b_z, e_a, ė_a]`` (yaw, the gyro's body-z bias, the AHRS's yaw error and its rate),
propagated with the measured gyro (its x and y channels, and the roll and pitch that turn body
rates into a yaw rate, taken from the truth) and corrected by the AHRS's yaw. Everything else
is given the truth: :func:`oracle_trajectory` rotates the true path by the oracle's heading
error, so its drift is heading alone.

It is a bound for filters that take heading from these two sensors only, not for every filter:
the stance feet also observe the trunk's rotation against a foot held still, so a filter with
leg kinematics (the InEKF) can estimate the gyro's bias beyond it (``docs/estimation.md``).
"""

from __future__ import annotations

import numpy as np

from optistate_env.estimation.recording import Recording
from optistate_env.rotations import matrix_from_euler
from optistate_env.sim.sensors import IMUConfig

__all__ = ["heading_oracle", "oracle_trajectory"]


def heading_oracle(rec: Recording, imu: IMUConfig | None = None) -> np.ndarray:
    """The oracle's yaw (N,) (unwrapped, rad) over ``rec`` (a truth-fed recording: its
    ``true_state``, ``gyro_b``, ``imu_euler`` and ``time``), for the sensor noise ``imu``
    (default: the simulator's). Starts at the true yaw with the AHRS's first error known (as
    every estimator here starts at the true state)."""
    c = imu or IMUConfig()
    t, truth = rec["time"], rec["true_state"]
    n = len(t)
    if n < 2:
        raise ValueError(f"heading_oracle: expected a recording of >= 2 ticks, got {n}")
    psi_true = np.unwrap(truth[:, 2])
    ahrs = psi_true + np.unwrap(rec["imu_euler"][:, 2] - truth[:, 2])
    phi, theta = truth[:, 0], truth[:, 1]
    cz, cy = np.cos(phi) / np.cos(theta), np.sin(phi) / np.cos(theta)  # ψ̇ = cy ω_y + cz ω_z
    w_y = np.array([(matrix_from_euler(x[0:3]).T @ x[6:9])[1] for x in truth])  # true body ω_y
    gyro_z = rec["gyro_b"][:, 2]
    s = np.array([psi_true[0], 0.0, ahrs[0] - psi_true[0], 0.0])
    P = np.diag([0.0, c.gyro_bias_init**2, 0.0, c.yaw_drift_rate**2])
    H = np.array([1.0, 0.0, 1.0, 0.0])
    r_yaw = c.tilt_noise**2 + 1e-12  # the tilt's share of a reading's Euler yaw, and a floor
    out = np.empty(n)
    out[0] = s[0]
    F = np.eye(4)
    for k in range(1, n):
        dt = t[k] - t[k - 1]
        F[0, 1], F[2, 3] = -dt * cz[k - 1], dt
        s = F @ s
        s[0] += dt * (cz[k - 1] * gyro_z[k - 1] + cy[k - 1] * w_y[k - 1])
        q = (c.gyro_noise * dt * cz[k - 1]) ** 2, c.gyro_bias_walk**2 * dt, c.yaw_walk**2 * dt, 0.0
        P = F @ P @ F.T + np.diag(q)
        ph = P @ H
        gain = ph / (H @ ph + r_yaw)
        s = s + gain * (ahrs[k] - H @ s)
        P = P - np.outer(gain, ph)
        out[k] = s[0]
    return out


def oracle_trajectory(rec: Recording, yaw: np.ndarray) -> np.ndarray:
    """The true 12-state trajectory of ``rec`` with the yaw ``yaw`` (N,) and the horizontal
    path integrated from the true world velocity turned by the yaw error (everything else true):
    what an estimator with this heading and otherwise perfect odometry would output."""
    truth = rec["true_state"]
    dpsi = yaw - np.unwrap(truth[:, 2])
    c, s = np.cos(dpsi), np.sin(dpsi)
    v = truth[:, 9:11]
    v_turned = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)
    dt = np.diff(rec["time"])
    est = truth.copy()
    est[:, 2] = yaw
    est[1:, 3:5] = truth[0, 3:5] + np.cumsum(v_turned[:-1] * dt[:, None], axis=0)
    return est
