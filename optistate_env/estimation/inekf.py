"""Contact-aided right-invariant EKF (after Hartley et al., IJRR 2020), for one robot.

State on SE_{2+K}(3) with K ≤ 4 feet in contact, and the IMU biases beside it::

    X = [ R  v  p  d_1 … d_K ]        R = w_R_b, v, p: trunk velocity and position (world),
        [ 0  I_{2+K}         ]        d_j: foot j's centre (world) while it is in contact
    b = (b_g, b_a)                    gyro and accelerometer biases (body frame)
    a = (e_a, ė_a)                    the AHRS's yaw error (rad) and its drift rate (rad/s)

Error (right-invariant): ``X̂ = exp(ξ) X`` with ``ξ = (ξ_R, ξ_v, ξ_p, ξ_d1, …)``, and
``ζ = b̂ − b``, ``ζ_a = â − a``. The covariance ``P`` is kept at its largest size, 29 × 29, in
the order of :data:`ERROR_STATE_NAMES` (φ, v, p, the four feet FL, FR, RL, RR, b_g, b_a, e_a,
ė_a); a foot out of the state (and ``a`` with ``ahrs_update=False``) has zero rows and columns,
and no kernel touches them.

Propagation (one tick ``ΔT``, inputs held constant over it: the mean of the bias-corrected
readings at both ends of the tick, ``ω = ω̃ − b̂_g``, ``a = ã − b̂_a``; with
``imu_trapezoid=False`` the tick's first reading alone)::

    R⁺ = R Γ₀(ω ΔT),  v⁺ = v + R Γ₁(ω ΔT) a ΔT + g ΔT,  p⁺ = p + v ΔT + R Γ₂(ω ΔT) a ΔT² + ½ g ΔT²

exact for constant body rates and specific force (``Γ₀ = Exp``, ``Γ₁`` the left Jacobian of
SO(3), ``Γ₂ = Σ φⁿ/(n+2)!``); feet do not move. The error's transition ``Φ`` is, on the
invariant part, independent of the state (the log-linear property: ``ξ_v⁺ = ξ_v + ΔT [g]ₓ ξ_R``,
``ξ_p⁺ = ξ_p + ΔT ξ_v + ½ ΔT² [g]ₓ ξ_R``, exactly, for any size of error); its bias columns
``∫₀^ΔT Φ(ΔT − s) B(X̂(s)) ds`` (``B = −Ad_X̂`` on the IMU's input channels) are integrated
along the tick by 3-point Gauss–Legendre quadrature (error ~ (|ω| ΔT)⁶). Noise
``Q = G Q_c Gᵀ ΔT`` with ``G = Ad_X̂`` on the gyro, accelerometer and foot channels (Hartley's
``Q_d ≈ Φ G Q_c Gᵀ Φᵀ ΔT`` without the O(ΔT²) ``Φ``; the accelerometer's noise is larger on the
body z axis, the feet's impacts), and the bias random walks. The AHRS's yaw error walks
(``ahrs_yaw_walk``) and grows at its rate: ``e_a⁺ = e_a + ė_a ΔT``.

Stance feet roll (``foot_rolling``): ``d_j`` is the foot sphere's centre, which a rolling sphere
carries forward by ``(R̂ ω_j) × (ρ_j e_z)`` (``ω_j`` the shank's rate: the gyro's plus the hip,
thigh and knee rates; ``ρ_j`` the foot radius); the mean of each foot in the state moves by
``foot_rolling`` times that a tick (a known input; its O(ρ |ω| ΔT) coupling to ξ_R is left out
of ``Φ``). On truth-fed 120 s flat walks the stance foot centres moved forward 7–11 mm/s, and
a least-squares fit of this model to them (seeds 0–2) gave 0.79: the default 0.8.

Correction (forward kinematics, a right-invariant observation ``Y = X⁻¹ b + V``): for each
foot in the state, ``y_j = R̂ h_j(q) − (d̂_j − p̂) = ξ_p − ξ_dj + noise``, so ``H`` is constant
(``+I`` on p, ``−I`` on d_j); noise ``R̂ (J_j σ_q² J_jᵀ + σ_fk² I) R̂ᵀ`` (encoder noise through
the leg Jacobian, and a model error). ``X̂ ← exp(−K y) X̂``, ``b̂ ← b̂ − K_b y``, and
``P ← P − K Uᵀ + E Kᵀ`` with ``U = P Hᵀ``, ``E = K S − U`` (the Joseph form for any gain).

AHRS correction (``ahrs_update``, on by default; the linear KF takes its whole orientation from
the same sensor): the AHRS orientation ``R_m = R_e R`` errs in the world frame (white tilt, a
drifting yaw ``e_a``), so ``y_a = Log(R̂ R_mᵀ Rz(ê_a)) = ξ_R + ζ_a e_z − n``: ``H`` is constant
(``+I`` on φ, ``+e_z`` on ζ_a), noise ``diag(σ_tilt², σ_tilt², σ_yaw²)``; stacked with the feet
in one update. The yaw is then a fusion of the gyro's (its bias unobservable) and the AHRS's
(its drift modelled, prior ``ahrs_yaw_drift``), with a covariance that keeps growing as both
drift. With ``x0``, ``ê_a`` starts at the first reading's yaw against ``x0``'s.

Contacts (the gait's reference contact, (4,) 0/1): a foot joins the state once its leg has been
in reference contact for ``touchdown_delay`` s (the simulated foot lands after the plan says and
rebounds off the soft contact; see :mod:`~optistate_env.estimation.linear_kf`), at
``d = p̂ + R̂ h(q)``, its error rows copied from p's plus the kinematic noise (so ``ξ_d = ξ_p``);
it leaves the state (its rows and columns dropped: marginalised) when its reference contact
ends. Legs in contact at the first tick join at once.

Output in the 12-state layout (DESIGN §3): θ = the ZYX Euler angles of R̂ (yaw unwrapped
continuously), r = p̂, ω = R̂ (ω̃ − b̂_g) with the latest gyro reading, v = v̂. :attr:`cov`
``= T P Tᵀ + diag(0, 0, σ_ω² I, 0)`` with the first-order map ``T`` of the errors::

    δθ = E(θ) ξ_R                   (E: Euler rates from world angular velocity)
    δr = ξ_p − [p̂]ₓ ξ_R,   δv = ξ_v − [v̂]ₓ ξ_R,   δω = −[ω̂]ₓ ξ_R − R̂ ζ_g (+ the reading's noise)

Without the AHRS update roll and pitch are observed through gravity and the stance feet, yaw
and horizontal position not at all. The MPC forces are not used.

Screening (counted in :attr:`rejections`): an AHRS orientation that is non-finite or tilted
beyond ``tilt_limit`` skips the AHRS correction (``orientation``); a non-finite or out-of-range
gyro or accelerometer
reading (:class:`~optistate_env.estimation.base.ScreeningConfig`) is replaced by the last valid
one; rejected encoder readings skip the correction and the touchdowns of that tick; a leg whose
kinematics are non-finite or absurd (``|R̂ h| >`` ``height_limit``) is left out (``odometry``);
a tick whose result is not finite is rolled back (``numerical``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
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
from optistate_env.rotations import (
    euler_matrix_kernel,
    matrix_euler_kernel,
    matrix_from_euler,
    wrap_angle_kernel,
)

if TYPE_CHECKING:  # either loader's robot: the estimators read the same fields of both
    from optistate_env.robots import Robot, RobotModel

__all__ = [
    "ERROR_STATE_NAMES",
    "InEKF",
    "InEKFConfig",
    "propagate",
    "sek3_adjoint",
    "sek3_exp",
    "sek3_log",
    "so3_gammas",
]

_XYZ = ("x", "y", "z")
ERROR_STATE_NAMES: tuple[str, ...] = (
    *(f"xi_R_{a}" for a in _XYZ),
    *(f"xi_v_{a}" for a in _XYZ),
    *(f"xi_p_{a}" for a in _XYZ),
    *(f"xi_d_{leg}_{a}" for leg in LEG_NAMES for a in _XYZ),
    *(f"b_g_{a}" for a in _XYZ),
    *(f"b_a_{a}" for a in _XYZ),
    "ahrs_yaw",
    "ahrs_yaw_rate",
)
# φ (0:3), v (3:6), p (6:9), d_j (9+3j : 12+3j), b_g (21:24), b_a (24:27), the AHRS's yaw error
# and its rate (27, 28)
N_ERR = 29
_BG, _BA, _EA, _ER = 21, 24, 27, 28
# settings in the compiled kernels' ``prm`` beyond the noise figures (InEKF.__init__)
_P_AHRS, _P_TILT2, _P_YAW2, _P_YAW_WALK, _P_TILT_LIM = 13, 14, 15, 16, 17
_GRAVITY = 9.81
# Gauss–Legendre, 3 nodes on [−1, 1]
_GL_X = (-math.sqrt(0.6), 0.0, math.sqrt(0.6))
_GL_W = (5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0)


# -- SO(3) / SE_K(3) ----------------------------------------------------------------------------
@nb.njit(cache=True)
def _gammas(w0, w1, w2, G0, G1, G2):  # pragma: no cover - compiled
    """``Γ₀ = Exp(φ)``, ``Γ₁ = Σ φⁿ/(n+1)!`` (the left Jacobian), ``Γ₂ = Σ φⁿ/(n+2)!`` of
    ``φ = (w0, w1, w2)`` into (3, 3) ``G0``, ``G1``, ``G2`` (series below 1e-2 rad)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-4:
        s = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        a1 = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
        a2 = 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0
        a3 = 1.0 / 24.0 - th2 / 720.0 + th2 * th2 / 40320.0
    else:
        th = math.sqrt(th2)
        sn, cs = math.sin(th), math.cos(th)
        s = sn / th
        a1 = (1.0 - cs) / th2
        a2 = (th - sn) / (th2 * th)
        a3 = (th2 + 2.0 * cs - 2.0) / (2.0 * th2 * th2)
    # W = [φ]ₓ, W² = φφᵀ − θ² I
    W = ((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0))
    ww = (w0, w1, w2)
    for r in range(3):
        for c in range(3):
            W2 = ww[r] * ww[c] - (th2 if r == c else 0.0)
            e = 1.0 if r == c else 0.0
            G0[r, c] = e + s * W[r][c] + a1 * W2
            G1[r, c] = e + a1 * W[r][c] + a2 * W2
            G2[r, c] = 0.5 * e + a2 * W[r][c] + a3 * W2


