"""Compiled kernels of the OptiState Kalman filter (paper §II-C, §II-D), single and batched.

State ``x = [θ, r, ω, v]`` (12,), DESIGN §3. Prediction (the single-rigid-body model driven by the
MPC's ground-reaction forces)::

    x⁺ = (I₁₂ + A ΔT) x + B ΔT f + g ΔT,      P⁺ = F P Fᵀ + Q,   F = I₁₂ + A ΔT

with ``A[0:3, 6:9] = w_R_bᵀ`` and ``A[3:6, 9:12] = I₃`` (all other blocks zero, so ``A² = 0`` and
``F = expm(A ΔT)`` exactly) and ``B[6:9, 3i:3i+3] = Î⁻¹ [l_i]ₓ``, ``B[9:12, 3i:3i+3] = I₃ / m``.
Update with ``z = [θ_imu, r_z, ω_imu, v_odom]`` (10,), ``H`` selecting all of ``x`` but
``r_x, r_y``, in Joseph form. Rows of ``z`` can be masked out (rejected or unavailable).

The kernels are plain loops compiled by numba (12×12 matrices are far too small for BLAS calls
to pay off); :func:`predict`/:func:`update` work in place on one filter, :func:`step_batch`
(predict then update) on ``(B, …)`` stacks in parallel. :func:`cholesky` and
:func:`cholesky_solve` are the update's SPD solve, shared with the other filters' kernels.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from optistate_env.rotations import euler_matrix_kernel

__all__ = [
    "MEAS_TO_STATE",
    "cholesky",
    "cholesky_solve",
    "predict",
    "predict_body",
    "step_batch",
    "transition_matrix",
    "update",
]

# z index -> x index: θ(0..2), r_z(5), ω(6..8), v(9..11).
MEAS_TO_STATE = np.array([0, 1, 2, 5, 6, 7, 8, 9, 10, 11], dtype=np.int64)
_GRAVITY = 9.81


def transition_matrix(w_R_b: np.ndarray, dt: float) -> np.ndarray:
    """``F = I₁₂ + A ΔT`` (12, 12) for the body-to-world rotation ``w_R_b`` (3, 3)."""
    F = np.eye(12)
    F[0:3, 6:9] = dt * np.asarray(w_R_b).T
    F[3:6, 9:12] = dt * np.eye(3)
    return F


@nb.njit(cache=True, fastmath=False)
def _predict(x, P, Rt, Iinv_w, lever_w, f_w, inv_mass, dt, Q):  # pragma: no cover - compiled
    # Angular acceleration Î⁻¹ Σ l_i × f_i and linear Σ f_i / m − g.
    tq0 = 0.0
    tq1 = 0.0
    tq2 = 0.0
    fs0 = 0.0
    fs1 = 0.0
    fs2 = 0.0
    for i in range(4):
        lx, ly, lz = lever_w[i, 0], lever_w[i, 1], lever_w[i, 2]
        fx, fy, fz = f_w[3 * i], f_w[3 * i + 1], f_w[3 * i + 2]
        tq0 += ly * fz - lz * fy
        tq1 += lz * fx - lx * fz
        tq2 += lx * fy - ly * fx
        fs0 += fx
        fs1 += fy
        fs2 += fz
    w0, w1, w2 = x[6], x[7], x[8]
    for a in range(3):
        x[a] += dt * (Rt[a, 0] * w0 + Rt[a, 1] * w1 + Rt[a, 2] * w2)
        x[3 + a] += dt * x[9 + a]
        x[6 + a] += dt * (Iinv_w[a, 0] * tq0 + Iinv_w[a, 1] * tq1 + Iinv_w[a, 2] * tq2)
    x[9] += dt * fs0 * inv_mass
    x[10] += dt * fs1 * inv_mass
    x[11] += dt * (fs2 * inv_mass - _GRAVITY)
    # P <- F P Fᵀ + Q, with F = I + ΔT A: only rows/columns 0..5 change.
    # T = F P (rows 0..2 += dt Rt P[6:9], rows 3..5 += dt P[9:12]).
    T = P.copy()
    for a in range(3):
        for j in range(12):
            T[a, j] += dt * (Rt[a, 0] * P[6, j] + Rt[a, 1] * P[7, j] + Rt[a, 2] * P[8, j])
            T[3 + a, j] += dt * P[9 + a, j]
    # P = T Fᵀ (columns 0..2 += dt T[:, 6:9] Rtᵀ, columns 3..5 += dt T[:, 9:12]).
    for i in range(12):
        for j in range(12):
            P[i, j] = T[i, j]
        for a in range(3):
            P[i, a] += dt * (Rt[a, 0] * T[i, 6] + Rt[a, 1] * T[i, 7] + Rt[a, 2] * T[i, 8])
            P[i, 3 + a] += dt * T[i, 9 + a]
    for i in range(12):
        for j in range(i, 12):
            s = 0.5 * (P[i, j] + P[j, i]) + Q[i, j]
            P[i, j] = s
            P[j, i] = s


@nb.njit(cache=True, fastmath=False)
def cholesky(S, L):  # pragma: no cover - compiled
    """``S = L Lᵀ`` for a symmetric positive definite ``S`` (m, m): writes the lower triangle of
    ``L`` (m, m) (reads ``S``'s lower triangle only, leaves ``L``'s upper one as it was).
    Returns False, with ``L`` incomplete, at a pivot that is not positive."""
    m = S.shape[0]
    for a in range(m):
        for b in range(a + 1):
            s = S[a, b]
            for k in range(b):
                s -= L[a, k] * L[b, k]
            if a == b:
                if s <= 0.0:
                    return False
                L[a, a] = np.sqrt(s)
            else:
                L[a, b] = s / L[b, b]
    return True


@nb.njit(cache=True, fastmath=False)
def cholesky_solve(L, B):  # pragma: no cover - compiled
    """``B ← S⁻¹ B`` in place (``B``: (m, n), n right-hand sides), with ``L`` the factor
    :func:`cholesky` wrote for ``S``: forward substitution with ``L``, then back substitution
    with ``Lᵀ``, row by row (each element's arithmetic is the one-column solve's, in the same
    order; the inner loops run along the rows)."""
    m, n = B.shape
    for a in range(m):
        for k in range(a):
            lak = L[a, k]
            for i in range(n):
                B[a, i] -= lak * B[k, i]
        laa = L[a, a]
        for i in range(n):
            B[a, i] /= laa
    for a in range(m - 1, -1, -1):
        for k in range(a + 1, m):
            lka = L[k, a]
            for i in range(n):
                B[a, i] -= lka * B[k, i]
        laa = L[a, a]
        for i in range(n):
            B[a, i] /= laa


@nb.njit(cache=True, fastmath=False)
def _update(x, P, z, mask, Rm, meas_to_state):  # pragma: no cover - compiled
    """Joseph-form update on the rows of z where mask is True; returns the rows used."""
    idx = np.empty(10, dtype=np.int64)  # measurement rows used
    m = 0
    for r in range(10):
        if mask[r]:
            idx[m] = r
            m += 1
    if m == 0:
        return 0
    sx = np.empty(m, dtype=np.int64)
    for a in range(m):
        sx[a] = meas_to_state[idx[a]]
    # S = H P Hᵀ + R, PHt = P Hᵀ (12, m), innovation y.
    S = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            S[a, b] = P[sx[a], sx[b]] + Rm[idx[a], idx[b]]
    y = np.empty(m)
    for a in range(m):
        y[a] = z[idx[a]] - x[sx[a]]
    # Cholesky S = L Lᵀ (S is SPD: P is SPD, R is SPD).
    L = np.zeros((m, m))
    if not cholesky(S, L):
        return -1
    # K = P Hᵀ S⁻¹: solve S Kᵀ = H P for its 12 columns.
    Kt = np.empty((m, 12))
    for a in range(m):
        for i in range(12):
            Kt[a, i] = P[sx[a], i]
    cholesky_solve(L, Kt)
    K = np.empty((12, m))
    for i in range(12):
        for a in range(m):
            K[i, a] = Kt[a, i]
    for i in range(12):
        s = 0.0
        for a in range(m):
            s += K[i, a] * y[a]
        x[i] += s
    # Joseph form: P = (I − K H) P (I − K H)ᵀ + K R Kᵀ.
    IKH = np.eye(12)
    for i in range(12):
        for a in range(m):
            IKH[i, sx[a]] -= K[i, a]
    T = np.zeros((12, 12))
    for i in range(12):
        for k in range(12):
            c = IKH[i, k]
            if c != 0.0:
                for j in range(12):
                    T[i, j] += c * P[k, j]
    KR = np.zeros((12, m))
    for i in range(12):
        for b in range(m):
            s = 0.0
            for a in range(m):
                s += K[i, a] * Rm[idx[a], idx[b]]
            KR[i, b] = s
    for i in range(12):
        for j in range(i, 12):
            s = 0.0
            for k in range(12):
                s += T[i, k] * IKH[j, k]
            for b in range(m):
                s += KR[i, b] * K[j, b]
            P[i, j] = s
            P[j, i] = s
    return m


@nb.njit(cache=True, fastmath=False)
def _predict_body(x, P, I_b_inv, feet_b, com_b, f_w, inv_mass, dt, Q):  # pragma: no cover
    """:func:`_predict` with its linearisation built here from the estimate's own angles:
    ``w_R_b = R(θ̂)``, ``Î⁻¹ = w_R_b I_b⁻¹ w_R_bᵀ``, lever arms ``w_R_b (p_i − c_b)``."""
    R = np.empty((3, 3))
    euler_matrix_kernel(x[0], x[1], x[2], R)
    Rt = np.ascontiguousarray(R.T)
    RI = R @ I_b_inv
    Iinv_w = RI @ Rt
    lever = np.empty((4, 3))
    for i in range(4):
        d0, d1, d2 = feet_b[i, 0] - com_b[0], feet_b[i, 1] - com_b[1], feet_b[i, 2] - com_b[2]
        for r in range(3):
            lever[i, r] = R[r, 0] * d0 + R[r, 1] * d1 + R[r, 2] * d2
    _predict(x, P, Rt, Iinv_w, lever, f_w, inv_mass, dt, Q)


def predict_body(
    x: np.ndarray,
    P: np.ndarray,
    inertia_b_inv: np.ndarray,
    feet_b: np.ndarray,
    com_b: np.ndarray,
    f_w: np.ndarray,
    mass: float,
    dt: float,
    Q: np.ndarray,
) -> None:
    """:func:`predict` linearised about the estimate itself (what the filter does each tick):
    ``w_R_b = R(x̂[0:3])``, ``Î⁻¹ = w_R_b I_b⁻¹ w_R_bᵀ`` and lever arms ``w_R_b (p_i − c_b)``
    from the body-frame inverse inertia (3, 3), feet (4, 3) and CoM (3,)."""
    _predict_body(x, P, inertia_b_inv, feet_b, com_b, f_w, 1.0 / mass, dt, Q)


def predict(
    x: np.ndarray,
    P: np.ndarray,
    w_R_b: np.ndarray,
    Iinv_w: np.ndarray,
    lever_w: np.ndarray,
    f_w: np.ndarray,
    mass: float,
    dt: float,
    Q: np.ndarray,
) -> None:
    """Predict one step in place.

    Args:
        x, P: (12,), (12, 12) float64, updated in place.
        w_R_b: (3, 3) body-to-world rotation the filter linearises about (``A``'s ``w_R_bᵀ``).
        Iinv_w: (3, 3) inverse world-frame inertia ``Î⁻¹``.
        lever_w: (4, 3) CoM-to-foot vectors in world coordinates.
        f_w: (12,) ground-reaction forces on the robot, world frame, legs stacked.
        mass: kg; dt: s; Q: (12, 12) process noise.
    """
    _predict(x, P, np.ascontiguousarray(w_R_b.T), Iinv_w, lever_w, f_w, 1.0 / mass, dt, Q)


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, mask: np.ndarray, R: np.ndarray) -> int:
    """Joseph-form update in place with ``z`` (10,) on the rows where ``mask`` (10,) is True.

    Returns the number of rows used, or −1 if the innovation covariance was not positive
    definite (the update is then skipped and x, P are unchanged).
    """
    return int(_update(x, P, z, mask, R, MEAS_TO_STATE))


@nb.njit(cache=True, parallel=True)
def _step_batch(x, P, Rt, Iinv_w, lever_w, f_w, inv_mass, dt, Q, z, mask, Rm, mts, used):
    for b in nb.prange(x.shape[0]):  # pragma: no cover
        _predict(x[b], P[b], Rt[b], Iinv_w[b], lever_w[b], f_w[b], inv_mass, dt, Q)
        used[b] = _update(x[b], P[b], z[b], mask[b], Rm, mts)


def step_batch(x, P, w_R_b, Iinv_w, lever_w, f_w, mass, dt, Q, z, mask, R) -> np.ndarray:
    """Predict then update ``B`` filters in one parallel pass; returns rows used (B,)."""
    Rt = np.ascontiguousarray(np.swapaxes(w_R_b, 1, 2))
    used = np.empty(x.shape[0], dtype=np.int64)
    _step_batch(x, P, Rt, Iinv_w, lever_w, f_w, 1.0 / mass, dt, Q, z, mask, R, MEAS_TO_STATE, used)
    return used
