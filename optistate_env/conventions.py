"""The ground floor: the conventions every layer shares (DESIGN §3), with no MuJoCo and no torch.

- **State** ``x`` (12,), paper order ``[θx, θy, θz, rx, ry, rz, ωx, ωy, ωz, vx, vy, vz]``
  (:data:`STATE_NAMES`): ZYX Euler angles (roll, pitch, yaw) with ``R = Rz·Ry·Rx`` body → world,
  the trunk position, angular velocity and linear velocity, all in the world frame, SI units.
- **Legs** in the order :data:`LEG_NAMES` = FL, FR, RL, RR; per-leg 3-vectors stacked in that
  order (12-vectors).
- **Feature columns** of the sensor window (:data:`FEATURE_NAMES`, :data:`FEATURE_SLICES`,
  :data:`N_FEATURES`; the table below), the GRU's per-tick input besides the depth latent.
- **Readings**: :class:`IMUReading` and :class:`SensorReading`, what a robot's own sensors report
  at one instant. The simulator produces them (:mod:`optistate_env.sim`), the estimators consume
  them; a real robot's driver can build them without MuJoCo installed.
- **Inputs** of one estimator tick, as recorded (:data:`INPUT_COLUMNS`, float64): the reading,
  the MPC's forces over the tick that ends at it and the gait's reference contact, everything an
  :class:`~optistate_env.estimation.base.Estimator` steps on. :func:`pack_inputs` packs them
  into one (:data:`N_INPUTS`,) row and :func:`unpack_inputs` gives them back, bit for bit, so a
  filter replayed on a recording equals the filter run live.

Feature columns (F = 58), in this order, all float32:

=========  ====  ====================================================  ======  =========
 slice      n     meaning                                               unit    frame
=========  ====  ====================================================  ======  =========
 0:12       12    KF estimate x̂ = [θ, r, ω, v]                          SI/rad  world
 12:24      12    foot positions p, legs FL, FR, RL, RR × (x, y, z)     m       body
 24:36      12    foot velocities ṗ = J(q) q̇, same order                m/s     body
 36:39      3     IMU linear acceleration (specific force)              m/s²    body
 39:42      3     IMU angular acceleration (finite difference of gyro)  rad/s²  body
 42:54      12    MPC ground-reaction forces f over the tick, per leg   N       world
 54:58      4     reference contact c (gait), FL, FR, RL, RR            0/1     -
=========  ====  ====================================================  ======  =========
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "FEATURE_NAMES",
    "FEATURE_SLICES",
    "INPUT_COLUMNS",
    "INPUT_SLICES",
    "LEG_NAMES",
    "N_FEATURES",
    "N_INPUTS",
    "STATE_NAMES",
    "IMUReading",
    "SensorReading",
    "pack_inputs",
    "unpack_inputs",
]

STATE_NAMES: tuple[str, ...] = (
    "theta_x",
    "theta_y",
    "theta_z",
    "r_x",
    "r_y",
    "r_z",
    "omega_x",
    "omega_y",
    "omega_z",
    "v_x",
    "v_y",
    "v_z",
)

LEG_NAMES: tuple[str, ...] = ("FL", "FR", "RL", "RR")

_XYZ = ("x", "y", "z")
FEATURE_NAMES: tuple[str, ...] = (
    tuple(f"kf_{s}" for s in STATE_NAMES)
    + tuple(f"p_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ)
    + tuple(f"pdot_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ)
    + tuple(f"accel_{a}" for a in _XYZ)
    + tuple(f"alpha_{a}" for a in _XYZ)
    + tuple(f"f_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ)
    + tuple(f"c_{leg}" for leg in LEG_NAMES)
)
N_FEATURES = len(FEATURE_NAMES)
FEATURE_SLICES: dict[str, slice] = {
    "kf_state": slice(0, 12),
    "foot_pos": slice(12, 24),
    "foot_vel": slice(24, 36),
    "imu_accel": slice(36, 39),
    "imu_ang_accel": slice(39, 42),
    "forces": slice(42, 54),
    "contact": slice(54, 58),
}
assert N_FEATURES == 58
assert [sl.start for sl in FEATURE_SLICES.values()] == [0, 12, 24, 36, 39, 42, 54]
assert list(FEATURE_SLICES.values())[-1].stop == N_FEATURES


@dataclass(frozen=True)
class IMUReading:
    """One IMU sample. Frames: ``gyro_b``/``accel_b`` in the IMU (body) frame."""

    time: float  # s, sample instant
    quat_wxyz: np.ndarray  # (4,) AHRS orientation, body -> world, (w, x, y, z)
    euler: np.ndarray  # (3,) AHRS ZYX Euler (roll, pitch, yaw), rad
    gyro_b: np.ndarray  # (3,) rad/s
    accel_b: np.ndarray  # (3,) m/s², specific force


@dataclass(frozen=True)
class SensorReading:
    """What the robot's own sensors report at one instant (no simulator internals)."""

    time: float  # s
    imu: IMUReading
    q: np.ndarray  # (12,) joint encoder angles, rad, legs FL, FR, RL, RR × (hip, thigh, knee)
    dq: np.ndarray  # (12,) joint encoder rates, rad/s