def so3_gammas(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Γ₀, Γ₁, Γ₂) (3, 3) each of the rotation vector ``phi`` (3,): ``Exp(φ)``,
    ``Σ [φ]ₓⁿ/(n+1)!`` and ``Σ [φ]ₓⁿ/(n+2)!``."""
    G0, G1, G2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    w = np.asarray(phi, dtype=float)
    _gammas(w[0], w[1], w[2], G0, G1, G2)
    return G0, G1, G2


def sek3_exp(xi: np.ndarray) -> np.ndarray:
    """``ξ = (φ, ρ_1, …, ρ_K)`` (3 + 3K,) -> the (3 + K, 3 + K) element
    ``[[Exp(φ), Γ₁(φ) ρ_1 … Γ₁(φ) ρ_K], [0, I_K]]`` of SE_K(3)."""
    xi = np.asarray(xi, dtype=float)
    k = (xi.size - 3) // 3
    if xi.shape != (3 + 3 * k,) or k < 1:
        raise ValueError(f"xi: expected shape (3 + 3K,) with K >= 1, got {xi.shape}")
    G0, G1, _ = so3_gammas(xi[:3])
    X = np.eye(3 + k)
    X[:3, :3] = G0
    X[:3, 3:] = G1 @ xi[3:].reshape(k, 3).T
    return X


def sek3_log(X: np.ndarray) -> np.ndarray:
    """The inverse of :func:`sek3_exp` (rotation angle below π)."""
    X = np.asarray(X, dtype=float)
    R = X[:3, :3]
    c = float(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    phi = 0.5 * v * (1.0 if th < 1e-8 else th / math.sin(th))
    _, G1, _ = so3_gammas(phi)
    rho = np.linalg.solve(G1, X[:3, 3:])
    return np.concatenate([phi, rho.T.ravel()])


def sek3_adjoint(X: np.ndarray) -> np.ndarray:
    """(3 + 3K, 3 + 3K) ``Ad_X`` with ``X exp(ξ) X⁻¹ = exp(Ad_X ξ)``: rows
    ``[R, 0, …]`` and ``[[x_i]ₓ R, …, R (column i), …]``."""
    X = np.asarray(X, dtype=float)
    k = X.shape[0] - 3
    R = X[:3, :3]
    Ad = np.zeros((3 + 3 * k, 3 + 3 * k))
    Ad[:3, :3] = R
    for i in range(k):
        x = X[:3, 3 + i]
        sk = np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])
        Ad[3 + 3 * i : 6 + 3 * i, :3] = sk @ R
        Ad[3 + 3 * i : 6 + 3 * i, 3 + 3 * i : 6 + 3 * i] = R
    return Ad


# -- compiled filter core -------------------------------------------------------------------
@nb.njit(cache=True)
def _mat3(A, B, out):  # pragma: no cover - compiled
    for r in range(3):
        for c in range(3):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]


@nb.njit(cache=True)
def _skew_mat(x, M, out):  # pragma: no cover - compiled
    """``out = [x]ₓ M`` (3, 3)."""
    for c in range(3):
        m0, m1, m2 = M[0, c], M[1, c], M[2, c]
        out[0, c] = x[1] * m2 - x[2] * m1
        out[1, c] = x[2] * m0 - x[0] * m2
        out[2, c] = x[0] * m1 - x[1] * m0


@nb.njit(cache=True)
def _propagate(R, cols, in_state, w, a, dt, D):  # pragma: no cover - compiled
    """Move the mean (R (3, 3), cols (6, 3): v, p, four feet) over ``dt`` with body rate ``w``
    and specific force ``a`` (bias-corrected, (3,)), and write ``Φ − I`` into ``D`` (27, 27)."""
    g = np.array([0.0, 0.0, -_GRAVITY])
    for i in range(N_ERR):
        for j in range(N_ERR):
            D[i, j] = 0.0
    # invariant part: ξ_v += ΔT [g]ₓ ξ_R, ξ_p += ΔT ξ_v + ½ ΔT² [g]ₓ ξ_R
    gx = np.zeros((3, 3))  # [g]ₓ, g = −9.81 e_z
    gx[0, 1], gx[1, 0] = _GRAVITY, -_GRAVITY
    for r in range(3):
        for c in range(3):
            D[3 + r, c] = dt * gx[r, c]
            D[6 + r, c] = 0.5 * dt * dt * gx[r, c]
        D[6 + r, 3 + r] = dt
    D[_EA, _ER] = dt  # the AHRS's yaw error grows at its rate (used only with the update on)
    # bias columns: ∫ Φ(ΔT − s) B(s) ds along the estimated trajectory
    G0, G1, G2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    Rs, T1, T2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    vs, ps = np.empty(3), np.empty(3)
    v, p = cols[0], cols[1]
    for q in range(3):
        s = 0.5 * dt * (1.0 + _GL_X[q])
        wq = 0.5 * dt * _GL_W[q]
        tau = dt - s
        _gammas(w[0] * s, w[1] * s, w[2] * s, G0, G1, G2)
        _mat3(R, G0, Rs)
        for r in range(3):
            g1a = G1[r, 0] * a[0] + G1[r, 1] * a[1] + G1[r, 2] * a[2]
            g2a = G2[r, 0] * a[0] + G2[r, 1] * a[1] + G2[r, 2] * a[2]
            T1[r, 0] = g1a
            T2[r, 0] = g2a
        for r in range(3):
            ra1 = R[r, 0] * T1[0, 0] + R[r, 1] * T1[1, 0] + R[r, 2] * T1[2, 0]
            ra2 = R[r, 0] * T2[0, 0] + R[r, 1] * T2[1, 0] + R[r, 2] * T2[2, 0]
            vs[r] = v[r] + ra1 * s + g[r] * s
            ps[r] = p[r] + v[r] * s + ra2 * s * s + 0.5 * g[r] * s * s
        _skew_mat(vs, Rs, T1)  # [v(s)]ₓ R(s)
        _skew_mat(ps, Rs, T2)  # [p(s)]ₓ R(s)
        for r in range(3):
            for c in range(3):
                gR = gx[r, 0] * Rs[0, c] + gx[r, 1] * Rs[1, c] + gx[r, 2] * Rs[2, c]
                D[r, _BG + c] -= wq * Rs[r, c]
                D[3 + r, _BG + c] -= wq * (tau * gR + T1[r, c])
                D[6 + r, _BG + c] -= wq * (0.5 * tau * tau * gR + tau * T1[r, c] + T2[r, c])
                D[3 + r, _BA + c] -= wq * Rs[r, c]
                D[6 + r, _BA + c] -= wq * tau * Rs[r, c]
        for j in range(4):
            if in_state[j]:
                _skew_mat(cols[2 + j], Rs, T1)
                for r in range(3):
                    for c in range(3):
                        D[9 + 3 * j + r, _BG + c] -= wq * T1[r, c]
    # the mean
    _gammas(w[0] * dt, w[1] * dt, w[2] * dt, G0, G1, G2)
    g1a, g2a = np.empty(3), np.empty(3)
    for r in range(3):
        g1a[r] = G1[r, 0] * a[0] + G1[r, 1] * a[1] + G1[r, 2] * a[2]
        g2a[r] = G2[r, 0] * a[0] + G2[r, 1] * a[1] + G2[r, 2] * a[2]
    for r in range(3):
        ra1 = R[r, 0] * g1a[0] + R[r, 1] * g1a[1] + R[r, 2] * g1a[2]
        ra2 = R[r, 0] * g2a[0] + R[r, 1] * g2a[1] + R[r, 2] * g2a[2]
        p[r] += v[r] * dt + ra2 * dt * dt + 0.5 * g[r] * dt * dt
        v[r] += ra1 * dt + g[r] * dt
    _mat3(R, G0, Rs)
    for r in range(3):
        for c in range(3):
            R[r, c] = Rs[r, c]


@nb.njit(cache=True)
def _active(in_state, ahrs):  # pragma: no cover - compiled
    """The error dimensions in use: φ, v, p, the feet in the state, the biases, and with
    ``ahrs`` the AHRS's yaw error and rate."""
    n = 17 if ahrs else 15
    for j in range(4):
        if in_state[j]:
            n += 3
    idx = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(9):
        idx[m] = i
        m += 1
    for j in range(4):
        if in_state[j]:
            for r in range(3):
                idx[m] = 9 + 3 * j + r
                m += 1
    for i in range(n - m):
        idx[m] = _BG + i
        m += 1
    return idx


