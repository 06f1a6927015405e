"""optistate_env.metrics.trajectory_metrics (through evo) against hand-computed cases and an
independent NumPy ATE, and its answers to bad input."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from optistate_env.metrics import (
    TRAJECTORY_COLUMNS,
    TrajectoryMetrics,
    per_component,
    state_rmse,
    trajectory_metrics,
)
from optistate_env.rotations import matrix_from_euler, rot_z

DT = 0.005


def _helix(n: int = 2000, radius: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """A walk around a circle of ``radius`` about the z axis, bobbing 2 cm, heading along the
    path: states (n, 12), times (n,). Not degenerate for Umeyama (points span 3-D)."""
    t = np.arange(n) * DT
    a = 0.05 * t * 2 * np.pi  # a twentieth of a turn a second
    x = np.zeros((n, 12))
    x[:, 3], x[:, 4] = radius * np.cos(a), radius * np.sin(a)
    x[:, 5] = 0.3 + 0.02 * np.sin(2 * np.pi * 2 * t)
    x[:, 2] = a + np.pi / 2  # unwrapped yaw along the tangent
    x[:, 0] = 0.02 * np.sin(2 * np.pi * 2 * t)
    return x, t


def _line(n: int, step: float = 1 / 64) -> tuple[np.ndarray, np.ndarray]:
    """A straight walk along x, ``step`` m a tick (a power of two: segment sums are exact)."""
    x = np.zeros((n, 12))
    x[:, 3] = np.arange(n) * step
    x[:, 5] = 0.3
    return x, np.arange(n) * DT


def test_a_constant_offset_is_the_unaligned_ate_and_aligns_away():
    truth, t = _helix(4000)  # 12.6 m
    est = truth.copy()
    est[:, 3:6] += [0.06, 0.08, 0.0]  # ‖offset‖ = 0.1 m
    m = trajectory_metrics(est, truth, t)
    assert m.ate_m == pytest.approx(0.1, abs=1e-12)
    assert m.ate_aligned_m == pytest.approx(0.0, abs=1e-9)
    # an offset does not grow with distance: every relative motion is exact
    assert m.rpe_1m == pytest.approx(0.0, abs=1e-9)
    assert m.rpe_5m == pytest.approx(0.0, abs=1e-9)
    assert m.rpe_1m_segments >= 12 and m.rpe_5m_segments == 2  # the 3-D path bobs: > 12.6 m
    # the final error is the offset: 0.1 m horizontally, none vertically
    assert m.drift_h_pct == pytest.approx(100 * 0.1 / m.distance_h_m, rel=1e-12)
    assert m.drift_v_pct == pytest.approx(0.0, abs=1e-12)
    assert m.notes == () and m.non_finite_ticks == 0


def test_a_rotated_and_translated_copy_aligns_to_zero_and_its_ate_is_the_chord():
    radius, phi, dz = 2.0, math.radians(30), 0.05
    truth, t = _helix(radius=radius)
    est = truth.copy()
    R = rot_z(phi)
    est[:, 3:6] = truth[:, 3:6] @ R.T + [0.0, 0.0, dz]
    est[:, 2] += phi  # the heading turns with the copy
    m = trajectory_metrics(est, truth, t)
    # every point moves along a chord of its circle (2 ρ sin(φ/2)) and up by dz
    chord = 2 * radius * math.sin(phi / 2)
    assert m.ate_m == pytest.approx(math.hypot(chord, dz), rel=1e-12)
    assert m.ate_aligned_m == pytest.approx(0.0, abs=1e-9)
    # a rigid copy has the true relative motions
    assert m.rpe_1m == pytest.approx(0.0, abs=1e-9)


def test_a_straight_walk_with_a_linear_drift_gives_the_drift_percentage_exactly():
    truth, t = _line(64 * 12 + 1)  # 12 m along x
    est = truth.copy()
    est[:, 4] += 0.03 * truth[:, 3]  # 3 cm sideways per metre walked
    est[:, 5] += -0.01 * truth[:, 3]  # 1 cm down per metre
    m = trajectory_metrics(est, truth, t)
    assert m.distance_h_m == 12.0
    assert m.drift_h_pct == pytest.approx(3.0, rel=1e-12)
    assert m.drift_v_pct == pytest.approx(1.0, rel=1e-12)
    # each 1 m segment is off by (0.03, -0.01) m, each 5 m one by five times that
    assert m.rpe_1m == pytest.approx(math.hypot(0.03, 0.01), rel=1e-9)
    assert m.rpe_1m_segments == 12
    assert m.rpe_5m == pytest.approx(5 * math.hypot(0.03, 0.01), rel=1e-9)
    assert m.rpe_5m_segments == 2
    # the ATE of a linear drift: RMS of s·x over the walk
    s = math.hypot(0.03, 0.01)
    assert m.ate_m == pytest.approx(s * np.sqrt(np.mean(truth[:, 3] ** 2)), rel=1e-12)
    # points on a line: Umeyama has no unique rotation, said in a note, not a crash
    assert math.isnan(m.ate_aligned_m)
    assert any(n.startswith("ate_aligned_m:") for n in m.notes)


def test_rpe_per_metre_of_a_scale_error_and_of_a_heading_error():
    truth, t = _line(64 * 6 + 1)  # 6 m
    scaled = truth.copy()
    scaled[:, 3] *= 1.02  # 2 cm too far per metre
    m = trajectory_metrics(scaled, truth, t)
    assert m.rpe_1m == pytest.approx(0.02, rel=1e-9) and m.rpe_1m_segments == 6
    # the RPE's translation is in each segment's start frame: a yaw error δ with exact
    # positions turns each 1 m step by δ, a chord of 2 sin(δ/2) m
    turned = truth.copy()
    delta = math.radians(5)
    turned[:, 2] += delta
    m = trajectory_metrics(turned, truth, t)
    assert m.rpe_1m == pytest.approx(2 * math.sin(delta / 2), rel=1e-9)
    assert m.ate_m == pytest.approx(0.0, abs=1e-12)


def _kabsch_rmse(p_est: np.ndarray, p_ref: np.ndarray) -> float:
    """Aligned ATE by hand: the rotation and translation minimising Σ‖R p̂ + t − p‖² (SVD)."""
    mu_e, mu_r = p_est.mean(0), p_ref.mean(0)
    U, _, Vt = np.linalg.svd((p_ref - mu_r).T @ (p_est - mu_e))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    aligned = (p_est - mu_e) @ R.T + mu_r
    return float(np.sqrt(np.mean(np.sum((aligned - p_ref) ** 2, axis=1))))


def test_ate_equals_an_independent_numpy_computation():
    truth, t = _helix(3000)
    rng = np.random.default_rng(3)
    est = truth + np.cumsum(rng.normal(scale=2e-3, size=truth.shape), axis=0)
    m = trajectory_metrics(est, truth, t)
    e = est[:, 3:6] - truth[:, 3:6]
    assert m.ate_m == pytest.approx(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), rel=1e-12)
    assert m.ate_aligned_m == pytest.approx(_kabsch_rmse(est[:, 3:6], truth[:, 3:6]), rel=1e-9)
    assert m.ate_aligned_m < m.ate_m
    assert m.rmse == per_component(state_rmse(est, truth))
    assert set(TRAJECTORY_COLUMNS) <= set(m.as_dict())
    json.dumps(m.as_dict())  # JSON-ready


def test_rpe_equals_an_independent_numpy_computation_on_consecutive_segments():
    truth, t = _helix(4000)
    rng = np.random.default_rng(4)
    est = truth + np.cumsum(rng.normal(scale=1e-3, size=truth.shape), axis=0)
    m = trajectory_metrics(est, truth, t)
    # segments on the true path: a new one starts at the tick its path reaches 1 m
    step = np.linalg.norm(np.diff(truth[:, 3:6], axis=0), axis=1)
    ids, acc = [0], 0.0
    for k, d in enumerate(step, start=1):
        acc += d
        if acc >= 1.0:
            ids.append(k)
            acc = 0.0
    errs = []
    for i, j in itertools.pairwise(ids):
        # each motion i -> j in its start frame (w_R_b at i); the end orientations do not
        # enter the translation error
        d_true = matrix_from_euler(truth[i, :3]).T @ (truth[j, 3:6] - truth[i, 3:6])
        d_est = matrix_from_euler(est[i, :3]).T @ (est[j, 3:6] - est[i, 3:6])
        errs.append(np.linalg.norm(d_est - d_true))
    assert m.rpe_1m_segments == len(errs)
    assert m.rpe_1m == pytest.approx(float(np.sqrt(np.mean(np.square(errs)))), rel=1e-9)


def test_a_short_run_gives_nan_for_what_it_cannot_measure_and_says_why():
    truth, t = _line(64 * 3 + 1)  # 3 m: no 5 m segment
    est = truth.copy()
    est[:, 3] += 0.01
    m = trajectory_metrics(est, truth, t)
    assert np.isfinite(m.rpe_1m) and math.isnan(m.rpe_5m) and m.rpe_5m_segments == 0
    assert any(n.startswith("rpe_5m:") for n in m.notes)
    assert m.ate_m == pytest.approx(0.01)

    standing, t = _line(50, step=0.0)  # a robot standing still
    m = trajectory_metrics(standing + 0.01, standing, t)
    assert m.ate_m == pytest.approx(0.01 * math.sqrt(3))
    assert math.isnan(m.rpe_1m) and math.isnan(m.drift_h_pct) and math.isnan(m.drift_v_pct)
    assert math.isnan(m.ate_aligned_m)
    assert {n.split(":")[0] for n in m.notes} == {"ate_aligned_m", "rpe_1m", "rpe_5m", "drift"}


def test_a_non_finite_estimate_gives_nan_everywhere_and_counts_its_rows():
    truth, t = _helix(400)
    est = truth.copy()
    est[100:110, 4] = np.nan
    est[200, 0] = np.inf
    m = trajectory_metrics(est, truth, t)
    assert isinstance(m, TrajectoryMetrics) and m.non_finite_ticks == 11
    assert all(math.isnan(getattr(m, c)) for c in TRAJECTORY_COLUMNS)
    assert "11 of 400 estimate rows are not finite" in m.notes[0]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda e, x, t: (e[:-1], x, t), r"estimate \(399, 12\) and truth \(400, 12\) differ"),
        (lambda e, x, t: (e[:, :6], x[:, :6], t), r"truth must be \(N, 12\), got \(400, 6\)"),
        (lambda e, x, t: (e, x, t[:-1]), r"times must be \(400,\), got \(399,\)"),
        (lambda e, x, t: (e, x, t[::-1].copy()), "times must be finite and strictly increasing"),
        (lambda e, x, t: (e[:1], x[:1], t[:1]), "need at least 2 ticks, got 1"),
        (lambda e, x, t: (e, np.where(t[:, None] > 1, np.nan, x), t), "truth has 199 non-finite"),
    ],
)
def test_bad_input_is_refused_naming_the_problem(change, message):
    truth, t = _helix(400)
    with pytest.raises(ValueError, match=message):
        trajectory_metrics(*change(truth.copy(), truth, t))


def test_importing_the_metrics_does_not_import_evo():
    code = "import sys, optistate_env.metrics; assert 'evo' not in sys.modules, 'evo imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