# The inputs of one estimator tick (name -> shape), float64, in the order of a packed row; the
# reading's own time is the tick's time (recorded beside them as ``time``).
INPUT_COLUMNS: dict[str, tuple[int, ...]] = {
    "imu_time": (),  # s, the IMU sample's instant
    "imu_euler": (3,),  # AHRS ZYX Euler (roll, pitch, yaw), rad, body -> world
    "imu_quat_wxyz": (4,),  # the same orientation as a quaternion (w, x, y, z)
    "gyro_b": (3,),  # rad/s, body frame
    "accel_b": (3,),  # m/s², specific force, body frame
    "joint_pos": (12,),  # encoder angles, rad, legs FL, FR, RL, RR × (hip, thigh, knee)
    "joint_vel": (12,),  # encoder rates, rad/s
    "forces_w": (12,),  # N, world, the MPC's forces applied over the tick that ends here
    "contact": (4,),  # the gait's reference contact, FL, FR, RL, RR, 0/1
}
INPUT_SLICES: dict[str, slice] = {}
_at = 0
for _name, _shape in INPUT_COLUMNS.items():
    _n = int(np.prod(_shape, dtype=int))
    INPUT_SLICES[_name] = slice(_at, _at + _n)
    _at += _n
N_INPUTS = _at
assert N_INPUTS == 54
del _at, _name, _shape, _n


def pack_inputs(
    reading: SensorReading,
    forces_w: np.ndarray,
    contact: np.ndarray,
) -> np.ndarray:
    """The tick's inputs as one new float64 row (:data:`N_INPUTS`,), in :data:`INPUT_COLUMNS`
    order; non-finite values are kept as they are (a replay must see what the filter saw).

    Raises:
        ValueError: a part of the wrong size.
    """
    imu = reading.imu
    parts = (
        (imu.time,), imu.euler, imu.quat_wxyz, imu.gyro_b, imu.accel_b, reading.q, reading.dq,
        forces_w, contact,
    )  # fmt: skip
    try:  # the env's hot path: one concatenate of 1-D parts (~2 µs)
        row = np.concatenate(parts, dtype=np.float64)
        if row.shape == (N_INPUTS,) and all(np.ndim(a) == 1 for a in parts[1:]):
            return row
    except (ValueError, TypeError):
        pass
    for (name, sl), part in zip(INPUT_SLICES.items(), parts, strict=True):
        if np.size(part) != sl.stop - sl.start:
            raise ValueError(
                f"inputs {name}: expected {sl.stop - sl.start} values, got shape {np.shape(part)}"
            )
    return np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1) for a in parts])


def unpack_inputs(time: float, row: np.ndarray) -> tuple[SensorReading, np.ndarray, np.ndarray]:
    """(reading, forces_w (12,), contact (4,)) of a packed row (:func:`pack_inputs`) recorded
    at ``time``; the arrays are copies.

    Raises:
        ValueError: a row that is not (:data:`N_INPUTS`,).
    """
    row = np.asarray(row, dtype=np.float64)
    if row.shape != (N_INPUTS,):
        raise ValueError(f"inputs: expected a row of shape ({N_INPUTS},), got {row.shape}")
    c = {name: row[sl].copy() for name, sl in INPUT_SLICES.items()}
    imu = IMUReading(
        float(c["imu_time"][0]), c["imu_quat_wxyz"], c["imu_euler"], c["gyro_b"], c["accel_b"]
    )
    return (
        SensorReading(float(time), imu, c["joint_pos"], c["joint_vel"]),
        c["forces_w"],
        c["contact"],
    )