@nb.njit(cache=True)
def _lever_matrix(x, identity, out):  # pragma: no cover - compiled
    """Row block of ``Ad_X̂`` on the gyro channel up to ``R̂``: ``I`` (φ) or ``[x]ₓ``."""
    if identity:
        for r in range(3):
            for c in range(3):
                out[r, c] = 1.0 if r == c else 0.0
    else:
        out[0, 0], out[0, 1], out[0, 2] = 0.0, -x[2], x[1]
        out[1, 0], out[1, 1], out[1, 2] = x[2], 0.0, -x[0]
        out[2, 0], out[2, 1], out[2, 2] = -x[1], x[0], 0.0


@nb.njit(cache=True)
def _cov_propagate(P, D, R, cols, in_state, prm):  # pragma: no cover - compiled
    """``P ← (I + D) P (I + D)ᵀ + Q`` over the dimensions in use."""
    idx = _active(in_state, prm[_P_AHRS] > 0.5)
    n = idx.size
    dt = prm[0]
    # D's non-zeros, row by row (at most 12 a row: φ, v and the biases)
    nzn = np.zeros(N_ERR, dtype=np.int64)
    nzc = np.empty((N_ERR, N_ERR), dtype=np.int64)
    for a in range(n):
        i = idx[a]
        for c in range(n):
            k = idx[c]
            if D[i, k] != 0.0:
                nzc[i, nzn[i]] = k
                nzn[i] += 1
    T = np.empty((N_ERR, N_ERR))
    for a in range(n):
        i = idx[a]
        for b in range(n):
            j = idx[b]
            s = P[i, j]
            for c in range(nzn[i]):
                k = nzc[i, c]
                s += D[i, k] * P[k, j]
            T[i, j] = s
    for a in range(n):
        i = idx[a]
        for b in range(n):
            j = idx[b]
            s = T[i, j]
            for c in range(nzn[j]):
                k = nzc[j, c]
                s += T[i, k] * D[j, k]
            P[i, j] = s
    # Q = G Q_c Gᵀ ΔT: the gyro noise through Ad_X̂ (lever vectors v, p, d_j), accelerometer on
    # v, foot velocity on d_j (isotropic, so R̂ σ² R̂ᵀ = σ² I), bias random walks.
    qg = (prm[1] * dt) ** 2
    qa = (prm[2] * dt) ** 2
    qc = (prm[3] * dt) ** 2
    # blocks: 0 φ (lever: none), 1 v, 2 p, 3+j foot j
    nb_ = 3
    blocks = np.empty(7, dtype=np.int64)
    blocks[0], blocks[1], blocks[2] = 0, 3, 6
    lever = np.zeros((7, 3))
    lever[1] = cols[0]
    lever[2] = cols[1]
    for j in range(4):
        if in_state[j]:
            blocks[nb_] = 9 + 3 * j
            lever[nb_] = cols[2 + j]
            nb_ += 1
    Xa = np.empty((3, 3))
    Xb = np.empty((3, 3))
    for A in range(nb_):
        _lever_matrix(lever[A], A == 0, Xa)
        for B in range(A, nb_):
            _lever_matrix(lever[B], B == 0, Xb)
            ia, ib = blocks[A], blocks[B]
            for r in range(3):
                for c in range(3):
                    y = qg * (Xa[r, 0] * Xb[c, 0] + Xa[r, 1] * Xb[c, 1] + Xa[r, 2] * Xb[c, 2])
                    P[ia + r, ib + c] += y
                    if B != A:
                        P[ib + c, ia + r] += y
    # accelerometer: R̂ diag(σ², σ², σ_z²) R̂ᵀ ΔT² = σ² ΔT² I + (σ_z² − σ²) ΔT² r₃ r₃ᵀ
    qz = (prm[12] * dt) ** 2 - qa
    for r in range(3):
        P[3 + r, 3 + r] += qa
        for c in range(3):
            P[3 + r, 3 + c] += qz * R[r, 2] * R[c, 2]
        P[_BG + r, _BG + r] += prm[4] ** 2 * dt
        P[_BA + r, _BA + r] += prm[5] ** 2 * dt
    P[_EA, _EA] += prm[_P_YAW_WALK] ** 2 * dt
    for j in range(4):
        if in_state[j]:
            for r in range(3):
                P[9 + 3 * j + r, 9 + 3 * j + r] += qc
    for a in range(n):
        i = idx[a]
        for b in range(a + 1, n):
            j = idx[b]
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s


