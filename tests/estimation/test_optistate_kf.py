"""The OptiState KF against independent implementations: expm, dense numpy Kalman equations,
the true state of the simulator; and its handling of bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from optistate_env.conventions import STATE_NAMES
from optistate_env.estimation import kf_core
from optistate_env.estimation.noise import NoiseModel
from optistate_env.estimation.optistate_kf import MEAS_NAMES, KFConfig, OptiStateKF
from optistate_env.estimation.recording import Recording, replay
from optistate_env.rotations import matrix_from_euler, skew, wrap_angle


def _random_problem(rng: np.random.Generator):
    x = rng.normal(size=12)
    M = rng.normal(size=(12, 12))
    P = M @ M.T + 0.1 * np.eye(12)
    R_wb = matrix_from_euler(rng.normal(size=3) * [0.3, 0.3, 3.0])
    I_b = np.diag(rng.uniform(0.05, 0.5, 3))
    Iinv_w = R_wb @ np.linalg.inv(I_b) @ R_wb.T
    lever = rng.normal(size=(4, 3)) * 0.2
    f = rng.normal(size=12) * 30.0
    return x, P, R_wb, Iinv_w, lever, f


def _A(R_wb: np.ndarray) -> np.ndarray:
    A = np.zeros((12, 12))
    A[0:3, 6:9] = R_wb.T
    A[3:6, 9:12] = np.eye(3)
    return A


def test_transition_is_the_exact_matrix_exponential():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R_wb = matrix_from_euler(rng.normal(size=3))
        dt = rng.uniform(1e-3, 0.05)
        A = _A(R_wb)
        assert np.abs(A @ A).max() == 0.0  # nilpotent
        F = kf_core.transition_matrix(R_wb, dt)
        np.testing.assert_allclose(F, scipy.linalg.expm(A * dt), atol=1e-14)
        # The reference code's element-wise exponential is not it.
        assert np.abs(np.exp(A * dt) - F).max() > 0.5


def test_predict_matches_the_papers_dense_equations():
    rng = np.random.default_rng(2)
    m, dt = 12.7, 0.005
    Q = np.diag(rng.uniform(1e-6, 1e-3, 12))
    for _ in range(20):
        x, P, R_wb, Iinv_w, lever, f = _random_problem(rng)
        B = np.zeros((12, 12))
        for i in range(4):
            B[6:9, 3 * i : 3 * i + 3] = Iinv_w @ skew(lever[i])
            B[9:12, 3 * i : 3 * i + 3] = np.eye(3) / m
        g = np.zeros(12)
        g[11] = -9.81
        F = scipy.linalg.expm(_A(R_wb) * dt)
        x_ref = F @ x + B @ f * dt + g * dt
        P_ref = F @ P @ F.T + Q
        kf_core.predict(x, P, R_wb, Iinv_w, lever, f, m, dt, Q)
        np.testing.assert_allclose(x, x_ref, atol=1e-12)
        np.testing.assert_allclose(P, P_ref, atol=1e-12)


def test_predict_body_builds_the_linearisation_from_the_estimate():
    """predict_body (the filter's per-tick call) = predict with w_R_b = R(θ̂), Î⁻¹ and the
    lever arms written out in NumPy."""
    rng = np.random.default_rng(8)
    m, dt = 12.7, 0.005
    Q = np.diag(rng.uniform(1e-6, 1e-3, 12))
    I_b = np.diag([0.05, 0.2, 0.22]) + 0.01
    for _ in range(20):
        x, P, _, _, _, f = _random_problem(rng)
        feet_b, com_b = rng.normal(0.0, 0.2, (4, 3)), rng.normal(0.0, 0.02, 3)
        R_wb = matrix_from_euler(x[:3])
        Iinv_w = R_wb @ np.linalg.inv(I_b) @ R_wb.T
        lever = (feet_b - com_b) @ R_wb.T
        x_ref, P_ref = x.copy(), P.copy()
        kf_core.predict(x_ref, P_ref, R_wb, Iinv_w, lever, f, m, dt, Q)
        kf_core.predict_body(x, P, np.linalg.inv(I_b), feet_b, com_b, f, m, dt, Q)
        np.testing.assert_allclose(x, x_ref, atol=1e-13)
        np.testing.assert_allclose(P, P_ref, atol=1e-13)


def test_update_matches_dense_joseph_form_and_the_standard_form():
    rng = np.random.default_rng(3)
    H_full = np.zeros((10, 12))
    H_full[np.arange(10), kf_core.MEAS_TO_STATE] = 1.0
    np.testing.assert_array_equal(np.flatnonzero(H_full.sum(0) == 0), [3, 4])  # r_x, r_y
    for trial in range(30):
        x, P, *_ = _random_problem(rng)
        Mr = rng.normal(size=(10, 10))
        R = Mr @ Mr.T * 0.01 + 0.01 * np.eye(10)
        z = rng.normal(size=10)
        mask = rng.random(10) > 0.3 if trial else np.ones(10, bool)
        H, Rs = H_full[mask], R[np.ix_(mask, mask)]
        S = H @ P @ H.T + Rs
        K = P @ H.T @ np.linalg.inv(S)
        x_ref = x + K @ (z[mask] - H @ x)
        IKH = np.eye(12) - K @ H
        P_joseph = IKH @ P @ IKH.T + K @ Rs @ K.T
        P_standard = IKH @ P  # the paper's form; equal to Joseph's for the optimal gain
        used = kf_core.update(x, P, z, mask, R)
        assert used == mask.sum()
        np.testing.assert_allclose(x, x_ref, atol=1e-9)
        np.testing.assert_allclose(P, P_joseph, atol=1e-9)
        np.testing.assert_allclose(P, P_standard, atol=1e-8)


def test_batched_kernels_equal_the_single_filter():
    rng = np.random.default_rng(4)
    B = 64
    probs = [_random_problem(rng) for _ in range(B)]
    x = np.array([p[0] for p in probs])
    P = np.array([p[1] for p in probs])
    R_wb = np.array([p[2] for p in probs])
    Iinv = np.array([p[3] for p in probs])
    lever = np.array([p[4] for p in probs])
    f = np.array([p[5] for p in probs])
    Q, R = np.eye(12) * 1e-4, np.eye(10) * 1e-3
    z = rng.normal(size=(B, 10))
    mask = rng.random((B, 10)) > 0.2
    xs, Ps = x.copy(), P.copy()
    for b in range(B):
        kf_core.predict(xs[b], Ps[b], R_wb[b], Iinv[b], lever[b], f[b], 12.0, 0.005, Q)
        kf_core.update(xs[b], Ps[b], z[b], mask[b], R)
    used = kf_core.step_batch(x, P, R_wb, Iinv, lever, f, 12.0, 0.005, Q, z, mask, R)
    np.testing.assert_array_equal(used, mask.sum(1))
    np.testing.assert_allclose(x, xs, atol=1e-12)
    np.testing.assert_allclose(P, Ps, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), log_q=st.floats(-9, -1), log_r=st.floats(-7, 1))
def test_covariance_stays_spd_over_many_random_steps(seed, log_q, log_r):
    """50 examples × 2000 steps = 10⁵ random valid predict/update steps."""
    rng = np.random.default_rng(seed)
    Mq = rng.normal(size=(12, 12))
    Q = 10**log_q * (Mq @ Mq.T / 12 + 0.01 * np.eye(12))
    Mr = rng.normal(size=(10, 10))
    R = 10**log_r * (Mr @ Mr.T / 10 + 0.01 * np.eye(10))
    x, P = np.zeros(12), np.eye(12) * 1e-2
    Iinv = np.linalg.inv(np.diag([0.05, 0.2, 0.25]))
    for _ in range(2000):
        R_wb = matrix_from_euler(np.array([*(rng.normal(size=2) * 0.2), rng.uniform(-3, 3)]))
        lever = rng.normal(size=(4, 3)) * 0.25
        f = rng.normal(size=12) * 40.0
        kf_core.predict(x, P, R_wb, R_wb @ Iinv @ R_wb.T, lever, f, 12.0, 0.005, Q)
        z = x[kf_core.MEAS_TO_STATE] + rng.normal(size=10)
        assert kf_core.update(x, P, z, rng.random(10) > 0.2, R) >= 0
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(P))
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0


# -- the filter on simulated data --------------------------------------------------------------


def _rmse(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    e = est - truth
    e[:, :3] = wrap_angle(e[:, :3])
    return np.sqrt(np.mean(e[100:] ** 2, axis=0))


def test_kf_tracks_the_truth_and_beats_its_raw_measurements(builtin_robot, flat_log: Recording):
    kf = OptiStateKF(builtin_robot)
    est = replay(flat_log, kf)
    assert kf.rejected_total == 0
    rmse = _rmse(est, flat_log["true_state"])
    assert np.all(rmse[:3] < 0.01)  # rad
    assert rmse[5] < 0.03  # m, height
    assert np.all(rmse[6:9] < 0.02)  # rad/s
    assert np.all(rmse[9:12] < 0.15)  # m/s
    # The filter is better than its own velocity measurements (leg odometry alone).
    kf2 = OptiStateKF(builtin_robot)
    kf2.reset(flat_log["true_state"][0])
    v_odom = []
    for k in range(len(flat_log)):
        kf2.step(flat_log.reading(k), flat_log["forces_w"][k], flat_log["contact"][k])
        v_odom.append(kf2.last_z[7:10] if kf2.last_mask[7] else np.full(3, np.nan))
    v_err = np.array(v_odom)[100:] - flat_log["true_state"][100:, 9:12]
    raw = np.sqrt(np.nanmean(v_err**2, axis=0))
    # vy and vz: better than the odometry. vx: since the swing feet land still
    # (ControllerConfig.swing_settle, issue 14) the forward odometry is better than the
    # force-driven prediction (0.024 against the filter's 0.043 m/s on this log, the noise
    # model was fitted before): the filter is only held to twice it
    assert np.all(rmse[10:12] < raw[1:])
    assert rmse[9] < 2.0 * raw[0]


def test_leg_odometry_matches_the_true_velocity_in_mid_stance(builtin_robot, flat_log: Recording):
    kf = OptiStateKF(builtin_robot)
    errs = []
    truth = flat_log["true_state"]
    for k in range(100, len(flat_log)):
        phase = (flat_log["time"][k] / 0.36) % 0.5 / 0.5  # trot: two stance phases a period
        if not 0.3 < phase < 0.9:
            continue
        kf.state = truth[k].copy()
        z, mask, _ = kf._measure(flat_log.reading(k), flat_log["contact"][k])
        assert mask[7:10].all()
        errs.append(z[7:10] - truth[k, 9:12])
    med = np.median(np.abs(errs), axis=0)
    assert np.all(med < 0.05), med


# -- bad input -----------------------------------------------------------------------------


def _bad(reading, **imu_fields):
    return dataclasses.replace(reading, imu=dataclasses.replace(reading.imu, **imu_fields))


@pytest.mark.parametrize(
    "field,value,reason",
    [
        ("gyro_b", np.array([1e6, 0.0, 0.0]), "gyro"),
        ("gyro_b", np.array([np.nan, 0.0, 0.0]), "gyro"),
        ("euler", np.array([np.inf, 0.0, 0.0]), "orientation"),
        ("euler", np.array([0.0, 3.0, 0.0]), "orientation"),
    ],
)
def test_absurd_imu_readings_are_rejected_and_counted(
    builtin_robot, flat_log, field, value, reason
):
    kf = OptiStateKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(200):
        r = flat_log.reading(k)
        if k % 3 == 1:
            r = _bad(r, **{field: value})
        x = kf.step(r, flat_log["forces_w"][k], flat_log["contact"][k])
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(kf.cov))
    assert kf.rejections[reason] == len(range(1, 200, 3))
    assert kf.rejected_total == kf.rejections[reason]
    assert np.linalg.eigvalsh(kf.cov).min() > 0


def test_bad_encoders_and_forces_are_rejected(builtin_robot, flat_log):
    kf = OptiStateKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(100):
        r, f = flat_log.reading(k), flat_log["forces_w"][k]
        if k == 10:
            r = dataclasses.replace(r, q=np.full(12, np.nan))
        if k == 20:
            f = np.full(12, np.inf)
        if k == 30:
            f = np.full(12, 1e7)
        x = kf.step(r, f, flat_log["contact"][k])
        assert np.all(np.isfinite(x))
    assert kf.rejections["joints"] == 1
    assert kf.rejections["forces"] == 2


def test_wrong_shapes_raise(builtin_robot, flat_log):
    kf = OptiStateKF(builtin_robot)
    r = flat_log.reading(0)
    with pytest.raises(ValueError, match="forces_w"):
        kf.step(r, np.zeros(11), np.ones(4))
    with pytest.raises(ValueError, match="contact"):
        kf.step(r, np.zeros(12), np.ones(3))
    with pytest.raises(ValueError, match="q and dq"):
        kf.step(dataclasses.replace(r, q=np.zeros(11)), np.zeros(12), np.ones(4))
    with pytest.raises(ValueError, match="SensorReading"):
        kf.step("not a reading", np.zeros(12), np.ones(4))
    with pytest.raises(ValueError, match="x0"):
        kf.reset(np.zeros(5))


def test_bad_config_is_refused(builtin_robot):
    with pytest.raises(ValueError, match="dt"):
        KFConfig(dt=0.0)
    with pytest.raises(ValueError, match="height_frame"):
        KFConfig(height_frame="sideways")
    with pytest.raises(ValueError, match="p0_diag"):
        KFConfig(p0_diag=(1.0,) * 11)
    with pytest.raises(ValueError, match="slip_gate"):
        KFConfig(slip_gate=0.0)


def test_noise_files_for_another_layout_are_refused(builtin_robot, tmp_path):
    good = NoiseModel("optistate_kf", STATE_NAMES, MEAS_NAMES, np.eye(12), np.eye(10))
    p = good.save(tmp_path / "good.json")
    OptiStateKF(builtin_robot, KFConfig(noise=str(p)))  # loads
    cases = {
        "other_filter": NoiseModel("linear_kf", STATE_NAMES, MEAS_NAMES, np.eye(12), np.eye(10)),
        "other_layout": NoiseModel(
            "optistate_kf", STATE_NAMES[::-1], MEAS_NAMES, np.eye(12), np.eye(10)
        ),
        "wrong_size": NoiseModel(
            "optistate_kf", STATE_NAMES, MEAS_NAMES[:9], np.eye(12), np.eye(9)
        ),
    }
    expected = {"other_filter": "filter", "other_layout": "state layout", "wrong_size": "layout"}
    for name, model in cases.items():
        path = model.save(tmp_path / f"{name}.json")
        with pytest.raises(ValueError, match=expected[name]):
            OptiStateKF(builtin_robot, KFConfig(noise=str(path)))
    with pytest.raises(ValueError, match="positive definite"):
        NoiseModel("optistate_kf", STATE_NAMES, MEAS_NAMES, -np.eye(12), np.eye(10))
    with pytest.raises(ValueError, match=r"\(10, 10\)"):
        NoiseModel("optistate_kf", STATE_NAMES, MEAS_NAMES, np.eye(12), np.eye(9))
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        OptiStateKF(builtin_robot, KFConfig(noise=str(tmp_path / "junk.json")))
    (tmp_path / "schema.json").write_text('{"schema": "other/9"}')
    with pytest.raises(ValueError, match="schema"):
        OptiStateKF(builtin_robot, KFConfig(noise=str(tmp_path / "schema.json")))


def test_the_slip_gate_drops_a_sliding_stance_leg_from_the_odometry(builtin_robot, flat_log):
    """A stance foot sliding 0.6 m/s forward reads as the trunk 0.6 m/s slower: the gate
    leaves it out and measures the mean of the other legs' velocities (each ``−w_R_b (ṗ_b +
    ω × p_b)``, numpy); without a sliding leg the measurement stays."""
    k = next(k for k in range(200, len(flat_log)) if flat_log["contact"][k].sum() == 2)
    contact, truth = flat_log["contact"][k], flat_log["true_state"][k]
    reading = flat_log.reading(k)
    kf = OptiStateKF(builtin_robot, KFConfig(slip_gate=9.0))
    kf.reset(truth)
    kf._initialised = True
    kf.cov = np.diag(np.full(12, 1e-4))
    z, mask, odo = kf._measure(reading, contact)
    z_clean = z.copy()
    kf._gate_slipping_legs(odo, contact, z)
    np.testing.assert_array_equal(z, z_clean)  # no leg slides: nothing changes
    assert kf.slip_rejections == 0
    legs = np.flatnonzero(contact > 0.5)
    R, g = kf._odo_R, np.asarray(reading.imu.gyro_b)
    pdot = odo.pdot_b.copy()
    pdot[legs[0]] += R.T @ np.array([0.6, 0.0, 0.0])  # the foot slides forward
    slid = dataclasses.replace(odo, pdot_b=pdot)
    v = np.array([-R @ (pdot[i] + np.cross(g, odo.p_b[i])) for i in legs])
    z[7:10] = v.mean(axis=0)  # what the odometry measures with every stance leg
    kf._gate_slipping_legs(slid, contact, z)
    np.testing.assert_allclose(z[7:10], v[1:].mean(axis=0), atol=1e-12)
    assert kf.slip_rejections == 1


def test_the_slip_gate_changes_nothing_on_a_clean_walk(builtin_robot, flat_log):
    """On the recorded flat walk (no slips) the gate rarely fires and the estimate stays
    within 1 cm/s of the ungated filter's."""
    est = {
        g: replay(flat_log, OptiStateKF(builtin_robot, KFConfig(slip_gate=g))) for g in (9.0, None)
    }
    dv = np.abs(est[9.0][:, 9:12] - est[None][:, 9:12])
    assert np.sqrt(np.mean(dv**2)) < 0.01
