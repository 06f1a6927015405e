"""The attitude filter that stands in for an AHRS where a log has none.

Filters that read an AHRS orientation (the OptiState KF's θ measurement, the linear KF) get it,
on a log without one, from this filter on the gyro and accelerometer alone (the InEKF needs
none). It is Mahony's complementary filter (Mahony, Hamel, Pflimlin 2008) at the estimator rate,
one step per tick, in the body frame:

- the accelerometer's direction ``â = a_b / |a_b|`` is taken as "up" (the specific force of a
  robot that is not accelerating), the filter's own up is ``v̂ = w_R_bᵀ e_z``, and their
  misalignment ``e = â × v̂`` corrects the rate: ``ω = gyro_b − b + kp e``, ``ḃ = −ki e``;
- the correction is applied only while ``| |a_b| − g | < accel_gate · g`` (a trotting robot's
  foot impacts are left out), the gyro alone integrates otherwise;
- ``q ← q ⊗ exp(ω dt / 2)``, normalised; the output is (w, x, y, z) and ZYX Euler with yaw
  wrapped to (−π, π], as an AHRS reports them.

Yaw is not observed by gravity: it integrates the gyro and drifts, as a real AHRS's does. The
filter starts at the log's first true orientation where the log has ground truth (the same
motion-capture alignment as the estimators' ``x0``), else at the tilt of the first accelerometer
sample with yaw 0. Defaults: ``kp = 1.0`` 1/s, ``ki = 0.01`` 1/s², ``accel_gate = 0.15``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from optistate_env.rotations import quat_wxyz_from_euler

__all__ = ["AttitudeFilter", "AttitudeFilterConfig", "attitude_kernel", "tilt_quaternion"]

GRAVITY = 9.81


@dataclass(frozen=True)
class AttitudeFilterConfig:
    kp: float = 1.0  # 1/s, accelerometer correction gain
    ki: float = 0.01  # 1/s², gyro-bias integral gain
    accel_gate: float = 0.15  # correct only while | |a| − g | < accel_gate · g

    def __post_init__(self) -> None:
        for k in ("kp", "ki", "accel_gate"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"attitude filter {k}: expected a number >= 0, got {v!r}")


@nb.njit(cache=True)
def attitude_kernel(gyro, accel, dt, kp, ki, gate, g, state, quat, euler):  # pragma: no cover
    """Steps the filter over ``gyro``, ``accel`` (n, 3); ``state`` (7,) = (w, x, y, z, bias)
    carried between chunks; writes ``quat`` (n, 4) (w, x, y, z) and ``euler`` (n, 3)."""
    w, x, y, z = state[0], state[1], state[2], state[3]
    bx, by, bz = state[4], state[5], state[6]
    for k in range(gyro.shape[0]):
        gx, gy, gz = gyro[k, 0] - bx, gyro[k, 1] - by, gyro[k, 2] - bz
        ax, ay, az = accel[k, 0], accel[k, 1], accel[k, 2]
        an = math.sqrt(ax * ax + ay * ay + az * az)
        if an > 0.0 and abs(an - g) < gate * g:
            ax, ay, az = ax / an, ay / an, az / an
            # v̂ = Rᵀ e_z: the third row of R
            vx = 2.0 * (x * z - w * y)
            vy = 2.0 * (y * z + w * x)
            vz = 1.0 - 2.0 * (x * x + y * y)
            ex = ay * vz - az * vy
            ey = az * vx - ax * vz
            ez = ax * vy - ay * vx
            gx += kp * ex
            gy += kp * ey
            gz += kp * ez
            bx -= ki * ex * dt
            by -= ki * ey * dt
            bz -= ki * ez * dt
        rn = math.sqrt(gx * gx + gy * gy + gz * gz)
        half = 0.5 * rn * dt
        if rn > 0.0:
            s = math.sin(half) / rn
            dw, dx, dy, dz = math.cos(half), gx * s, gy * s, gz * s
            w, x, y, z = (
                w * dw - x * dx - y * dy - z * dz,
                w * dx + x * dw + y * dz - z * dy,
                w * dy - x * dz + y * dw + z * dx,
                w * dz + x * dy - y * dx + z * dw,
            )
        n = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
        quat[k, 0], quat[k, 1], quat[k, 2], quat[k, 3] = w, x, y, z
        euler[k, 0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        euler[k, 1] = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x))))
        euler[k, 2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    state[0], state[1], state[2], state[3] = w, x, y, z
    state[4], state[5], state[6] = bx, by, bz


def tilt_quaternion(accel_b: np.ndarray) -> np.ndarray:
    """(4,) (w, x, y, z): roll and pitch that put ``accel_b`` (3,) on +z, yaw 0."""
    a = np.asarray(accel_b, dtype=float)
    roll = math.atan2(a[1], a[2])
    pitch = math.atan2(-a[0], math.hypot(a[1], a[2]))
    return quat_wxyz_from_euler(np.array([roll, pitch, 0.0]))


class AttitudeFilter:
    """The filter of the module docstring, stepped over chunks at a fixed ``dt``.

    Args:
        dt: s, the tick.
        q0_wxyz: (4,) the start orientation (body → world).
        config: gains.
    """

    def __init__(
        self, dt: float, q0_wxyz: np.ndarray, config: AttitudeFilterConfig | None = None
    ) -> None:
        self.dt = float(dt)
        self.config = config or AttitudeFilterConfig()
        q0 = np.asarray(q0_wxyz, dtype=float)
        norm = float(np.linalg.norm(q0))
        if q0.shape != (4,) or not math.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"attitude filter: expected a unit (4,) start quaternion, got {q0}")
        self.state = np.zeros(7)
        self.state[:4] = q0 / norm

    def run(self, gyro_b: np.ndarray, accel_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(quat_wxyz (n, 4), euler (n, 3)) for the next ``n`` ticks of gyro and accel (n, 3)."""
        gyro = np.ascontiguousarray(gyro_b, dtype=np.float64)
        accel = np.ascontiguousarray(accel_b, dtype=np.float64)
        n = len(gyro)
        quat, euler = np.empty((n, 4)), np.empty((n, 3))
        c = self.config
        attitude_kernel(
            gyro, accel, self.dt, c.kp, c.ki, c.accel_gate, GRAVITY, self.state, quat, euler
        )
        return quat, euler