@nb.njit(cache=True)
def _kin_noise(R, J, sq2, sf2, out):  # pragma: no cover - compiled
    """``out = R (J σ_q² Jᵀ + σ_fk² I) Rᵀ`` (3, 3), world frame."""
    RJ = np.empty((3, 3))
    _mat3(R, J, RJ)
    for r in range(3):
        for c in range(3):
            out[r, c] = sq2 * (RJ[r, 0] * RJ[c, 0] + RJ[r, 1] * RJ[c, 1] + RJ[r, 2] * RJ[c, 2])
        out[r, r] += sf2


@nb.njit(cache=True)
def _so3_log(M, out):  # pragma: no cover - compiled
    """``out`` (3,) = the rotation vector of ``M`` (3, 3) (angle below π)."""
    c = 0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0)
    c = min(max(c, -1.0), 1.0)
    th = math.acos(c)
    f = 0.5 if th < 1e-8 else 0.5 * th / math.sin(th)
    out[0] = f * (M[2, 1] - M[1, 2])
    out[1] = f * (M[0, 2] - M[2, 0])
    out[2] = f * (M[1, 0] - M[0, 1])


@nb.njit(cache=True)
def _ahrs_innovation(R, Rm, yaw_err, out):  # pragma: no cover - compiled
    """``out`` (3,) = ``Log(R̂ R_mᵀ Rz(ê_a))``, the AHRS orientation ``R_m`` (3, 3) against
    the estimate ``R̂`` with the AHRS's yaw error ``ê_a`` taken out: ``≈ ξ_R + ζ_a e_z − n``."""
    cy, sy = math.cos(yaw_err), math.sin(yaw_err)
    M = np.empty((3, 3))
    for r in range(3):
        # (R̂ R_mᵀ)[r, :] then times Rz(ê_a) on the right
        m0 = R[r, 0] * Rm[0, 0] + R[r, 1] * Rm[0, 1] + R[r, 2] * Rm[0, 2]
        m1 = R[r, 0] * Rm[1, 0] + R[r, 1] * Rm[1, 1] + R[r, 2] * Rm[1, 2]
        m2 = R[r, 0] * Rm[2, 0] + R[r, 1] * Rm[2, 1] + R[r, 2] * Rm[2, 2]
        M[r, 0] = m0 * cy + m1 * sy
        M[r, 1] = -m0 * sy + m1 * cy
        M[r, 2] = m2
    _so3_log(M, out)


@nb.njit(cache=True)
def _correct(R, cols, bias, ahrs, P, in_state, meas, h, J, prm, Rm, use_ahrs):  # pragma: no cover
    """The forward-kinematics correction with the feet ``meas`` (4,) (those in the state), and
    with ``use_ahrs`` the AHRS orientation ``Rm`` (3, 3), in one update."""
    m = 0
    feet = np.empty(4, dtype=np.int64)
    for j in range(4):
        if meas[j]:
            feet[m] = j
            m += 1
    if m == 0 and not use_ahrs:
        return True
    na = 3 * m  # the AHRS rows follow the feet's
    nz = na + (3 if use_ahrs else 0)
    idx = _active(in_state, prm[_P_AHRS] > 0.5)
    n = idx.size
    # innovation y_j = R̂ h_j − (d̂_j − p̂), its noise, U = P Hᵀ (H: +I on p, −I on d_j)
    y = np.empty(nz)
    Nj = np.empty((3, 3))
    S = np.zeros((nz, nz))
    U = np.zeros((N_ERR, nz))
    for f in range(m):
        j = feet[f]
        for r in range(3):
            rh = R[r, 0] * h[j, 0] + R[r, 1] * h[j, 1] + R[r, 2] * h[j, 2]
            y[3 * f + r] = rh - (cols[2 + j, r] - cols[1, r])
        _kin_noise(R, J[j], prm[6] ** 2, prm[7] ** 2, Nj)
        for r in range(3):
            for c in range(3):
                S[3 * f + r, 3 * f + c] = Nj[r, c]
        for a in range(n):
            i = idx[a]
            for r in range(3):
                U[i, 3 * f + r] = P[i, 6 + r] - P[i, 9 + 3 * j + r]
    if use_ahrs:  # y_a = Log(R̂ R_mᵀ Rz(ê_a)) ≈ ξ_R + ζ_a e_z − n (H: +I on φ, +e_z on ζ_a)
        ya = np.empty(3)
        _ahrs_innovation(R, Rm, ahrs[0], ya)
        for r in range(3):
            y[na + r] = ya[r]
            S[na + r, na + r] = prm[_P_YAW2] if r == 2 else prm[_P_TILT2]
        for a in range(n):
            i = idx[a]
            for r in range(3):
                U[i, na + r] = P[i, r]
            U[i, na + 2] += P[i, _EA]
    for f in range(m):
        j = feet[f]
        for r in range(3):
            for c in range(nz):
                S[3 * f + r, c] += U[6 + r, c] - U[9 + 3 * j + r, c]
    if use_ahrs:
        for r in range(3):
            for c in range(nz):
                S[na + r, c] += U[r, c]
        for c in range(nz):
            S[na + 2, c] += U[_EA, c]
    # Cholesky S = L Lᵀ, K = U S⁻¹
    L = np.zeros((nz, nz))
    for a in range(nz):
        for b in range(a + 1):
            s = 0.5 * (S[a, b] + S[b, a])
            for k in range(b):
                s -= L[a, k] * L[b, k]
            if a == b:
                if not s > 0.0:
                    return False
                L[a, a] = math.sqrt(s)
            else:
                L[a, b] = s / L[b, b]
    K = np.zeros((N_ERR, nz))
    col = np.empty(nz)
    for t in range(n):
        i = idx[t]
        for a in range(nz):
            s = U[i, a]
            for k in range(a):
                s -= L[a, k] * col[k]
            col[a] = s / L[a, a]
        for a in range(nz - 1, -1, -1):
            s = col[a]
            for k in range(a + 1, nz):
                s -= L[k, a] * col[k]
            col[a] = s / L[a, a]
        for a in range(nz):
            K[i, a] = col[a]
    # ξ̂ = K y; X̂ ← exp(−ξ̂) X̂, b̂ ← b̂ − ξ̂_b, ê_a ← ê_a − ξ̂_a
    dx = np.zeros(N_ERR)
    for t in range(n):
        i = idx[t]
        s = 0.0
        for a in range(nz):
            s += K[i, a] * y[a]
        dx[i] = -s
    G0, G1, G2 = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    _gammas(dx[0], dx[1], dx[2], G0, G1, G2)
    Rn = np.empty((3, 3))
    _mat3(G0, R, Rn)
    for r in range(3):
        for c in range(3):
            R[r, c] = Rn[r, c]
    for k in range(6):
        if k >= 2 and not in_state[k - 2]:
            continue
        x0, x1, x2 = cols[k, 0], cols[k, 1], cols[k, 2]
        o = 3 * k + 3
        for r in range(3):
            cols[k, r] = (
                G0[r, 0] * x0 + G0[r, 1] * x1 + G0[r, 2] * x2
                + G1[r, 0] * dx[o] + G1[r, 1] * dx[o + 1] + G1[r, 2] * dx[o + 2]
            )  # fmt: skip
    for k in range(6):
        bias[k] += dx[_BG + k]
    ahrs[0] += dx[_EA]
    ahrs[1] += dx[_ER]
    # P ← P − K Uᵀ + E Kᵀ, E = K S − U
    E = np.zeros((N_ERR, nz))
    for t in range(n):
        i = idx[t]
        for b in range(nz):
            s = -U[i, b]
            for a in range(nz):
                s += K[i, a] * S[a, b]
            E[i, b] = s
    for t in range(n):
        i = idx[t]
        for u in range(t, n):
            j = idx[u]
            s = P[i, j]
            for a in range(nz):
                s += E[i, a] * K[j, a] - K[i, a] * U[j, a]
            P[i, j] = s
            P[j, i] = s
    return True


