"""IMU extrinsics: a log's IMU readings moved to the frame the estimators read them in.

The estimators take the gyro and accelerometer as the simulator produces them: at the robot
model's ``imu`` site, which sits at the trunk origin with the trunk's axes (frame ``b``). A real
robot's IMU is mounted somewhere else, turned (frame ``s``). Its pose in ``b`` is the setting
``imu_extrinsics={quat_xyzw: [x, y, z, w], translation: [x, y, z]}``:

- ``quat_xyzw`` (4,): the IMU frame's orientation in the trunk frame, ``b_R_s`` (a vector's
  IMU-frame coordinates ``v_s`` → its trunk-frame ``v_b = b_R_s v_s``), a unit quaternion in
  the (x, y, z, w) order of ``groundtruth.csv`` (a norm within 1e-6 of 1; then normalised);
- ``translation`` (3,) m, default 0: ``r_b``, the IMU's position relative to the IMU site,
  in the trunk frame (the vector from the site to the IMU).

On each tick of the resampled log (before the attitude filter)::

    ω_b = b_R_s ω_s
    a_b = b_R_s a_s − α_b × r_b − ω_b × (ω_b × r_b)
    α_b,k = (ω_b,k − ω_b,k−1) / dt       (backward difference on the tick grid; α_b,0 = α_b,1)

(a rigid body: the specific force at the IMU is the site's plus ``α × r + ω × (ω × r)``; gravity
is the same at both points). A log's own IMU orientation (a bag's ``Imu.orientation``, the
IMU frame's in the world) becomes the trunk's: ``w_R_b = w_R_s b_R_sᵀ``. The backward
difference lags half a tick and amplifies gyro noise (σ_α ≈ √2 σ_ω / dt); with ``r = 0`` no α
is used. Identity extrinsics (rotation exactly the identity, zero translation) change nothing,
bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from optistate_env.rotations import matrix_from_quat_wxyz

__all__ = ["UNIT_TOLERANCE", "ImuExtrinsics", "parse_imu_extrinsics"]

SETTING = "imu_extrinsics"
UNIT_TOLERANCE = 1e-6  # accepted | ‖q‖ − 1 | of the rotation quaternion
_KEYS = ("quat_xyzw", "translation")


def _vector(value: Any, key: str, n: int) -> np.ndarray:
    what = f"{SETTING}.{key}: expected {n} finite numbers"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{what}, got {value!r}")
    if len(value) != n:
        raise ValueError(f"{what}, got {len(value)}: {list(value)!r}")
    try:
        v = np.array([float(x) for x in value], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what}, got {list(value)!r}") from None
    if not np.isfinite(v).all():
        raise ValueError(f"{what}, got {v.tolist()!r}")
    return v


@dataclass(frozen=True)
class ImuExtrinsics:
    """The log IMU's pose in the trunk (IMU-site) frame (module docstring).

    ``quat_xyzw`` (4,) unit quaternion (x, y, z, w) of ``b_R_s``; ``translation`` (3,) m,
    ``r_b``: the IMU's position relative to the IMU site, trunk frame."""

    quat_xyzw: tuple[float, float, float, float]
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        q = _vector(self.quat_xyzw, "quat_xyzw", 4)
        r = _vector(self.translation, "translation", 3)
        norm = math.sqrt(float(q @ q))
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            raise ValueError(
                f"{SETTING}.quat_xyzw: expected a unit quaternion (x, y, z, w), norm within "
                f"{UNIT_TOLERANCE:g} of 1, got {q.tolist()!r} of norm {norm:.9g}"
            )
        object.__setattr__(self, "quat_xyzw", tuple(float(x) for x in q / norm))
        object.__setattr__(self, "translation", tuple(float(x) for x in r))

    @property
    def b_R_s(self) -> np.ndarray:
        """(3, 3) the rotation IMU frame → trunk frame."""
        x, y, z, w = self.quat_xyzw
        return matrix_from_quat_wxyz(np.array([w, x, y, z]))

    @property
    def r_b(self) -> np.ndarray:
        """(3,) m, the IMU's position relative to the IMU site, trunk frame."""
        return np.array(self.translation)

    @property
    def is_identity(self) -> bool:
        """True when the readings pass unchanged (rotation exactly I, translation 0)."""
        return bool((self.b_R_s == np.eye(3)).all() and not self.r_b.any())

    def as_meta(self) -> dict[str, Any]:
        """What ``meta.json`` records of the extrinsics applied."""
        return {
            "quat_xyzw": list(self.quat_xyzw),
            "translation_m": list(self.translation),
            "frame": "the IMU's pose in the trunk (IMU-site) frame: b_R_s, r_b",
            "rule": "gyro_b = b_R_s gyro_s; accel_b = b_R_s accel_s - alpha_b x r_b - gyro_b x "
            "(gyro_b x r_b); alpha_b: backward difference of gyro_b on the tick grid",
        }

    def transform(
        self, gyro_s: np.ndarray, accel_s: np.ndarray, dt: float, prev: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, 3) gyro (rad/s) and accelerometer (m/s²) of a chunk of ticks in the IMU frame →
        ``(gyro_b, accel_b, last gyro_b)`` in the trunk frame. ``prev``: the previous chunk's
        last ``gyro_b`` (None at the log's start: the first tick's α is the second's)."""
        if self.is_identity:
            return gyro_s, accel_s, gyro_s[-1].copy()
        R = self.b_R_s
        gyro_b = gyro_s @ R.T
        accel_b = accel_s @ R.T
        r = self.r_b
        if r.any():
            before = gyro_b[:1] if prev is None else prev[None]
            alpha = np.diff(np.concatenate((before, gyro_b)), axis=0) / dt
            if prev is None and len(gyro_b) > 1:
                alpha[0] = alpha[1]
            accel_b = accel_b - np.cross(alpha, r) - np.cross(gyro_b, np.cross(gyro_b, r))
        return gyro_b, accel_b, gyro_b[-1].copy()

    def trunk_orientation(self, w_q_s_wxyz: np.ndarray) -> np.ndarray:
        """(n, 4) the IMU frame's orientations in the world (w, x, y, z) → the trunk's,
        ``w_R_b = w_R_s b_R_sᵀ`` (the quaternion product ``w_q_s ⊗ b_q_s⁻¹``)."""
        if self.is_identity:
            return w_q_s_wxyz
        x, y, z, w = self.quat_xyzw
        cw, cv = w, -np.array([x, y, z])  # b_q_s⁻¹
        aw, av = w_q_s_wxyz[:, :1], w_q_s_wxyz[:, 1:]
        out = np.empty_like(w_q_s_wxyz)
        out[:, :1] = aw * cw - av @ cv[:, None]
        out[:, 1:] = aw * cv + cw * av + np.cross(av, cv)
        return out


def parse_imu_extrinsics(value: Any) -> ImuExtrinsics | None:
    """The ``imu_extrinsics`` setting: None, an :class:`ImuExtrinsics`, or a mapping
    ``{quat_xyzw: [x, y, z, w], translation: [x, y, z]}`` (translation optional, m).

    Raises:
        ValueError: naming ``imu_extrinsics``: not a mapping, unknown or missing keys, a wrong
        length, a non-finite value, a rotation that is not a unit quaternion.
    """
    if value is None or isinstance(value, ImuExtrinsics):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(
            f"{SETTING}: expected a mapping {{quat_xyzw: [x, y, z, w], translation: [x, y, z]}} "
            f"(the IMU's pose in the trunk frame, m) or null, got {value!r}"
        )
    unknown = [k for k in value if k not in _KEYS]
    if unknown:
        raise ValueError(f"{SETTING}: unknown keys {unknown}; expected {list(_KEYS)}")
    if "quat_xyzw" not in value:
        raise ValueError(f"{SETTING}: quat_xyzw: [x, y, z, w] is required (identity: [0, 0, 0, 1])")
    return ImuExtrinsics(value["quat_xyzw"], value.get("translation", (0.0, 0.0, 0.0)))
