"""Rotations, Euler angles and quaternions in the project's one convention (DESIGN §3).

- Euler angles are ZYX: ``θ = (roll θx, pitch θy, yaw θz)`` with
  ``w_R_b = Rz(θz) · Ry(θy) · Rx(θx)`` mapping body-frame vectors to the world frame.
- Quaternions: MuJoCo stores ``(w, x, y, z)``; pinocchio / Eigen use ``(x, y, z, w)``. Every
  conversion between the two goes through :func:`quat_wxyz_to_xyzw` / :func:`quat_xyzw_to_wxyz`,
  and nothing else in the package reorders quaternion components.

All functions take single vectors; they are small, allocation-light and used on the hot path.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = [
    "euler_from_matrix",
    "euler_matrix_kernel",
    "euler_rate_matrix",
    "matrix_euler_kernel",
    "matrix_from_euler",
    "matrix_from_quat_wxyz",
    "matrix_quat_kernel",
    "quat_matrix_kernel",
    "quat_wxyz_from_euler",
    "quat_wxyz_from_matrix",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "rot_z",
    "skew",
    "unwrap_angle",
    "wrap_angle",
    "wrap_angle_kernel",
]


def quat_wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """(4,) quaternion (w, x, y, z), MuJoCo order -> (4,) (x, y, z, w), pinocchio order."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def quat_xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """(4,) quaternion (x, y, z, w), pinocchio order -> (4,) (w, x, y, z), MuJoCo order."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def rot_z(a: float) -> np.ndarray:
    """(3, 3) rotation about z by ``a`` rad."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@nb.njit(cache=True)
def euler_matrix_kernel(r: float, p: float, y: float, out: np.ndarray) -> None:  # pragma: no cover
    """Compiled core of :func:`matrix_from_euler`, writing ``w_R_b`` into ``out`` (3, 3); other
    compiled kernels call it directly."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out[0, 0], out[0, 1], out[0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    out[1, 0], out[1, 1], out[1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    out[2, 0], out[2, 1], out[2, 2] = -sp, cp * sr, cp * cr


def matrix_from_euler(theta: np.ndarray) -> np.ndarray:
    """(3,) ZYX Euler (roll, pitch, yaw) -> (3, 3) ``w_R_b = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(v) for v in theta)
    out = np.empty((3, 3))
    euler_matrix_kernel(r, p, y, out)
    return out


@nb.njit(cache=True)
def matrix_euler_kernel(R: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Compiled core of :func:`euler_from_matrix`, writing (roll, pitch, yaw) into ``out``."""
    sp = min(1.0, max(-1.0, -R[2, 0]))
    out[1] = np.arcsin(sp)
    if abs(sp) < 1.0 - 1e-12:
        out[0] = np.arctan2(R[2, 1], R[2, 2])
        out[2] = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: only roll ± yaw is defined
        out[0] = 0.0
        out[2] = np.arctan2(-R[0, 1], R[1, 1])


def euler_from_matrix(w_R_b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation body->world -> (3,) ZYX Euler (roll, pitch, yaw), yaw in (-π, π].

    Pitch is in [-π/2, π/2]; at the singularity (|pitch| = π/2) roll is set to zero.
    """
    out = np.empty(3)
    matrix_euler_kernel(np.ascontiguousarray(w_R_b, dtype=float), out)
    return out


@nb.njit(cache=True)
def quat_matrix_kernel(q: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Compiled core of :func:`matrix_from_quat_wxyz` for a non-zero (w, x, y, z)."""
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    out[0, 0], out[0, 1], out[0, 2] = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
    )
    out[1, 0], out[1, 1], out[1, 2] = (
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
    )
    out[2, 0], out[2, 1], out[2, 2] = (
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def matrix_from_quat_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) -> (3, 3) rotation matrix (normalises the input)."""
    q = np.ascontiguousarray(q_wxyz, dtype=float)
    n = float(np.sqrt(q @ q)) if q.shape == (4,) else float("nan")
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"expected a non-zero finite quaternion (w, x, y, z), got {q}")
    out = np.empty((3, 3))
    quat_matrix_kernel(q, out)
    return out


@nb.njit(cache=True)
def matrix_quat_kernel(R: np.ndarray, q: np.ndarray) -> None:  # pragma: no cover - compiled
    """Compiled core of :func:`quat_wxyz_from_matrix` (Shepperd's method), into ``q`` (4,)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q[0], q[1] = 0.25 * s, (R[2, 1] - R[1, 2]) / s
        q[2], q[3] = (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0], q[1] = (R[2, 1] - R[1, 2]) / s, 0.25 * s
        q[2], q[3] = (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0], q[1] = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s
        q[2], q[3] = 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0], q[1] = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s
        q[2], q[3] = (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = 1.0 if q[0] >= 0 else -1.0
    for k in range(4):
        q[k] = sign * q[k] / n


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    q = np.empty(4)
    matrix_quat_kernel(np.ascontiguousarray(R, dtype=float), q)
    return q


def quat_wxyz_from_euler(theta: np.ndarray) -> np.ndarray:
    """(3,) ZYX Euler (roll, pitch, yaw) -> (4,) unit quaternion (w, x, y, z)."""
    return quat_wxyz_from_matrix(matrix_from_euler(theta))


def euler_rate_matrix(theta: np.ndarray) -> np.ndarray:
    """(3, 3) ``E`` with ``θ̇ = E(θ) ω_w`` for ZYX Euler angles and world-frame angular velocity.

    Singular at |pitch| = π/2. The MPC and the paper's model use the small roll/pitch
    approximation ``E ≈ Rz(yaw)ᵀ``.
    """
    _, p, y = (float(v) for v in theta)
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy / cp, sy / cp, 0.0],
            [-sy, cy, 0.0],
            [cy * sp / cp, sy * sp / cp, 1.0],
        ]
    )


def skew(v: np.ndarray) -> np.ndarray:
    """(3,) vector -> (3, 3) matrix ``[v]×`` with ``[v]× u = v × u``."""
    x, y, z = (float(a) for a in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


@nb.njit(cache=True)
def wrap_angle_kernel(a: float) -> float:  # pragma: no cover - compiled
    """:func:`wrap_angle` of one angle, for compiled kernels (the same arithmetic)."""
    return np.pi - (np.pi - a) % (2.0 * np.pi)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angle(s) to (-π, π]."""
    if isinstance(a, float):  # the same arithmetic (Python's % rounds like np.mod), faster
        return math.pi - (math.pi - a) % (2.0 * math.pi)
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def unwrap_angle(previous: float, current_wrapped: float) -> float:
    """The continuous angle closest to ``previous`` that equals ``current_wrapped`` mod 2π."""
    return float(previous + wrap_angle(current_wrapped - previous))