@nb.njit(cache=True)
def _add_foot(R, cols, P, in_state, j, h, J, prm):  # pragma: no cover - compiled
    """Foot ``j`` joins at ``d = p̂ + R̂ h``; its error rows copy p's, plus the kinematic noise."""
    for r in range(3):
        cols[2 + j, r] = cols[1, r] + R[r, 0] * h[0] + R[r, 1] * h[1] + R[r, 2] * h[2]
    in_state[j] = True
    idx = _active(in_state, prm[_P_AHRS] > 0.5)
    o = 9 + 3 * j
    for t in range(idx.size):
        i = idx[t]
        for r in range(3):
            P[o + r, i] = P[6 + r, i]
            P[i, o + r] = P[i, 6 + r]
    for r in range(3):
        for c in range(3):
            P[o + r, o + c] = P[6 + r, 6 + c]
    Nj = np.empty((3, 3))
    _kin_noise(R, J, prm[6] ** 2, prm[7] ** 2, Nj)
    for r in range(3):
        for c in range(3):
            P[o + r, o + c] += Nj[r, c]


@nb.njit(cache=True)
def _drop_foot(P, in_state, j):  # pragma: no cover - compiled
    in_state[j] = False
    o = 9 + 3 * j
    for r in range(3):
        for i in range(N_ERR):
            P[o + r, i] = 0.0
            P[i, o + r] = 0.0


@nb.njit(cache=True)
def _output(R, cols, bias, P, gyro, prev_yaw, omega_var, x, cov):  # pragma: no cover
    """The 12-state estimate ``x`` and its covariance ``cov`` (module docstring's map ``T``)."""
    th = np.empty(3)
    matrix_euler_kernel(R, th)
    th[2] = prev_yaw + wrap_angle_kernel(th[2] - prev_yaw)
    wb = np.empty(3)
    for r in range(3):
        wb[r] = gyro[r] - bias[r]
    ww = np.empty(3)
    for r in range(3):
        ww[r] = R[r, 0] * wb[0] + R[r, 1] * wb[1] + R[r, 2] * wb[2]
    for r in range(3):
        x[r] = th[r]
        x[3 + r] = cols[1, r]
        x[6 + r] = ww[r]
        x[9 + r] = cols[0, r]
    # T (12, 27): at most 6 non-zeros a row
    cp, sp = math.cos(th[1]), math.sin(th[1])
    cy, sy = math.cos(th[2]), math.sin(th[2])
    Tc = np.zeros((12, 6), dtype=np.int64)  # columns of the non-zeros, and their values
    Tv = np.zeros((12, 6))
    # δθ = E ξ_R
    Tv[0, 0], Tv[0, 1] = cy / cp, sy / cp
    Tv[1, 0], Tv[1, 1] = -sy, cy
    Tv[2, 0], Tv[2, 1], Tv[2, 2] = cy * sp / cp, sy * sp / cp, 1.0
    for r in range(3):
        for c in range(3):
            Tc[r, c] = c
    # δr = ξ_p − [p̂]ₓ ξ_R, δω = −[ω̂]ₓ ξ_R − R̂ ζ_g, δv = ξ_v − [v̂]ₓ ξ_R
    sk = np.empty((3, 3))
    for blk in range(3):
        if blk == 0:
            u, other = cols[1], 6
        elif blk == 1:
            u, other = ww, _BG
        else:
            u, other = cols[0], 3
        _lever_matrix(u, False, sk)
        row0 = 3 + 3 * blk
        for r in range(3):
            for c in range(3):
                Tc[row0 + r, c] = c
                Tv[row0 + r, c] = -sk[r, c]
                Tc[row0 + r, 3 + c] = other + c
                if blk == 1:
                    Tv[row0 + r, 3 + c] = -R[r, c]
                else:
                    Tv[row0 + r, 3 + c] = 1.0 if r == c else 0.0
    TP = np.zeros((12, N_ERR))
    for r in range(12):
        for a in range(6):
            t = Tv[r, a]
            if t != 0.0:
                k = Tc[r, a]
                for j in range(N_ERR):
                    TP[r, j] += t * P[k, j]
    for r in range(12):
        for s in range(r, 12):
            acc = 0.0
            for a in range(6):
                t = Tv[s, a]
                if t != 0.0:
                    acc += TP[r, Tc[s, a]] * t
            cov[r, s] = acc
            cov[s, r] = acc
    for r in range(3):
        cov[6 + r, 6 + r] += omega_var
    return th[2]


