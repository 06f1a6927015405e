"""What every estimator shares: its inputs, its output, measurement screening and counters.

An estimator consumes, once per tick (200 Hz by default), only what a real robot has: a
:class:`~optistate_env.conventions.SensorReading` (IMU and encoders), the MPC's ground-reaction
forces ``f_w`` (12,) applied over the last tick (world frame, on the robot) and the gait's
reference contact ``c`` (4,). It returns the trunk state estimate (12,) of DESIGN §3.

Screening: a measurement block that is non-finite or outside its physical range is rejected
(not used), and counted per reason in :attr:`Estimator.rejections`; the state and covariance stay
finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from optistate_env.conventions import SensorReading
from optistate_env.rotations import wrap_angle

__all__ = ["Estimator", "ScreeningConfig", "check_inputs", "check_state", "unwrap_to"]


@dataclass(frozen=True)
class ScreeningConfig:
    """Physical ranges beyond which a reading is rejected as absurd."""

    gyro_limit: float = 35.0  # rad/s (a MEMS gyro's range is about ±35 rad/s)
    accel_limit: float = 160.0  # m/s² (±16 g)
    tilt_limit: float = 1.4  # rad, |roll| and |pitch| of the AHRS
    velocity_limit: float = 10.0  # m/s, leg odometry
    height_limit: float = 2.0  # m, leg-odometry height above the feet
    force_limit: float = 2000.0  # N per leg, MPC force input
    joint_limit: float = 4.0 * math.pi  # rad, encoder angle
    joint_rate_limit: float = 100.0  # rad/s, encoder rate

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"ScreeningConfig.{f.name}: expected a positive number, got {v!r}")


def check_state(x0: np.ndarray, name: str = "x0") -> np.ndarray:
    """A finite (12,) state as a float64 copy; a ``ValueError`` otherwise."""
    x0 = np.array(x0, dtype=float)
    if x0.shape != (12,) or not np.isfinite(x0).all():
        raise ValueError(f"{name}: expected a finite (12,) state, got shape {x0.shape}")
    return x0


def unwrap_to(reference: float, angle: float) -> float:
    """``angle`` shifted by a multiple of 2π to lie within π of ``reference``."""
    return float(reference + wrap_angle(angle - reference))


def check_inputs(
    reading: SensorReading, forces_w: np.ndarray, contact: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Shapes of the per-tick inputs; a ``ValueError`` names what was expected."""
    if not isinstance(reading, SensorReading):
        raise ValueError(f"expected a SensorReading, got {type(reading).__name__}")
    f = np.asarray(forces_w, dtype=float)
    c = np.asarray(contact, dtype=float)
    if f.shape != (12,):
        raise ValueError(f"forces_w: expected shape (12,) (4 legs × xyz), got {f.shape}")
    if c.shape != (4,):
        raise ValueError(f"contact: expected shape (4,) (FL, FR, RL, RR), got {c.shape}")
    if np.shape(reading.q) != (12,) or np.shape(reading.dq) != (12,):
        raise ValueError(
            f"reading: expected q and dq of shape (12,), got {np.shape(reading.q)}, "
            f"{np.shape(reading.dq)}"
        )
    imu = reading.imu
    for name, n in (("euler", 3), ("gyro_b", 3), ("accel_b", 3)):
        if np.shape(getattr(imu, name)) != (n,):
            raise ValueError(f"reading.imu.{name}: expected shape ({n},)")
    return f, c


class Estimator:
    """Base of the filters: name, counters and the per-tick interface.

    Subclasses implement :meth:`reset` and :meth:`step`, and set ``state`` (12,) and ``cov``
    (12, 12) (the covariance of the 12-state output; a filter with another internal state maps
    its covariance onto it).
    """

    name = "estimator"
    rejection_reasons: tuple[str, ...] = ()

    def __init__(self) -> None:
        self.rejections = dict.fromkeys(self.rejection_reasons, 0)
        self.state = np.zeros(12)
        self.cov = np.eye(12)

    @property
    def rejected_total(self) -> int:
        """All rejected measurements and inputs since the last reset."""
        return int(sum(self.rejections.values()))

    def _reject(self, reason: str) -> None:
        self.rejections[reason] += 1

    def reset(self, x0: np.ndarray | None = None) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def step(
        self, reading: SensorReading, forces_w: np.ndarray, contact: np.ndarray
    ) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError
