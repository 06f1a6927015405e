"""The structure-of-arrays BatchKF against kf_core's single-filter predict + update, looped."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.estimation import kf_core
from optistate_env.estimation.kf_batch import CHUNK, BatchKF
from optistate_env.rotations import matrix_from_euler

MASS, DT = 12.7, 0.005


def _spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    M = rng.normal(size=(n, n))
    return scale * (M @ M.T / n + 0.1 * np.eye(n))


def _filters(rng: np.random.Generator, B: int) -> tuple[np.ndarray, np.ndarray]:
    x = rng.normal(size=(B, 12))
    P = np.array([_spd(rng, 12, rng.uniform(0.1, 10.0)) for _ in range(B)])
    return x, P


def _inputs(rng: np.random.Generator, B: int, x: np.ndarray):
    R_wb = np.array([matrix_from_euler(rng.normal(size=3) * [0.3, 0.3, 3.0]) for _ in range(B)])
    Iinv = np.array(
        [R @ np.diag(1.0 / rng.uniform(0.05, 0.5, 3)) @ R.T for R in R_wb]
    )  # world-frame inverse inertia
    lever = rng.normal(size=(B, 4, 3)) * 0.2
    f = rng.normal(size=(B, 12)) * 30.0
    z = x[:, kf_core.MEAS_TO_STATE] + rng.normal(size=(B, 10))
    mask = rng.random((B, 10)) < 0.6
    mask[0] = False  # nothing measured
    if B > 1:
        mask[1] = True  # everything measured
    return R_wb, Iinv, lever, f, z, mask


def _reference_step(x, P, R_wb, Iinv, lever, f, z, mask, Q, R) -> np.ndarray:
    used = np.empty(len(x), dtype=np.int64)
    for b in range(len(x)):
        kf_core.predict(x[b], P[b], R_wb[b], Iinv[b], lever[b], f[b], MASS, DT, Q)
        used[b] = kf_core.update(x[b], P[b], z[b], mask[b], R)
    return used


def _assert_close(actual: np.ndarray, expected: np.ndarray) -> None:
    np.testing.assert_allclose(actual, expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("B", [1, 37, 1000])
def test_matches_kf_core_per_filter(B: int):
    assert B % CHUNK != 0 or B < CHUNK  # the last chunk is partly padding
    rng = np.random.default_rng(B)
    Q, R = _spd(rng, 12, 1e-3), _spd(rng, 10, 1e-2)
    x, P = _filters(rng, B)
    kf = BatchKF(MASS, DT, Q, R, x, P)
    _assert_close(kf.x, x)
    _assert_close(kf.P, P)
    for _ in range(4):
        inputs = _inputs(rng, B, x)
        used = kf.step(*inputs)
        used_ref = _reference_step(x, P, *inputs, Q, R)
        np.testing.assert_array_equal(used, used_ref)
        np.testing.assert_array_equal(used, inputs[-1].sum(axis=1))
        _assert_close(kf.x, x)
        _assert_close(kf.P, P)
    np.testing.assert_array_equal(kf.P, np.swapaxes(kf.P, 1, 2))


def test_masked_rows_are_ignored_even_if_not_finite():
    rng = np.random.default_rng(5)
    B = 40
    Q, R = _spd(rng, 12, 1e-3), _spd(rng, 10, 1e-2)
    x, P = _filters(rng, B)
    kf = BatchKF(MASS, DT, Q, R, x, P)
    R_wb, Iinv, lever, f, z, mask = _inputs(rng, B, x)
    z[~mask] = np.nan
    used = kf.step(R_wb, Iinv, lever, f, z, mask)
    np.testing.assert_array_equal(used, _reference_step(x, P, R_wb, Iinv, lever, f, z, mask, Q, R))
    assert np.isfinite(kf.x).all() and np.isfinite(kf.P).all()
    _assert_close(kf.x, x)
    _assert_close(kf.P, P)


def test_update_skipped_where_innovation_covariance_is_not_positive_definite():
    rng = np.random.default_rng(6)
    B = 50
    Q = _spd(rng, 12, 1e-3)
    R = -0.5 * np.eye(10)  # S = H P Hᵀ + R is indefinite wherever P is small
    x, _ = _filters(rng, B)
    P = np.array([np.eye(12) * (0.1 if b % 2 else 5.0) for b in range(B)])
    kf = BatchKF(MASS, DT, Q, R, x, P)
    inputs = _inputs(rng, B, x)
    used = kf.step(*inputs)
    used_ref = _reference_step(x, P, *inputs, Q, R)
    np.testing.assert_array_equal(used, used_ref)
    assert (used[1::2] == -1).all() and (used[2::2] > 0).all()
    _assert_close(kf.x, x)
    _assert_close(kf.P, P)


def test_state_accessors_and_shared_initial_covariance():
    B = CHUNK + 3
    x0 = np.arange(B * 12, dtype=float).reshape(B, 12)
    P0 = np.diag(np.arange(1.0, 13.0))
    P0[0, 1] = 0.25  # not symmetric: symmetrised
    kf = BatchKF(MASS, DT, np.eye(12), np.eye(10), x0, P0)
    assert kf.x.shape == (B, 12) and kf.P.shape == (B, 12, 12)
    np.testing.assert_array_equal(kf.x, x0)
    np.testing.assert_array_equal(kf.P, np.broadcast_to(0.5 * (P0 + P0.T), (B, 12, 12)))
    kf.x[0, 0] = -1.0  # copies
    assert kf.x[0, 0] == 0.0
    with pytest.raises(ValueError):
        kf.step(np.eye(3), *([np.zeros(1)] * 5))