@nb.njit(cache=True)
def _screen(gyro, accel, q, dq, lim, prev, now):  # pragma: no cover - compiled
    """``now`` (6,) = ``prev`` with the gyro and accelerometer readings that are finite and in
    range (``lim``: gyro, accel, joint angle, joint rate limits); returns the rejections as bits
    (1 gyro, 2 accelerometer, 4 encoders). NaN fails every comparison."""
    bad = 0
    for r in range(6):
        now[r] = prev[r]
    ok_g = True
    ok_a = True
    for r in range(3):
        if not abs(gyro[r]) <= lim[0]:
            ok_g = False
        if not abs(accel[r]) <= lim[1]:
            ok_a = False
    if ok_g:
        for r in range(3):
            now[r] = gyro[r]
    else:
        bad |= 1
    if ok_a:
        for r in range(3):
            now[3 + r] = accel[r]
    else:
        bad |= 2
    for i in range(q.size):
        if not (abs(q[i]) <= lim[2] and abs(dq[i]) <= lim[3]):
            bad |= 4
            break
    return bad


@nb.njit(cache=True)
def _roll_feet(R, cols, in_state, w, q, dq, legs, dt):  # pragma: no cover - compiled
    """Move the feet in the state as spheres rolling on level ground: ``d_j += (R̂ ω_j) ×
    (ρ_j e_z) ΔT`` with ``ω_j = ω + q̇_hip a_hip + (q̇_thigh + q̇_knee) Rot(a_hip, q_hip)
    a_thigh`` the shank's body-frame rate (``legs`` (4, 7): ``ρ`` scaled by ``foot_rolling``,
    the hip axis and the thigh axis at zero hip angle, base frame; knee ∥ thigh)."""
    for j in range(4):
        if not in_state[j] or legs[j, 0] == 0.0:
            continue
        k0, k1, k2 = legs[j, 1], legs[j, 2], legs[j, 3]
        v0, v1, v2 = legs[j, 4], legs[j, 5], legs[j, 6]
        th = q[3 * j]
        c, sn = math.cos(th), math.sin(th)
        kv = k0 * v0 + k1 * v1 + k2 * v2
        a0 = v0 * c + (k1 * v2 - k2 * v1) * sn + k0 * kv * (1.0 - c)
        a1 = v1 * c + (k2 * v0 - k0 * v2) * sn + k1 * kv * (1.0 - c)
        a2 = v2 * c + (k0 * v1 - k1 * v0) * sn + k2 * kv * (1.0 - c)
        qh, qk = dq[3 * j], dq[3 * j + 1] + dq[3 * j + 2]
        o0 = w[0] + qh * k0 + qk * a0
        o1 = w[1] + qh * k1 + qk * a1
        o2 = w[2] + qh * k2 + qk * a2
        ox = R[0, 0] * o0 + R[0, 1] * o1 + R[0, 2] * o2
        oy = R[1, 0] * o0 + R[1, 1] * o1 + R[1, 2] * o2
        # (ω_w) × (ρ e_z) = ρ (ω_y, −ω_x, 0)
        cols[2 + j, 0] += legs[j, 0] * oy * dt
        cols[2 + j, 1] -= legs[j, 0] * ox * dt


@nb.njit(cache=True)
def _tick(R, cols, bias, ahrs, P, in_state, since_td, prev_c, imu_prev, imu_now, euler,
          do_prop, contact, fk_ok, h, J, q, dq, legs, prm, x, cov,
          prev_yaw):  # fmt: skip  # pragma: no cover
    """One filter tick (touchdown timers, propagation, contact changes, correction, output), in
    place; returns (the new yaw, legs left out as absurd, whether the tick was numerically
    sound, whether the AHRS reading ``euler`` (3,) was refused). A tick that is not sound is
    rolled back."""
    R0, c0, b0, a0, P0 = R.copy(), cols.copy(), bias.copy(), ahrs.copy(), P.copy()
    s0 = in_state.copy()
    dt, delay, trap, hlim = prm[0], prm[8], prm[9], prm[10]
    for j in range(4):  # a reference touchdown restarts the leg's timer (not at the first tick)
        st = contact[j] > 0.5  # NaN reads as swing
        if do_prop and st and not prev_c[j]:
            since_td[j] = 0.0
        prev_c[j] = st
    ok = True
    if do_prop:
        w = np.empty(3)
        a = np.empty(3)
        for r in range(3):
            if trap > 0.5:
                w[r] = 0.5 * (imu_prev[r] + imu_now[r]) - bias[r]
                a[r] = 0.5 * (imu_prev[3 + r] + imu_now[3 + r]) - bias[3 + r]
            else:
                w[r] = imu_prev[r] - bias[r]
                a[r] = imu_prev[3 + r] - bias[3 + r]
        D = np.empty((N_ERR, N_ERR))
        _propagate(R, cols, in_state, w, a, dt, D)
        _cov_propagate(P, D, R, cols, in_state, prm)
        if fk_ok:
            _roll_feet(R, cols, in_state, w, q, dq, legs, dt)
        ahrs[0] += ahrs[1] * dt
    # the AHRS orientation, where it is finite and its tilt in range
    use_ahrs = False
    ahrs_bad = False
    Rm = np.empty((3, 3))
    if prm[_P_AHRS] > 0.5:
        tl = prm[_P_TILT_LIM]
        if abs(euler[0]) <= tl and abs(euler[1]) <= tl and abs(euler[2]) < np.inf:
            euler_matrix_kernel(euler[0], euler[1], euler[2], Rm)
            use_ahrs = True
        else:
            ahrs_bad = True
    # contacts: which legs are usable this tick
    usable = np.zeros(4, dtype=np.bool_)
    n_bad = 0
    for j in range(4):
        if fk_ok:
            good = True
            for r in range(3):
                rh = R[r, 0] * h[j, 0] + R[r, 1] * h[j, 1] + R[r, 2] * h[j, 2]
                if not abs(rh) <= hlim:
                    good = False
                for c in range(3):
                    if not math.isfinite(J[j, r, c]):
                        good = False
            usable[j] = good
            in_c = contact[j] > 0.5
            if in_c and not good:
                n_bad += 1
    meas = np.zeros(4, dtype=np.bool_)
    for j in range(4):
        in_c = contact[j] > 0.5
        if in_state[j] and not in_c:
            _drop_foot(P, in_state, j)
        elif in_state[j]:
            meas[j] = usable[j]
        elif in_c and usable[j] and since_td[j] >= delay - 1e-9:
            _add_foot(R, cols, P, in_state, j, h[j], J[j], prm)
    ok = _correct(R, cols, bias, ahrs, P, in_state, meas, h, J, prm, Rm, use_ahrs)
    if ok:
        for k in range(6):
            for r in range(3):
                if not math.isfinite(cols[k, r]):
                    ok = False
        if not (math.isfinite(ahrs[0]) and math.isfinite(ahrs[1])):
            ok = False
        for i in range(N_ERR):
            for j in range(N_ERR):
                if not math.isfinite(P[i, j]):
                    ok = False
    if not ok:
        R[:] = R0
        cols[:] = c0
        bias[:] = b0
        ahrs[:] = a0
        P[:] = P0
        in_state[:] = s0
    yaw = _output(R, cols, bias, P, imu_now, prev_yaw, prm[11], x, cov)
    for j in range(4):
        since_td[j] += dt
    return yaw, n_bad, ok, ahrs_bad


