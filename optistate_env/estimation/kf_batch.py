"""A batch of OptiState Kalman filters stored as structure of arrays (:mod:`.kf_core`'s maths).

:func:`kf_core.step_batch` runs the single-filter kernels once per filter; each works on 12×12
matrices, far too small for the compiler to use the vector units. :class:`BatchKF` turns the
loops inside out: the filters are stored in chunks of :data:`CHUNK` with the filter (the "lane")
index last and contiguous, the states as ``(n_chunks, 12·CHUNK)`` and the upper triangles of the
covariances packed as ``(n_chunks, 78·CHUNK)``, so that every arithmetic statement of the
filter is a loop over ``CHUNK`` lanes that numba/LLVM turns into SIMD instructions; the chunks
are shared out over the numba threads.

Every filter does the same work. Measurement rows that are masked out get a zero innovation, a
zero column of ``U = P Hᵀ`` and an identity block (no cross terms) in ``S = H P Hᵀ + R``, so
they enter the inversion of ``S`` only through exact zeros and ones: the gain ``K`` has
exactly-zero columns for them and its other columns are those of the reduced problem that
:func:`kf_core.update` solves (to rounding). A filter with every row masked is left as
predicted (0 rows used). ``S⁻¹`` comes from sweeping ``S``'s pivots (Gauss-Jordan on a
symmetric matrix, in 2×2 blocks); a non-positive pivot means ``S`` is not positive definite,
and that filter's update is skipped (−1 rows used), as in :func:`kf_core.update`.

The Joseph-form covariance update is evaluated through the algebraic expansion ::

    (I − K H) P (I − K H)ᵀ + K R Kᵀ = P − K Uᵀ − U Kᵀ + K S Kᵀ = P − K Uᵀ + E Kᵀ,
    U = P Hᵀ,   S = H P Hᵀ + R,   E = K S − U,

an identity for *any* gain ``K`` (not only the optimal ``U S⁻¹``, for which ``E = 0``): ``E`` is
formed from the computed ``K``, so the result is the Joseph form of the gain actually used.
Only the upper triangle is computed. Results agree with :mod:`kf_core` to rounding (the
vectorised kernel contracts multiply-adds into FMAs and sums in a different order).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from optistate_env.estimation.kf_core import MEAS_TO_STATE

__all__ = ["CHUNK", "BatchKF"]

CHUNK = 32
"""Filters per chunk: the length of every vectorised loop (a multiple of the SIMD width). A
chunk's scratch, about 7 kB per lane (230 kB), stays in a core's L2 cache."""

_NX = 12
_NZ = 10
_NP = _NX * (_NX + 1) // 2  # packed upper triangle of P
# Packed row of P[i, j] = P[j, i] (for the accessors).
_PIDX = np.array(
    [
        [min(i, j) * (2 * _NX - 1 - min(i, j)) // 2 + max(i, j) for j in range(_NX)]
        for i in range(_NX)
    ]
)
_GRAVITY = 9.81

# Row k = 3a + j of Rt = w_R_bᵀ is element (j, a) of w_R_b, flattened: 3j + a.
_RT_SRC = np.array([3 * (k % 3) + k // 3 for k in range(9)], dtype=np.int64)

# FMA contraction only: no reassociation, so sums are evaluated in the order written.
_FASTMATH = {"contract"}


@nb.njit(inline="always")
def _meas_state(a):  # pragma: no cover - compiled
    """State index of measurement row ``a``: kf_core.MEAS_TO_STATE, as arithmetic the compiler
    can see is non-negative (a table look-up would turn the lane loops into gathers)."""
    return a + 2 * (a >= 3)


@nb.njit(inline="always")
def _packed(i, j):  # pragma: no cover - compiled
    """Row of ``P[i, j]``, ``i ≤ j``, in the packed upper triangle (row-major)."""
    return i * (2 * _NX - 1 - i) // 2 + j


assert all(a + 2 * (a >= 3) == MEAS_TO_STATE[a] for a in range(_NZ))


@nb.njit(cache=True, fastmath=_FASTMATH)
def _chunk_step(x, P, used, b0, nb_, Rw, Iw, lw, fw, zw, mw, inv_mass, dt, Qs, Rs, w):
    """Predict + update the ``C = CHUNK`` filters of one chunk in place: ``x`` (12 C,) and the
    packed ``P`` (78 C,), flat with the lane index last (``x[i]`` of lane ``c`` at ``i C + c``).

    Filters ``b0 … b0 + nb_ − 1`` of the (B, ·) inputs fill lanes ``0 … nb_ − 1``; other lanes
    are padding (finite, never read back). ``Qs``, ``Rs``: symmetric noise matrices. ``w``: the
    scratch arrays, flat in the same way (``M[r, c]`` at ``r C + c``, ``r`` row-major over M's
    other indices).

    Written for the loop vectoriser: each ``for c in range(C)`` loop is to become SIMD code, so
    its offsets are compile-time constants or plain arithmetic on loop counters (provably
    non-negative: no index wrap-around per lane), it stores to few arrays, and its body is
    made large by small fixed inner loops (the compiler unrolls those; a lane loop with a tiny
    body would be unrolled outright instead of vectorised).
    """
    C = CHUNK
    NX = _NX
    NZ = _NZ
    Rt, Ii, lev, frc, zz, mk, y, Pf, T6, U, S, A, row, col, K, E, ok = w

    # ---- gather the (B, ·) inputs into lanes; unpack P into the full Pf[i, j] ----
    for c in range(nb_):
        b = b0 + c
        for k in range(9):
            Rt[k * C + c] = Rw[b, _RT_SRC[k]]
            Ii[k * C + c] = Iw[b, k]
        for k in range(NX):
            lev[k * C + c] = lw[b, k]
            frc[k * C + c] = fw[b, k]
        for a in range(NZ):
            zz[a * C + c] = zw[b, a]
            mk[a * C + c] = 1.0 if mw[b, a] else 0.0
    for c in range(nb_, C):  # padding: no rotation, inertia, force or measurement
        for k in range(9):
            Rt[k * C + c] = 0.0
            Ii[k * C + c] = 0.0
        for k in range(NX):
            lev[k * C + c] = 0.0
            frc[k * C + c] = 0.0
        for a in range(NZ):
            zz[a * C + c] = 0.0
            mk[a * C + c] = 0.0
    for i in range(NX):
        for c in range(C):
            for j in range(NX):
                Pf[(i * NX + j) * C + c] = P[_packed(min(i, j), max(i, j)) * C + c]

    # ---- x <- (I + A ΔT) x + B ΔT f + g ΔT ----
    for c in range(C):
        tq0 = 0.0
        tq1 = 0.0
        tq2 = 0.0
        fs0 = 0.0
        fs1 = 0.0
        fs2 = 0.0
        for i in range(4):
            lx = lev[(3 * i) * C + c]
            ly = lev[(3 * i + 1) * C + c]
            lz = lev[(3 * i + 2) * C + c]
            fx = frc[(3 * i) * C + c]
            fy = frc[(3 * i + 1) * C + c]
            fz = frc[(3 * i + 2) * C + c]
            tq0 += ly * fz - lz * fy
            tq1 += lz * fx - lx * fz
            tq2 += lx * fy - ly * fx
            fs0 += fx
            fs1 += fy
            fs2 += fz
        w0 = x[6 * C + c]
        w1 = x[7 * C + c]
        w2 = x[8 * C + c]
        for a in range(3):
            x[a * C + c] += dt * (
                Rt[(3 * a) * C + c] * w0
                + Rt[(3 * a + 1) * C + c] * w1
                + Rt[(3 * a + 2) * C + c] * w2
            )
            x[(3 + a) * C + c] += dt * x[(9 + a) * C + c]
            x[(6 + a) * C + c] += dt * (
                Ii[(3 * a) * C + c] * tq0
                + Ii[(3 * a + 1) * C + c] * tq1
                + Ii[(3 * a + 2) * C + c] * tq2
            )
        x[9 * C + c] += dt * fs0 * inv_mass
        x[10 * C + c] += dt * fs1 * inv_mass
        x[11 * C + c] += dt * (fs2 * inv_mass - _GRAVITY)

    # ---- P <- F P Fᵀ + Q, F = I + ΔT A; symmetrised as kf_core does ----
    # T = F P, rows 0..5 (rows 6..11 are those of P), in T6.
    for r in range(3):
        for c in range(C):
            r0 = Rt[(3 * r) * C + c]
            r1 = Rt[(3 * r + 1) * C + c]
            r2 = Rt[(3 * r + 2) * C + c]
            for j in range(NX):
                T6[(r * NX + j) * C + c] = Pf[(r * NX + j) * C + c] + dt * (
                    r0 * Pf[(6 * NX + j) * C + c]
                    + r1 * Pf[(7 * NX + j) * C + c]
                    + r2 * Pf[(8 * NX + j) * C + c]
                )
        for c in range(C):
            for j in range(NX):
                T6[((3 + r) * NX + j) * C + c] = (
                    Pf[((3 + r) * NX + j) * C + c] + dt * Pf[((9 + r) * NX + j) * C + c]
                )
    # T Fᵀ, rows 0..5, in place in T6: columns 0..2 += ΔT T[:, 6:9] Rtᵀ, 3..5 += ΔT T[:, 9:12].
    for i in range(6):
        for c in range(C):
            t6 = T6[(i * NX + 6) * C + c]
            t7 = T6[(i * NX + 7) * C + c]
            t8 = T6[(i * NX + 8) * C + c]
            for j in range(3):
                T6[(i * NX + j) * C + c] += dt * (
                    Rt[(3 * j) * C + c] * t6
                    + Rt[(3 * j + 1) * C + c] * t7
                    + Rt[(3 * j + 2) * C + c] * t8
                )
            for j in range(3, 6):
                T6[(i * NX + j) * C + c] += dt * T6[(i * NX + j + 6) * C + c]
    # P = ½ (T Fᵀ + (T Fᵀ)ᵀ) + Q: the 6×6 block from T6 and its transpose; rows 0..5 × 6..11
    # (rows 6..11 × 0..5 mirrored) from T6; rows 6..11 × 6..11 are those of P.
    for i in range(6):
        for c in range(C):
            for j in range(6):
                Pf[(i * NX + j) * C + c] = (
                    0.5 * (T6[(i * NX + j) * C + c] + T6[(j * NX + i) * C + c]) + Qs[i, j]
                )
        for c in range(C):
            for j in range(6, NX):
                v = T6[(i * NX + j) * C + c] + Qs[i, j]
                Pf[(i * NX + j) * C + c] = v
                Pf[(j * NX + i) * C + c] = v
    for i in range(6, NX):
        for c in range(C):
            for j in range(6, NX):
                Pf[(i * NX + j) * C + c] += Qs[i, j]

    # ---- innovation y, U = P Hᵀ, S = H P Hᵀ + R (masked rows: 0, 0, identity); A = S ----
    for c in range(C):
        for a in range(NZ):
            v = zz[a * C + c] - x[_meas_state(a) * C + c]
            y[a * C + c] = v if mk[a * C + c] > 0.0 else 0.0  # masked z may be NaN
    for i in range(NX):
        for c in range(C):
            for a in range(NZ):
                U[(i * NZ + a) * C + c] = mk[a * C + c] * Pf[(i * NX + _meas_state(a)) * C + c]
    for a in range(NZ):
        sa = _meas_state(a)
        for c in range(C):
            ma = mk[a * C + c]
            for b in range(NZ):
                v = ma * mk[b * C + c] * (Pf[(sa * NX + _meas_state(b)) * C + c] + Rs[a, b])
                v = v + (1.0 - ma) if a == b else v
                S[(a * NZ + b) * C + c] = v
                A[(a * NZ + b) * C + c] = v

    # ---- A <- −S⁻¹ by sweeping the pivots in 2×2 blocks; ok = S positive definite ----
    # Sweeping the block blk = (k, k+1) of A = [[a, b], [b, e]] there: B⁻¹ from its LDLᵀ, whose
    # pivots a and d2 = e − b²/a are those of sweeping k then k + 1 (all of them > 0 iff S is
    # positive definite; a bad one is replaced by 1 to keep the lane finite, and the lane's
    # gain is zeroed below). Then A[i, j] −= A[i, blk] B⁻¹ A[blk, j] off the block, the block's
    # rows become B⁻¹ A[blk, j] (its columns the same, transposed, A being symmetric) and the
    # block −B⁻¹. row[0..1, j] holds B⁻¹ A[blk, j] (−B⁻¹ on the block), col[0..1, i] A[blk, i].
    for c in range(C):
        ok[c] = 1.0
    for k in range(0, NZ, 2):
        for c in range(C):
            a = A[(k * NZ + k) * C + c]
            b = A[(k * NZ + k + 1) * C + c]
            e = A[((k + 1) * NZ + k + 1) * C + c]
            good = a > 0.0
            iv1 = 1.0 / (a if good else 1.0)
            lb = b * iv1
            d2 = e - lb * b
            good2 = d2 > 0.0
            iv2 = 1.0 / (d2 if good2 else 1.0)
            ok[c] = ok[c] if good and good2 else 0.0
            b11 = iv2
            b01 = -lb * iv2
            b00 = iv1 - lb * b01
            for jj in range(NZ):
                a0 = A[(k * NZ + jj) * C + c]
                a1 = A[((k + 1) * NZ + jj) * C + c]
                col[jj * C + c] = a0  # = A[jj, k], A being symmetric
                col[(NZ + jj) * C + c] = a1
                r0 = b00 * a0 + b01 * a1
                r1 = b01 * a0 + b11 * a1
                if jj == k:
                    r0 = -b00
                    r1 = -b01
                elif jj == k + 1:
                    r0 = -b01
                    r1 = -b11
                row[jj * C + c] = r0
                row[(NZ + jj) * C + c] = r1
        for i0 in range(0, NZ, 2):
            if i0 != k:
                for c in range(C):
                    f00 = col[i0 * C + c]
                    f01 = col[(NZ + i0) * C + c]
                    f10 = col[(i0 + 1) * C + c]
                    f11 = col[(NZ + i0 + 1) * C + c]
                    for jj in range(NZ):
                        r0 = row[jj * C + c]
                        r1 = row[(NZ + jj) * C + c]
                        A[(i0 * NZ + jj) * C + c] -= f00 * r0 + f01 * r1
                        A[((i0 + 1) * NZ + jj) * C + c] -= f10 * r0 + f11 * r1
        for c in range(C):
            for ii in range(NZ):
                A[(ii * NZ + k) * C + c] = row[ii * C + c]
                A[(ii * NZ + k + 1) * C + c] = row[(NZ + ii) * C + c]
        for c in range(C):
            for jj in range(NZ):
                A[(k * NZ + jj) * C + c] = row[jj * C + c]
                A[((k + 1) * NZ + jj) * C + c] = row[(NZ + jj) * C + c]

    # ---- K = U S⁻¹ = −U A (2×2 register tiles), zero where S is not positive definite ----
    for i0 in range(0, NX, 2):
        for a0 in range(0, NZ, 2):
            for c in range(C):
                s00 = 0.0
                s01 = 0.0
                s10 = 0.0
                s11 = 0.0
                for k in range(NZ):
                    u0 = U[(i0 * NZ + k) * C + c]
                    u1 = U[((i0 + 1) * NZ + k) * C + c]
                    t0 = A[(k * NZ + a0) * C + c]
                    t1 = A[(k * NZ + a0 + 1) * C + c]
                    s00 -= u0 * t0
                    s01 -= u0 * t1
                    s10 -= u1 * t0
                    s11 -= u1 * t1
                g = ok[c] > 0.0
                K[(i0 * NZ + a0) * C + c] = s00 if g else 0.0
                K[(i0 * NZ + a0 + 1) * C + c] = s01 if g else 0.0
                K[((i0 + 1) * NZ + a0) * C + c] = s10 if g else 0.0
                K[((i0 + 1) * NZ + a0 + 1) * C + c] = s11 if g else 0.0

    # ---- x += K y;  E = K S − U, so that K S Kᵀ − U Kᵀ = E Kᵀ ----
    for i in range(NX):
        for c in range(C):
            s = 0.0
            for a in range(NZ):
                s += K[(i * NZ + a) * C + c] * y[a * C + c]
            x[i * C + c] += s
    for i0 in range(0, NX, 2):
        for a0 in range(0, NZ, 2):
            for c in range(C):
                s00 = -U[(i0 * NZ + a0) * C + c]
                s01 = -U[(i0 * NZ + a0 + 1) * C + c]
                s10 = -U[((i0 + 1) * NZ + a0) * C + c]
                s11 = -U[((i0 + 1) * NZ + a0 + 1) * C + c]
                for k in range(NZ):
                    k0 = K[(i0 * NZ + k) * C + c]
                    k1 = K[((i0 + 1) * NZ + k) * C + c]
                    t0 = S[(k * NZ + a0) * C + c]
                    t1 = S[(k * NZ + a0 + 1) * C + c]
                    s00 += k0 * t0
                    s01 += k0 * t1
                    s10 += k1 * t0
                    s11 += k1 * t1
                E[(i0 * NZ + a0) * C + c] = s00
                E[(i0 * NZ + a0 + 1) * C + c] = s01
                E[((i0 + 1) * NZ + a0) * C + c] = s10
                E[((i0 + 1) * NZ + a0 + 1) * C + c] = s11

    # ---- Joseph form P − K Uᵀ − U Kᵀ + K S Kᵀ = P − K Uᵀ + E Kᵀ (upper triangle, 2×2 tiles) ----
    # In two passes, − K Uᵀ then + E Kᵀ: a tile loop doing both would be too large for the
    # compiler to unroll over a, and would then not be vectorised over the lanes.
    for term in range(2):
        L1 = K if term == 0 else E
        R1 = U if term == 0 else K
        sg = -1.0 if term == 0 else 1.0
        for i0 in range(0, NX, 2):
            for j0 in range(i0, NX, 2):
                for c in range(C):
                    s00 = 0.0
                    s01 = 0.0
                    s10 = 0.0
                    s11 = 0.0
                    for a in range(NZ):
                        l0 = L1[(i0 * NZ + a) * C + c]
                        l1 = L1[((i0 + 1) * NZ + a) * C + c]
                        r0 = R1[(j0 * NZ + a) * C + c]
                        r1 = R1[((j0 + 1) * NZ + a) * C + c]
                        s00 += l0 * r0
                        s01 += l0 * r1
                        s10 += l1 * r0
                        s11 += l1 * r1
                    Pf[(i0 * NX + j0) * C + c] += sg * s00
                    Pf[(i0 * NX + j0 + 1) * C + c] += sg * s01
                    Pf[((i0 + 1) * NX + j0) * C + c] += sg * s10
                    Pf[((i0 + 1) * NX + j0 + 1) * C + c] += sg * s11
    # Pack the upper triangle back: row i, columns i..11, is one contiguous block in both.
    for i in range(NX):
        p = _packed(i, i) * C
        o = (i * NX + i) * C
        for k in range((NX - i) * C):
            P[p + k] = Pf[o + k]

    for c in range(nb_):
        n = 0
        for a in range(NZ):
            n += mk[a * C + c] > 0.0
        used[b0 + c] = n if ok[c] > 0.0 else -1


@nb.njit(cache=True, parallel=True)
def _step(x, P, used, B, Rw, Iw, lw, fw, zw, mw, inv_mass, dt, Qs, Rs, n_groups):
    """Step all chunks (``x`` (n_chunks, 12 C), ``P`` (n_chunks, 78 C)); ``n_groups``
    contiguous runs of chunks, one per parallel task, each with its own scratch."""
    C = CHUNK
    n_chunks = x.shape[0]
    for g in nb.prange(n_groups):
        w = (
            np.empty(9 * C),  # Rt = w_R_bᵀ, row-major
            np.empty(9 * C),  # Î⁻¹
            np.empty(_NX * C),  # lever arms
            np.empty(_NX * C),  # forces
            np.empty(_NZ * C),  # z
            np.empty(_NZ * C),  # mask as 0.0 / 1.0
            np.empty(_NZ * C),  # innovation y
            np.empty(_NX * _NX * C),  # Pf: P unpacked
            np.empty(6 * _NX * C),  # T6
            np.empty(_NX * _NZ * C),  # U
            np.empty(_NZ * _NZ * C),  # S
            np.empty(_NZ * _NZ * C),  # A (swept S)
            np.empty(2 * _NZ * C),  # row: B⁻¹ A[blk, :]
            np.empty(2 * _NZ * C),  # col: A[blk, :]
            np.empty(_NX * _NZ * C),  # K
            np.empty(_NX * _NZ * C),  # E
            np.empty(C),  # ok
        )
        for ch in range(g * n_chunks // n_groups, (g + 1) * n_chunks // n_groups):
            b0 = ch * C
            _chunk_step(
                x[ch], P[ch], used, b0, min(C, B - b0),
                Rw, Iw, lw, fw, zw, mw, inv_mass, dt, Qs, Rs, w,
            )  # fmt: skip


def _as(a, shape, dtype=np.float64) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=dtype)
    if a.shape != shape:
        raise ValueError(f"expected shape {shape}, got {a.shape}")
    return a


class BatchKF:
    """``B`` OptiState Kalman filters stepped together (predict + Joseph-form update).

    Args:
        mass: robot mass, kg.
        dt: step ΔT, s.
        Q: (12, 12) process noise; its upper triangle is used (as in :mod:`kf_core`).
        R: (10, 10) measurement noise, rows/columns in ``z`` order; its lower triangle is used
            (as :func:`kf_core.update` uses it for ``S``).
        x0: (B, 12) initial states ``[θ, r, ω, v]``.
        P0: (B, 12, 12) or (12, 12) initial covariances (symmetrised).
    """

    def __init__(
        self,
        mass: float,
        dt: float,
        Q: np.ndarray,
        R: np.ndarray,
        x0: np.ndarray,
        P0: np.ndarray,
    ) -> None:
        x0 = np.asarray(x0, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != _NX or x0.shape[0] < 1:
            raise ValueError(f"x0 must be (B, 12), got {x0.shape}")
        self.B = B = x0.shape[0]
        self.mass = float(mass)
        self.dt = float(dt)
        Q = _as(Q, (_NX, _NX))
        R = _as(R, (_NZ, _NZ))
        self._Qs = np.triu(Q) + np.triu(Q, 1).T
        self._Rs = np.tril(R) + np.tril(R, -1).T
        n_chunks = -(-B // CHUNK)
        self._x = np.empty((n_chunks, _NX * CHUNK))
        self._P = np.empty((n_chunks, _NP * CHUNK))
        self.set_state(x0, P0)

    @property
    def n_chunks(self) -> int:
        """Chunks of :data:`CHUNK` filters stored (the last one padded)."""
        return self._x.shape[0]

    def set_state(self, x: np.ndarray, P: np.ndarray) -> None:
        """Overwrite the states (B, 12) and covariances (B, 12, 12) or (12, 12)."""
        B, C, n_chunks = self.B, CHUNK, self.n_chunks
        x = _as(x, (B, _NX))
        P = np.asarray(P, dtype=np.float64)
        P = np.broadcast_to(P, (B, _NX, _NX)) if P.shape == (_NX, _NX) else _as(P, (B, _NX, _NX))
        iu = np.triu_indices(_NX)
        xs = np.zeros((n_chunks * C, _NX))  # padding lanes: x = 0, P = I
        Ps = np.tile(np.eye(_NX)[iu], (n_chunks * C, 1))
        xs[:B] = x
        Ps[:B] = 0.5 * (P + np.swapaxes(P, 1, 2))[:, iu[0], iu[1]]  # packed order
        self._x.reshape(n_chunks, _NX, C)[:] = xs.reshape(n_chunks, C, _NX).transpose(0, 2, 1)
        self._P.reshape(n_chunks, _NP, C)[:] = Ps.reshape(n_chunks, C, _NP).transpose(0, 2, 1)

    @property
    def x(self) -> np.ndarray:
        """States (B, 12), a copy."""
        x = self._x.reshape(self.n_chunks, _NX, CHUNK).transpose(0, 2, 1).reshape(-1, _NX)
        return x[: self.B].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariances (B, 12, 12), a copy."""
        Pu = self._P.reshape(self.n_chunks, _NP, CHUNK).transpose(0, 2, 1).reshape(-1, _NP)
        return Pu[: self.B][:, _PIDX]

    def step(
        self,
        w_R_b: np.ndarray,
        Iinv_w: np.ndarray,
        lever_w: np.ndarray,
        f_w: np.ndarray,
        z: np.ndarray,
        mask: np.ndarray,
    ) -> np.ndarray:
        """Predict then update every filter, in place.

        Args:
            w_R_b: (B, 3, 3) body-to-world rotations the filters linearise about.
            Iinv_w: (B, 3, 3) inverse world-frame inertias ``Î⁻¹``.
            lever_w: (B, 4, 3) CoM-to-foot vectors, world frame.
            f_w: (B, 12) ground-reaction forces on the robot, world frame, legs stacked.
            z: (B, 10) measurements ``[θ_imu, r_z, ω_imu, v_odom]``.
            mask: (B, 10) bool, True where a row of ``z`` is used.

        Returns:
            (B,) int64 rows used per filter, or −1 where ``S`` was not positive definite (that
            filter's update is skipped: its x, P are the predicted ones).
        """
        B = self.B
        used = np.empty(B, dtype=np.int64)
        n_groups = min(self.n_chunks, 8 * nb.get_num_threads())
        with nb.parallel_chunksize(1):  # hand out groups one at a time to whichever thread is free
            _step(
                self._x,
                self._P,
                used,
                B,
                _as(w_R_b, (B, 3, 3)).reshape(B, 9),
                _as(Iinv_w, (B, 3, 3)).reshape(B, 9),
                _as(lever_w, (B, 4, 3)).reshape(B, _NX),
                _as(f_w, (B, _NX)),
                _as(z, (B, _NZ)),
                _as(mask, (B, _NZ), np.bool_),
                1.0 / self.mass,
                self.dt,
                self._Qs,
                self._Rs,
                n_groups,
            )
        return used
