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

Slip gate (``slip_gate``, default 9; None: off). After the prediction, a leg in contact whose
own odometry velocity (x, y) lies further than ``slip_gate`` (squared Mahalanobis distance,
covariance ``P_v + R_v`` at the leg's trust) from the predicted velocity is taken as out of
contact for that tick: its rows get the swing scale and its foot the swing process noise, so
the foot may move and re-anchors where it stops (counted in :attr:`slip_rejections`). The still
foot the measurement assumes is exactly what a slipping foot is not: on slippery ground
(μ ≈ 0.2) a foot that lands sliding at 1 m/s dragged the velocity estimate 0.4–0.5 m/s off
within 0.1 s, and the MPC fed this estimate fell (issue 19: 2 falls in a simulated hour with
the gate off, ``docs/study.md``). It gates every leg that fails, all of them if need be (the
filter then coasts on the accelerometer for that tick), unlike the OptiState KF's gate, which
keeps the measurement when no leg passes: this filter has no force model to coast on, but its
accelerometer prediction is good for the tenths of a second a slip lasts, and a gated leg's
innovation covariance grows with ``P_v`` until it passes again. On 60 s truth-fed walks (seed 1)
the velocity RMSE on slippery ground fell from 0.064 / 0.067 m/s (x / y) to 0.057 / 0.059, and
was unchanged to the millimetre per second on flat, incline and rough ground.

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
A tick whose result is not finite is rolled back (counted as "numerical"), and so is an update
whose innovation covariance is not positive definite.

The tick after the kinematics is one compiled kernel (numba, plain loops over preallocated
buffers: the matrices are far too small for BLAS calls to pay off); the innovation covariance
is solved by Cholesky with :mod:`~optistate_env.estimation.kf_core`'s kernels. Its arithmetic
is the equations above term by term; ``tests/estimation/test_linear_kf_reference.py`` keeps a
plain-NumPy copy of the filter and checks the kernel against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from optistate_env.conventions import LEG_NAMES, SensorReading
from optistate_env.estimation.base import (
    Estimator,
    ScreeningConfig,
    check_inputs,
    check_state,
)
from optistate_env.estimation.kf_core import cholesky, cholesky_solve
from optistate_env.estimation.noise import NoiseModel, default_noise_path, load_noise
from optistate_env.rotations import euler_matrix_kernel, matrix_from_euler, wrap_angle_kernel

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
_GRAVITY_Z = -9.81  # m/s², world z
# Rejection bits of the compiled tick, and their reasons.
_BITS = ((1, "orientation"), (2, "gyro"), (4, "accel"), (8, "numerical"))
# The compiled tick's work matrices (each (_NZ, _NZ), the leading block used) and vectors.
_N_MATS, _N_VECS = 9, 7
_HP, _S, _L, _KRT, _AT, _T, _APA, _KRK, _P_SAVED = range(_N_MATS)
_S_SAVED, _A_W, _TRUST, _Q_SCALE, _R_SCALE, _Y, _DS = range(_N_VECS)
# The compiled tick's settings (``prm``): the config's and its screening's.
_DT, _Q_SWING, _R_SWING, _RAMP, _TILT, _GYRO_LIM, _ACCEL_LIM, _V_LIM, _H_LIM, _SLIP = range(10)


def _measurement_matrix() -> np.ndarray:
    H = np.zeros((_NZ, _NX))
    for i in range(4):
        H[3 * i : 3 * i + 3, 0:3] = -np.eye(3)  # p_rel = p_foot − r
        H[3 * i : 3 * i + 3, 6 + 3 * i : 9 + 3 * i] = np.eye(3)
        H[12 + 3 * i : 15 + 3 * i, 3:6] = np.eye(3)  # v_leg = v
        H[24 + i, 8 + 3 * i] = 1.0  # foot_z = p_foot_z
    return H


def _sparse_rows(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's two terms of ``H`` (none has more): columns and values (n, 2), a row with one
    non-zero padded with a zero term (adding ``0 × P[0, j]`` changes no finite sum)."""
    cols, vals = np.zeros((len(H), 2), dtype=np.int64), np.zeros((len(H), 2))
    for a, row in enumerate(H):
        (c,) = np.nonzero(row)
        if not 1 <= len(c) <= 2:
            raise ValueError(f"H row {a}: expected one or two non-zeros, got {len(c)}")
        cols[a, : len(c)], vals[a, : len(c)] = c, row[c]
    return cols, vals


# H's terms, for the compiled update (numba freezes global arrays as constants).
_H_COLS, _H_VALS = _sparse_rows(_measurement_matrix())


@nb.njit(cache=True)
def _within(q, dq, q_limit, dq_limit):  # pragma: no cover - compiled
    """Every ``|q| <= q_limit`` and ``|dq| <= dq_limit`` (NaN fails)."""
    for i in range(q.size):
        if not (abs(q[i]) <= q_limit and abs(dq[i]) <= dq_limit):
            return False
    return True


@nb.njit(cache=True)
def _screen_imu(euler, gyro, accel, prm, theta, w_R_b, gyro_b, a_w):  # pragma: no cover
    """Take the IMU reading where it is finite and in range (``theta`` with the yaw unwrapped,
    ``w_R_b``, ``gyro_b``; otherwise the last valid ones are held) and set the world
    acceleration ``a_w`` (zero without a valid accelerometer reading). Returns the rejection
    bits."""
    bits = 0
    tilt, g_lim, a_lim = prm[_TILT], prm[_GYRO_LIM], prm[_ACCEL_LIM]
    if abs(euler[0]) <= tilt and abs(euler[1]) <= tilt and abs(euler[2]) < np.inf:
        theta[0] = euler[0]
        theta[1] = euler[1]
        theta[2] = theta[2] + wrap_angle_kernel(euler[2] - theta[2])
        euler_matrix_kernel(euler[0], euler[1], euler[2], w_R_b)
    else:
        bits |= 1
    if abs(gyro[0]) <= g_lim and abs(gyro[1]) <= g_lim and abs(gyro[2]) <= g_lim:
        for r in range(3):
            gyro_b[r] = gyro[r]
    else:
        bits |= 2
    if abs(accel[0]) <= a_lim and abs(accel[1]) <= a_lim and abs(accel[2]) <= a_lim:
        for r in range(3):
            a_w[r] = w_R_b[r, 0] * accel[0] + w_R_b[r, 1] * accel[1] + w_R_b[r, 2] * accel[2]
        a_w[2] += _GRAVITY_Z
    else:
        bits |= 4
        for r in range(3):
            a_w[r] = 0.0
    return bits


@nb.njit(cache=True)
def _trust(contact, in_contact, since_td, initialised, prm, trust):  # pragma: no cover
    """``trust`` (4,) in each leg's contact: the reference ``contact`` (4,) clipped to [0, 1]
    (NaN reads as swing), ramped up linearly over ``touchdown_ramp`` after each reference
    touchdown (the foot lands after the plan says, and sinks into and rebounds from the ground:
    a still-foot measurement it is not); updates the legs' ``in_contact`` and ``since_td`` (s)."""
    dt, ramp = prm[_DT], prm[_RAMP]
    for j in range(4):
        c = contact[j] if contact[j] > 0.0 else 0.0
        c = c if c < 1.0 else 1.0
        if initialised and c > 0.5 and in_contact[j] <= 0.5:
            since_td[j] = 0.0
        in_contact[j] = c
        if ramp > 0:
            c = c * min(since_td[j] * (1.0 / ramp), 1.0)
        since_td[j] += dt
        trust[j] = c


@nb.njit(cache=True)
def _legs_world(p_b, pdot_b, w_R_b, gyro_b, kin_w):  # pragma: no cover - compiled
    """``kin_w[0]`` = relative foot positions ``w_R_b p_b,i`` and ``kin_w[1]`` = leg velocities
    ``−w_R_b (ṗ_b,i + ω_b × p_b,i)``, (4, 3) each."""
    wx, wy, wz = gyro_b[0], gyro_b[1], gyro_b[2]
    for i in range(4):
        px, py, pz = p_b[i, 0], p_b[i, 1], p_b[i, 2]
        ux = pdot_b[i, 0] + (wy * pz - wz * py)
        uy = pdot_b[i, 1] + (wz * px - wx * pz)
        uz = pdot_b[i, 2] + (wx * py - wy * px)
        for r in range(3):
            kin_w[0, i, r] = w_R_b[r, 0] * px + w_R_b[r, 1] * py + w_R_b[r, 2] * pz
            kin_w[1, i, r] = -(w_R_b[r, 0] * ux + w_R_b[r, 1] * uy + w_R_b[r, 2] * uz)


@nb.njit(cache=True)
def _predict(s, P, a_w, Q, q_scale, dt):  # pragma: no cover - compiled
    """``r ← r + v ΔT``, ``v ← v + a_w ΔT``; ``P ← F P Fᵀ + Q ∘ q_scale q_scaleᵀ``."""
    for r in range(3):
        s[r] += dt * s[3 + r]
    for r in range(3):
        s[3 + r] += dt * a_w[r]
    for r in range(3):  # F P: rows of r += ΔT rows of v
        for j in range(_NX):
            P[r, j] += dt * P[3 + r, j]
    for i in range(_NX):  # (F P) Fᵀ: columns of r += ΔT columns of v
        for r in range(3):
            P[i, r] += dt * P[i, 3 + r]
    for i in range(_NX):
        for j in range(_NX):
            P[i, j] += Q[i, j] * (q_scale[i] * q_scale[j])


@nb.njit(cache=True)
def _update(s, P, z, rows, m, R, r_scale, mats, vecs):  # pragma: no cover - compiled
    """Joseph-form update with the rows ``rows[:m]`` of ``z`` (28,), ``H`` and ``R`` (28, 28)
    (times ``r_scale r_scaleᵀ``). Returns False, with ``s`` and ``P`` unchanged, when the
    innovation covariance is not positive definite. Products run over H's non-zeros; the
    transposes (``Kᵀ``, ``(K R)ᵀ``, ``Aᵀ``) are kept so that every inner loop is contiguous."""
    HP, S, L, KRt = mats[_HP], mats[_S], mats[_L], mats[_KRT]
    At, T, APA, KRK = mats[_AT], mats[_T], mats[_APA], mats[_KRK]
    y, ds = vecs[_Y], vecs[_DS]
    # H P (m, 18)
    for a in range(m):
        ra = rows[a]
        for j in range(_NX):
            HP[a, j] = 0.0
        for t in range(2):
            k, h = _H_COLS[ra, t], _H_VALS[ra, t]
            for j in range(_NX):
                HP[a, j] += h * P[k, j]
    # S = H P Hᵀ + R (scaled; its lower triangle), innovation y = z − H s
    for a in range(m):
        ra = rows[a]
        for b in range(a + 1):
            rb = rows[b]
            acc = 0.0
            for t in range(2):
                acc += HP[a, _H_COLS[rb, t]] * _H_VALS[rb, t]
            S[a, b] = acc + R[ra, rb] * (r_scale[ra] * r_scale[rb])
        acc = 0.0
        for t in range(2):
            acc += _H_VALS[ra, t] * s[_H_COLS[ra, t]]
        y[a] = z[ra] - acc
    if not cholesky(S[:m, :m], L[:m, :m]):
        return False
    # K = P Hᵀ S⁻¹ (18, m), kept as Kᵀ = S⁻¹ H P: solved in place of H P
    Kt = HP[:m]
    cholesky_solve(L[:m, :m], Kt)
    # s ← s + K y
    for i in range(_NX):
        ds[i] = 0.0
    for a in range(m):
        for i in range(_NX):
            ds[i] += Kt[a, i] * y[a]
    for i in range(_NX):
        s[i] += ds[i]
    # Aᵀ = (I − K H)ᵀ and (K R)ᵀ
    for j in range(_NX):
        for i in range(_NX):
            At[j, i] = 0.0
    for b in range(m):
        for i in range(_NX):
            KRt[b, i] = 0.0
    for a in range(m):
        ra = rows[a]
        for t in range(2):
            j, h = _H_COLS[ra, t], _H_VALS[ra, t]
            for i in range(_NX):
                At[j, i] += Kt[a, i] * h
        for b in range(m):
            rv = R[ra, rows[b]]
            if rv != 0.0:
                rv *= r_scale[ra] * r_scale[rows[b]]
                for i in range(_NX):
                    KRt[b, i] += Kt[a, i] * rv
    for j in range(_NX):
        for i in range(_NX):
            At[j, i] = (1.0 if i == j else 0.0) - At[j, i]
    # Joseph form: P ← A P Aᵀ + K R Kᵀ (its upper triangle, mirrored)
    for i in range(_NX):
        for j in range(_NX):
            T[i, j] = 0.0
        for k in range(_NX):
            aik = At[k, i]
            for j in range(_NX):
                T[i, j] += aik * P[k, j]
    for i in range(_NX):
        for j in range(i, _NX):
            APA[i, j] = 0.0
            KRK[i, j] = 0.0
        for k in range(_NX):
            tik = T[i, k]
            for j in range(i, _NX):
                APA[i, j] += tik * At[k, j]
        for b in range(m):
            kri = KRt[b, i]
            for j in range(i, _NX):
                KRK[i, j] += kri * Kt[b, j]
    for i in range(_NX):
        for j in range(i, _NX):
            v = APA[i, j] + KRK[i, j]
            P[i, j] = v
            P[j, i] = v
    return True


@nb.njit(cache=True)
def _gate_slips(s, P, Q, R, trust, mask, kin_w, r_scale, q_scale, prm):  # pragma: no cover
    """The slip gate, after the prediction: a leg in contact (``trust`` > 0, its rows in
    ``mask``) whose odometry velocity (x, y) lies further than ``prm[_SLIP]`` (squared
    Mahalanobis distance, covariance ``P_v + R_v`` at the leg's scale) from the predicted one is
    taken as out of contact for this tick: its rows get the swing scale and its foot the swing
    process noise (the foot may move). Off when ``prm[_SLIP]`` <= 0. Returns the legs gated."""
    gate, q_swing, r_swing = prm[_SLIP], prm[_Q_SWING], prm[_R_SWING]
    if gate <= 0.0:
        return 0
    n = 0
    for i in range(4):
        a = 12 + 3 * i
        if trust[i] <= 0.0 or not mask[a]:
            continue
        k2 = r_scale[a] * r_scale[a]
        s00 = P[3, 3] + R[a, a] * k2
        s01 = P[3, 4] + R[a, a + 1] * k2
        s11 = P[4, 4] + R[a + 1, a + 1] * k2
        det = s00 * s11 - s01 * s01
        if not det > 0.0:
            continue
        dx, dy = kin_w[1, i, 0] - s[3], kin_w[1, i, 1] - s[4]
        if (s11 * dx * dx - 2.0 * s01 * dx * dy + s00 * dy * dy) / det <= gate:
            continue
        n += 1
        r_sw = np.sqrt(r_swing)
        for r in range(3):
            r_scale[3 * i + r] = r_sw
            r_scale[12 + 3 * i + r] = r_sw
        r_scale[24 + i] = r_sw
        f = 6 + 3 * i
        for r in range(3):
            for c in range(3):
                P[f + r, f + c] += Q[f + r, f + c] * (q_swing - q_scale[f + r] * q_scale[f + c])
    return n


@nb.njit(cache=True)
def _tick(s, P, initialised, aligned, fk_ok, euler, gyro, accel, contact, p_b, pdot_b, held,
          w_R_b, legs, feet, base_mask, Q, R, prm, z, mask, rows, mats, vecs, kin_w, x,
          cov):  # fmt: skip  # pragma: no cover - compiled
    """One tick in place, after the kinematics (``p_b``, ``pdot_b`` (4, 3) of the reading, or
    of the stand pose and zero when ``fk_ok`` is False): the IMU's screening, the legs' trust,
    then the first tick's initialisation or predict and update, then the output ``x`` (12,) and
    ``cov``'s (r, v) blocks. ``held`` (2, 3): θ and the gyro rate last taken; ``legs`` (2, 4):
    each leg's clipped reference contact and time since touchdown; ``feet`` (2, 4): foot radii
    and foot-height measurements. ``z``, ``mask`` (28,) are written when the update runs.
    Returns (rejection bits, legs left out as absurd, stance legs gated as slipping)."""
    dt, q_swing, r_swing = prm[_DT], prm[_Q_SWING], prm[_R_SWING]
    v_lim, h_lim = prm[_V_LIM], prm[_H_LIM]
    theta, gyro_b, in_contact = held[0], held[1], legs[0]
    foot_radius, foot_z, trust = feet[0], feet[1], vecs[_TRUST]
    bits = _screen_imu(euler, gyro, accel, prm, theta, w_R_b, gyro_b, vecs[_A_W])
    _trust(contact, in_contact, legs[1], initialised, prm, trust)
    _legs_world(p_b, pdot_b, w_R_b, gyro_b, kin_w)
    n_bad, n_slip = 0, 0
    if not initialised:
        if not aligned:  # height over the stance feet (all four if none is in stance)
            n, acc = 0, 0.0
            for j in range(4):
                if in_contact[j] > 0.5:
                    acc += foot_radius[j] - kin_w[0, j, 2]
                    n += 1
            if n == 0:
                for j in range(4):
                    acc += foot_radius[j] - kin_w[0, j, 2]
                n = 4
            s[2] = acc / n
        for j in range(4):
            for r in range(3):
                s[6 + 3 * j + r] = s[r] + kin_w[0, j, r]
    else:
        s_saved, P_saved = vecs[_S_SAVED], mats[_P_SAVED]
        for i in range(_NX):
            s_saved[i] = s[i]
            for j in range(_NX):
                P_saved[i, j] = P[i, j]
        q_scale, r_scale = vecs[_Q_SCALE], vecs[_R_SCALE]
        for i in range(_NX):  # the feet's noise is inflated out of contact
            q_scale[i] = 1.0
            if i >= 6:
                q_scale[i] = np.sqrt(1.0 + (1.0 - trust[(i - 6) // 3]) * (q_swing - 1.0))
        _predict(s, P, vecs[_A_W], Q, q_scale, dt)
        if fk_ok:
            for a in range(_NZ):
                mask[a] = base_mask[a]
            for i in range(4):
                r_scale_i = np.sqrt(1.0 + (1.0 - trust[i]) * (r_swing - 1.0))
                good = True
                for r in range(3):
                    z[3 * i + r] = kin_w[0, i, r]
                    z[12 + 3 * i + r] = kin_w[1, i, r]
                    r_scale[3 * i + r] = r_scale_i
                    r_scale[12 + 3 * i + r] = r_scale_i
                    if not (abs(kin_w[1, i, r]) <= v_lim and abs(kin_w[0, i, r]) <= h_lim):
                        good = False
                z[24 + i] = foot_z[i]
                r_scale[24 + i] = r_scale_i
                if not good:  # the leg's rows are left out
                    n_bad += 1
                    for r in range(3):
                        mask[3 * i + r] = False
                        mask[12 + 3 * i + r] = False
                    mask[24 + i] = False
            n_slip = _gate_slips(s, P, Q, R, trust, mask, kin_w, r_scale, q_scale, prm)
            m = 0
            for a in range(_NZ):
                if mask[a]:
                    rows[m] = a
                    m += 1
            if m > 0 and not _update(s, P, z, rows, m, R, r_scale, mats, vecs):
                bits |= 8
        finite = True
        for i in range(_NX):
            if not math.isfinite(s[i]):
                finite = False
            for j in range(_NX):
                if not math.isfinite(P[i, j]):
                    finite = False
        if not finite:
            for i in range(_NX):
                s[i] = s_saved[i]
                for j in range(_NX):
                    P[i, j] = P_saved[i, j]
            bits |= 8
    for r in range(3):
        x[r] = theta[r]
        x[3 + r] = s[r]
        x[6 + r] = w_R_b[r, 0] * gyro_b[0] + w_R_b[r, 1] * gyro_b[1] + w_R_b[r, 2] * gyro_b[2]
        x[9 + r] = s[3 + r]
        for c in range(3):
            cov[3 + r, 3 + c] = P[r, c]
            cov[3 + r, 9 + c] = P[r, 3 + c]
            cov[9 + r, 3 + c] = P[3 + r, c]
            cov[9 + r, 9 + c] = P[3 + r, 3 + c]
    return bits, n_bad, n_slip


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
    slip_gate: float | None = 9.0  # squared Mahalanobis distance of a leg's velocity; None: off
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
        g = self.slip_gate
        if g is not None and not (isinstance(g, (int, float)) and np.isfinite(g) and g > 0):
            raise ValueError(
                f"LinearKFConfig.slip_gate: expected None or a positive number (a squared "
                f"Mahalanobis distance, 2 degrees of freedom), got {g!r}"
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
        foot_radius = np.array([leg.foot_radius for leg in robot.legs], dtype=float)
        self._feet = np.stack([foot_radius, c.ground_height + foot_radius])  # (2, 4)
        # The stand pose's feet (and zero rates) stand in for rejected encoder readings; read-only,
        # as the kinematics' own results are, so the kernel sees one array type.
        self._p_stand = np.array(self.kin.foot_positions(robot.stand_pose), dtype=float)
        self._zeros_43 = np.zeros((4, 3))
        for a in (self._p_stand, self._zeros_43):
            a.flags.writeable = False
        self._base_mask = np.ones(_NZ, dtype=bool)
        self._base_mask[24:] = c.foot_height_measurement
        scr = c.screening
        self._prm = np.array(
            [c.dt, c.swing_q_scale, c.swing_r_scale, c.touchdown_ramp, scr.tilt_limit,
             scr.gyro_limit, scr.accel_limit, scr.velocity_limit, scr.height_limit,
             0.0 if c.slip_gate is None else c.slip_gate]
        )  # fmt: skip
        # The compiled tick's work space, allocated once.
        self._mats = np.zeros((_N_MATS, _NZ, _NZ))
        self._vecs = np.zeros((_N_VECS, _NZ))
        self._kin_w = np.zeros((2, 4, 3))  # relative foot positions, leg velocities (world)
        self._rows = np.zeros(_NZ, dtype=np.int64)
        self.reset()

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, x0: np.ndarray | None = None) -> None:
        """Forget the past. With ``x0`` (12,) the filter starts with its r and v (e.g. aligned
        with the motion-capture frame); without it, at rest above the origin at the height the
        stance feet give. The feet are placed from the first reading."""
        c = self.config
        self.rejections = dict.fromkeys(self.rejection_reasons, 0)
        self.slip_rejections = 0  # stance legs taken out of contact by the slip gate, ticks
        self._x0 = None if x0 is None else check_state(x0)
        self._initialised = False
        self.s = np.zeros(_NX)
        if self._x0 is not None:
            self.s[0:3] = self._x0[3:6]
            self.s[3:6] = self._x0[9:12]
        self.P = np.diag(np.r_[np.full(3, c.p0_position), np.full(3, c.p0_velocity),
                               np.full(12, c.p0_foot)])  # fmt: skip
        # θ (yaw unwrapped) and the gyro rate last taken from the IMU, held over rejections.
        self._held = np.zeros((2, 3))
        self._w_R_b = np.eye(3)
        if self._x0 is not None:
            self._held[0] = self._x0[0:3]
            self._w_R_b = matrix_from_euler(self._x0[0:3])
            self._held[1] = self._w_R_b.T @ self._x0[6:9]
        self.state = np.zeros(12) if self._x0 is None else self._x0.copy()
        self.cov = np.zeros((12, 12))  # θ and ω: the fixed variances; r, v: P's, each tick
        self.cov[0:3, 0:3] = np.diag(np.asarray(c.theta_var, dtype=float))
        self.cov[6:9, 6:9] = c.omega_var * np.eye(3)
        self._set_output_cov()
        self.last_z = np.zeros(_NZ)
        self.last_mask = np.zeros(_NZ, dtype=bool)
        # Per leg: the clipped reference contact, the time since its touchdown (s; a leg in
        # contact at the start is settled).
        self._legs = np.array([np.zeros(4), np.full(4, np.inf)])

    # -- one tick -------------------------------------------------------------------------
    def step(self, reading: SensorReading, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Predict with the accelerometer, update with the leg kinematics of ``reading``;
        ``contact`` (4,) is the gait's reference contact now (``forces_w`` (12,) is checked for
        its shape only). Returns x̂ (12,)."""
        _, c = check_inputs(reading, forces_w, contact)
        scr, imu = self.config.screening, reading.imu
        q, dq = np.asarray(reading.q, dtype=float), np.asarray(reading.dq, dtype=float)
        fk_ok = _within(q, dq, scr.joint_limit, scr.joint_rate_limit)
        if fk_ok:
            p_b, pdot_b, _ = self.kin.foot_state(q, dq)
        else:
            self._reject("joints")  # no kinematic update (the stand pose places the feet)
            p_b, pdot_b = self._p_stand, self._zeros_43
        bits, n_bad, n_slip = _tick(
            self.s, self.P, self._initialised, self._x0 is not None, fk_ok,
            np.asarray(imu.euler, dtype=float), np.asarray(imu.gyro_b, dtype=float),
            np.asarray(imu.accel_b, dtype=float), c, p_b, pdot_b, self._held, self._w_R_b,
            self._legs, self._feet, self._base_mask, self.Q, self.R, self._prm,
            self.last_z, self.last_mask, self._rows, self._mats, self._vecs, self._kin_w,
            self.state, self.cov,
        )  # fmt: skip
        self._initialised = True
        if bits:
            for bit, reason in _BITS:
                if bits & bit:
                    self._reject(reason)
        if n_bad:
            self.rejections["odometry"] += int(n_bad)
        self.slip_rejections += int(n_slip)
        return self.state.copy()

    def _set_output_cov(self) -> None:
        """``cov`` (12, 12)'s (r, v) blocks from P (θ and ω keep their fixed variances)."""
        cov, P = self.cov, self.P
        cov[3:6, 3:6] = P[0:3, 0:3]
        cov[3:6, 9:12] = P[0:3, 3:6]
        cov[9:12, 3:6] = P[3:6, 0:3]
        cov[9:12, 9:12] = P[3:6, 3:6]