def propagate(
    R: np.ndarray,
    cols: np.ndarray,
    gyro_b: np.ndarray,
    accel_b: np.ndarray,
    dt: float,
    in_state: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One noise-free propagation of the mean, outside the filter (tests, docs).

    Args:
        R: (3, 3) ``w_R_b``; cols: (6, 3) v, p and the four feet (world); gyro_b, accel_b:
            (3,) bias-corrected body rate (rad/s) and specific force (m/s²); dt: s;
            in_state: (4,) bool, the feet in the state (default none).

    Returns:
        R⁺ (3, 3), cols⁺ (6, 3) and the error transition ``Φ`` (27, 27).
    """
    R = np.array(R, dtype=float)
    cols = np.array(cols, dtype=float)
    s = np.zeros(4, dtype=bool) if in_state is None else np.asarray(in_state, dtype=bool)
    D = np.empty((N_ERR, N_ERR))
    w = np.array(gyro_b, dtype=float)
    a = np.array(accel_b, dtype=float)
    _propagate(R, cols, s, w, a, float(dt), D)
    return R, cols, np.eye(N_ERR) + D


# -- the estimator --------------------------------------------------------------------------
@dataclass(frozen=True)
class InEKFConfig:
    """Settings of :class:`InEKF`. Noise figures are standard deviations; "per tick" figures
    ``σ`` give the tick's increment a variance ``(σ ΔT)²`` (the reading stands for the tick's mean
    rate), the walks ``σ² ΔT``.

    The defaults start from :class:`~optistate_env.sim.sensors.IMUConfig` and
    :class:`~optistate_env.sim.sensors.EncoderConfig`; the per-tick figures and the initial
    accelerometer-bias spread were measured on recorded trots, where one reading stands for a
    whole tick (``docs/estimation.md``: how, and the NEES they give).
    """

    dt: float = 0.005  # s, one estimator tick
    gyro_noise: float = 0.006  # rad/s per tick (sensor: 0.004 a reading, 1 kHz)
    # m/s² per tick, body x and y (sensor: 0.04; measured per tick 0.08-0.16, docs/estimation.md).
    # 0.15 until issue 19's landing damping stilled the stance feet: with it the test's mean NEES
    # fell to 7.85, below its band (cautious); 0.08 with kinematics_noise 1e-3 gives 11.75
    accel_noise: float = 0.08
    accel_noise_z: float = 1.1  # m/s² per tick, body z (one reading stands for 5 ms of impacts)
    contact_noise: float = 0.03  # m/s, foot velocity in contact (the foot sphere rolls, slips)
    # rad/s/√s; the sensor's is 2e-4. The filter's gyro bias is observed through the stance
    # feet (the body turns against a foot held still), which scrub and roll as the robot turns:
    # trusted at the sensor's walk, the yaw-rate bias locked onto them (its σ shrank to 1.1e-3
    # rad/s against the 1.5e-3 of gyro + AHRS alone) and the heading drifted. Chosen on flat 120 s
    # walks, seeds 10-29 (not the leaderboard's): mean drift 1.71 % at 2e-4, 1.41 at 1e-3, 1.23
    # at 2e-3, 1.19 at 3e-3, 1.27 at 5e-3 (docs/estimation.md)
    gyro_bias_walk: float = 3e-3
    accel_bias_walk: float = 2e-3  # m/s²/√s (sensor)
    encoder_noise: float = 5e-4  # rad (sensor), through the leg Jacobian
    # m, foot position model error (2e-3 until issue 19; on truth-fed 60 s walks, four terrains,
    # seeds 200-201: velocity RMSE 0.027, 0.026 -> 0.024, 0.022 m/s, drift 2.19 -> 1.88 %)
    kinematics_noise: float = 1e-3
    omega_noise: float = 0.004  # rad/s, one gyro reading's white noise (the ω output's own)
    touchdown_delay: float = 0.12  # s of reference contact before a foot joins the state
    imu_trapezoid: bool = True  # propagate with the mean of both ends' readings
    foot_rolling: float = 0.8  # of a rolling sphere's motion the stance feet make (fitted)
    ahrs_update: bool = True  # correct with the AHRS orientation (docs/estimation.md: why)
    ahrs_tilt_noise: float = 0.002  # rad, white roll/pitch error of the AHRS (sensor)
    ahrs_yaw_noise: float = 5e-4  # rad, white yaw error of one AHRS reading
    ahrs_yaw_walk: float = 1e-3  # rad/√s, random walk of the AHRS's yaw error (sensor)
    ahrs_yaw_drift: float = 2e-3  # rad/s, std of the AHRS's yaw drift rate (sensor)
    p0_rotation: float = 1e-6  # rad², initial variance of roll, pitch, yaw (x0 given)
    p0_velocity: float = 1e-4  # (m/s)², of v (x0 given)
    p0_position: float = 1e-6  # m², of p (x0 given)
    p0_gyro_bias: float = 0.002**2  # (rad/s)², the sensor's initial bias spread
    p0_accel_bias: float = 0.05**2  # (m/s²)² (sensor: 0.02², see docs/estimation.md)
    p0_unaligned: tuple[float, float, float] = (1e-4, 1e-2, 1e-4)  # R, v, p variances, no x0
    screening: ScreeningConfig = field(default_factory=ScreeningConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, (int, float)) and 1e-4 <= self.dt <= 0.1):
            raise ValueError(f"InEKFConfig.dt: expected a number in [1e-4, 0.1] s, got {self.dt!r}")
        for f in fields(self):
            if f.name in ("dt", "imu_trapezoid", "ahrs_update", "p0_unaligned", "screening"):
                continue
            v = getattr(self, f.name)
            zero_ok = f.name in ("touchdown_delay", "foot_rolling")
            if not (
                isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 or (zero_ok and v == 0))
            ):
                kind = "non-negative" if zero_ok else "positive"
                raise ValueError(f"InEKFConfig.{f.name}: expected a {kind} number, got {v!r}")
        pu = np.asarray(self.p0_unaligned, dtype=float)
        if pu.shape != (3,) or not np.all(np.isfinite(pu)) or np.any(pu <= 0):
            raise ValueError("InEKFConfig.p0_unaligned: expected 3 positive numbers")
        if not isinstance(self.screening, ScreeningConfig):
            raise ValueError("InEKFConfig.screening: expected a ScreeningConfig")


class InEKF(Estimator):
    """The contact-aided right-invariant EKF (module docstring) for one robot.

    Args:
        robot: the robot model (foot kinematics and foot radii come from its MJCF).
        config: filter settings.

    After :meth:`step`: ``state`` (12,), ``cov`` (12, 12), ``R`` (3, 3), ``cols`` (6, 3)
    (v, p and the feet, world frame), ``bias`` (6,) (b_g, b_a), ``ahrs`` (2,) (the AHRS's yaw
    error, rad, and its rate, rad/s), ``P`` (29, 29) (the error
    covariance, :data:`ERROR_STATE_NAMES`), ``in_state`` (4,) (the feet in the state),
    ``rejections`` (per reason).
    """

    name = "inekf"
    rejection_reasons = ("orientation", "gyro", "accel", "joints", "odometry", "numerical")

    def __init__(self, robot: Robot | RobotModel, config: InEKFConfig | None = None) -> None:
        super().__init__()
        if config is not None and not isinstance(config, InEKFConfig):
            raise ValueError(f"config: expected an InEKFConfig, got {type(config).__name__}")
        self.robot = robot
        self.kin = robot.kinematics
        self.config = c = config or InEKFConfig()
        self._foot_radius = np.array([leg.foot_radius for leg in robot.legs], dtype=float)
        self._p_stand = np.array(self.kin.foot_positions(robot.stand_pose))
        self._J_stand = np.array(self.kin.jacobians(robot.stand_pose))
        axes = np.asarray(self.kin.joint_axes(np.zeros(12)))  # (12, 3), base frame
        self._legs = np.zeros((4, 7))  # rolling radius, hip axis, thigh axis (_roll_feet)
        self._legs[:, 0] = c.foot_rolling * self._foot_radius
        self._legs[:, 1:4], self._legs[:, 4:7] = axes[0::3], axes[1::3]
        self._prm = np.array(
            [c.dt, c.gyro_noise, c.accel_noise, c.contact_noise, c.gyro_bias_walk,
             c.accel_bias_walk, c.encoder_noise, c.kinematics_noise, c.touchdown_delay,
             1.0 if c.imu_trapezoid else 0.0, c.screening.height_limit, c.omega_noise**2,
             c.accel_noise_z, 1.0 if c.ahrs_update else 0.0, c.ahrs_tilt_noise**2,
             c.ahrs_yaw_noise**2, c.ahrs_yaw_walk, c.screening.tilt_limit]
        )  # fmt: skip
        scr = c.screening
        self._limits = np.array(
            [scr.gyro_limit, scr.accel_limit, scr.joint_limit, scr.joint_rate_limit]
        )
        self.reset()

    def reset(self, x0: np.ndarray | None = None) -> None:
        """Forget the past. With ``x0`` (12,) the filter starts at its orientation, position and
        velocity; without it, at the AHRS orientation, at rest above the origin at the height
        the stance feet give. Biases start at zero; the feet join from the first reading."""
        c = self.config
        self.rejections = dict.fromkeys(self.rejection_reasons, 0)
        self._x0 = None if x0 is None else check_state(x0)
        self._initialised = False
        self.R = np.eye(3)
        self.cols = np.zeros((6, 3))
        self.bias = np.zeros(6)
        self.P = np.zeros((N_ERR, N_ERR))
        if self._x0 is not None:
            self.R = matrix_from_euler(self._x0[0:3])
            self.cols[0] = self._x0[9:12]
            self.cols[1] = self._x0[3:6]
            pr, pv, pp = c.p0_rotation, c.p0_velocity, c.p0_position
        else:
            pr, pv, pp = c.p0_unaligned
        self.P[0:9, 0:9] = np.diag(np.r_[np.full(3, pr), np.full(3, pv), np.full(3, pp)])
        self.P[_BG:_BA, _BG:_BA] = c.p0_gyro_bias * np.eye(3)
        self.P[_BA:_EA, _BA:_EA] = c.p0_accel_bias * np.eye(3)
        self.ahrs = np.zeros(2)  # the AHRS's yaw error (rad) and its rate (rad/s)
        if c.ahrs_update:
            self.P[_EA, _EA] = c.ahrs_yaw_noise**2
            self.P[_ER, _ER] = c.ahrs_yaw_drift**2
        self.in_state = np.zeros(4, dtype=bool)
        self._since_td = np.full(4, np.inf)  # s; a leg in contact at the start is settled
        self._prev_c = np.zeros(4, dtype=bool)
        self._imu_prev = np.zeros(6)
        self._imu_now = np.zeros(6)
        if self._x0 is not None:
            self._imu_now[0:3] = self.R.T @ self._x0[6:9]
            self._imu_now[3:6] = self.R.T @ np.array([0.0, 0.0, _GRAVITY])
        self.state = np.zeros(12) if self._x0 is None else self._x0.copy()
        self._yaw = float(self.state[2])
        self.cov = np.zeros((12, 12))

    def step(self, reading: SensorReading, forces_w: np.ndarray, contact: np.ndarray) -> np.ndarray:
        """Propagate with the IMU over the last tick, update the feet in contact (``contact``
        (4,), the gait's reference contact now), correct with the leg kinematics of ``reading``.
        ``forces_w`` (12,) is checked for its shape only. Returns x̂ (12,)."""
        _, c = check_inputs(reading, forces_w, contact)
        imu = reading.imu
        q = np.asarray(reading.q, dtype=float)
        dq = np.asarray(reading.dq, dtype=float)
        prev, now = self._imu_now, np.empty(6)
        bad = _screen(np.asarray(imu.gyro_b, dtype=float), np.asarray(imu.accel_b, dtype=float),
                      q, dq, self._limits, prev, now)  # fmt: skip
        if bad:
            for bit, reason in ((1, "gyro"), (2, "accel"), (4, "joints")):
                if bad & bit:
                    self._reject(reason)  # the last valid IMU reading is held
        fk_ok = not bad & 4
        if fk_ok:
            p_b, _, J = self.kin.foot_state(q, dq)
        else:
            p_b, J = self._p_stand, self._J_stand
        if not self._initialised:
            self._initialise(reading, p_b, c)
            prev = now
        self._yaw, n_bad, ok, ahrs_bad = _tick(
            self.R, self.cols, self.bias, self.ahrs, self.P, self.in_state, self._since_td,
            self._prev_c, prev, now, np.asarray(imu.euler, dtype=float), self._initialised, c,
            fk_ok, p_b, J, q, dq, self._legs, self._prm, self.state, self.cov, self._yaw,
        )  # fmt: skip
        self._initialised = True
        self._imu_now = now
        if ahrs_bad:
            self._reject("orientation")
        if n_bad:
            self.rejections["odometry"] += int(n_bad)
        if not ok:
            self._reject("numerical")
        return self.state.copy()

    def _initialise(self, reading: SensorReading, p_b: np.ndarray, c: np.ndarray) -> None:
        """The first reading. Without ``x0``: the AHRS orientation (if valid), height over the
        stance feet. With ``x0`` and the AHRS update: the AHRS's yaw error starts at the
        reading's yaw against ``x0``'s (the AHRS's heading need not share ``x0``'s frame)."""
        euler = np.asarray(reading.imu.euler, dtype=float)
        scr = self.config.screening
        valid = bool(np.abs(euler[:2]).max() <= scr.tilt_limit and np.isfinite(euler[2]))
        if self._x0 is not None:
            if valid and self.config.ahrs_update:
                y = np.empty(3)
                _ahrs_innovation(self.R, matrix_from_euler(euler), 0.0, y)
                self.ahrs[0] = -y[2]  # ≈ the reading's yaw − x0's
                self.P[_EA, _EA] += self.P[2, 2]
                self.P[_EA, 2] = self.P[2, _EA] = -self.P[2, 2]
            return
        if valid:
            self.R = matrix_from_euler(euler)
            self._yaw = float(euler[2])
        elif not self.config.ahrs_update:  # with it, the tick counts the refusal
            self._reject("orientation")
        stance = c > 0.5
        if not stance.any():
            stance = np.ones(4, dtype=bool)
        rel = np.asarray(p_b) @ self.R.T
        self.cols[1, 2] = float(np.mean(self._foot_radius[stance] - rel[stance, 2]))
