"""The contact-aided invariant EKF against independent computation: the group's exp, log and
adjoint against ``scipy.linalg.expm``/``logm`` and finite differences, the propagation's error
transition against finite differences of the propagation itself, the log-linear property,
exact propagation under constant IMU readings, the 12-state covariance map, tracking and NEES on
simulated trots, screening. ``flat_log`` (conftest) is a 4 s truth-fed trot on flat ground."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.stats

from optistate_env import estimators
from optistate_env.conventions import IMUReading, SensorReading
from optistate_env.estimation.inekf import (
    N_ERR,
    InEKF,
    InEKFConfig,
    _output,
    propagate,
    sek3_adjoint,
    sek3_exp,
    sek3_log,
)
from optistate_env.estimation.recording import replay
from optistate_env.rotations import matrix_from_euler, wrap_angle

DT = 0.005
G = np.array([0.0, 0.0, -9.81])


def _wedge(xi: np.ndarray) -> np.ndarray:
    """ξ (3 + 3K,) -> the (3 + K, 3 + K) Lie-algebra matrix, written out."""
    k = (len(xi) - 3) // 3
    W = np.zeros((3 + k, 3 + k))
    x, y, z = xi[:3]
    W[:3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    W[:3, 3:] = xi[3:].reshape(k, 3).T
    return W


def _vee(W: np.ndarray) -> np.ndarray:
    return np.concatenate([[W[2, 1], W[0, 2], W[1, 0]], W[:3, 3:].T.ravel()])


def _group(R: np.ndarray, cols: np.ndarray) -> np.ndarray:
    X = np.eye(3 + len(cols))
    X[:3, :3], X[:3, 3:] = R, cols.T
    return X


def _random_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    R = sek3_exp(np.r_[rng.normal(size=3), np.zeros(3)])[:3, :3]
    cols = rng.normal(size=(6, 3))
    return R, cols


# -- the group ---------------------------------------------------------------------------------
@pytest.mark.parametrize("k", [1, 2, 3, 6])
def test_exp_log_match_scipy(k):
    rng = np.random.default_rng(k)
    for scale in (1e-7, 1e-3, 0.3, 2.0):
        xi = rng.normal(size=3 + 3 * k) * scale
        xi[:3] *= min(1.0, 2.5 / np.linalg.norm(xi[:3]))  # the principal branch: angle < π
        X = sek3_exp(xi)
        np.testing.assert_allclose(X, scipy.linalg.expm(_wedge(xi)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(sek3_log(X), xi, rtol=0, atol=1e-10 * max(1.0, scale))
        np.testing.assert_allclose(
            sek3_log(X), _vee(np.real(scipy.linalg.logm(X))), rtol=0, atol=1e-8
        )


def test_adjoint_matches_numerical_derivative():
    """Ad_X ξ = d/dt log(X exp(t ξ) X⁻¹) at t = 0, by central differences."""
    rng = np.random.default_rng(0)
    R, cols = _random_state(rng)
    X = _group(R, cols)
    Ad = sek3_adjoint(X)
    h = 1e-6
    num = np.empty_like(Ad)
    Xi = np.linalg.inv(X)
    for i in range(Ad.shape[1]):
        e = np.zeros(Ad.shape[1])
        e[i] = h
        num[:, i] = (sek3_log(X @ sek3_exp(e) @ Xi) - sek3_log(X @ sek3_exp(-e) @ Xi)) / (2 * h)
    np.testing.assert_allclose(Ad, num, rtol=0, atol=1e-7)
    xi = rng.normal(size=Ad.shape[1])
    np.testing.assert_allclose(_wedge(Ad @ xi), X @ _wedge(xi) @ Xi, atol=1e-12)


# -- propagation -------------------------------------------------------------------------------
def _propagated_error(R, cols, w, a, xi, zeta, feet):
    """Error after one tick between the estimate (R, cols, biases b̂) and the truth
    exp(ξ)⁻¹ X̂ with biases b̂ − ζ, both propagated on the same readings."""
    Rt_X = sek3_exp(-xi[:21]) @ _group(R, cols)
    Rh, ch, _ = propagate(R, cols, w, a, DT, feet)
    Rt, ct, _ = propagate(Rt_X[:3, :3], Rt_X[:3, 3:].T, w + zeta[:3], a + zeta[3:], DT, feet)
    err = sek3_log(_group(Rh, ch) @ np.linalg.inv(_group(Rt, ct)))
    return np.r_[err, zeta]


def test_error_transition_matches_finite_differences():
    rng = np.random.default_rng(1)
    R, cols = _random_state(rng)
    feet = np.array([True, False, True, True])
    w, a = np.array([1.5, -2.0, 0.7]), np.array([0.5, -1.0, 9.0])
    _, _, Phi = propagate(R, cols, w, a, DT, feet)
    use = np.r_[0:9, 9:12, 15:21, 21:27]  # the feet in the state, and the rest
    h = 1e-6
    num = np.zeros((N_ERR, N_ERR))
    for i in use:
        e = np.zeros(N_ERR)
        e[i] = h
        up = _propagated_error(R, cols, w, a, e[:21], e[21:27], feet)
        dn = _propagated_error(R, cols, w, a, -e[:21], -e[21:27], feet)
        num[: len(up), i] = (up - dn) / (2 * h)
    np.testing.assert_allclose(Phi[np.ix_(use, use)], num[np.ix_(use, use)], rtol=0, atol=1e-8)
    assert np.abs(Phi[:, _BG_COLS]).max() > 1e-3  # the bias columns are not trivially zero
    # the AHRS's yaw error grows at its rate, apart from everything else
    ahrs = [_EA, _EA + 1]
    np.testing.assert_array_equal(Phi[np.ix_(ahrs, ahrs)], [[1.0, DT], [0.0, 1.0]])
    assert not Phi[np.ix_(ahrs, use)].any() and not Phi[np.ix_(use, ahrs)].any()


_BG_COLS = slice(21, 24)
_EA = 27  # the AHRS's yaw error, then its rate


def test_log_linear_property():
    """Without bias error the error evolves by Φ exactly, for a large error too, and Φ's
    invariant block is the same at every state and every reading."""
    rng = np.random.default_rng(2)
    feet = np.ones(4, dtype=bool)
    blocks = []
    for _ in range(3):
        R, cols = _random_state(rng)
        w, a = rng.normal(size=3) * 3, rng.normal(size=3) * 5
        _, _, Phi = propagate(R, cols, w, a, DT, feet)
        blocks.append(Phi[:21, :21])
        xi = rng.normal(size=21) * 0.5  # far beyond linearisation
        err = _propagated_error(R, cols, w, a, xi, np.zeros(6), feet)
        np.testing.assert_allclose(err[:21], Phi[:21, :21] @ xi, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(blocks[0], blocks[1])
    np.testing.assert_array_equal(blocks[0], blocks[2])


def _linear_ode_solution(R0, v0, p0, w, a, t):
    """Ṙ = R [ω]ₓ, v̇ = R a + g, ṗ = v for constant ω, a: a linear ODE in
    z = (vec R, v, p, 1), solved by scipy's expm (independent of the filter's Γ functions)."""
    W = _wedge(np.r_[w, 0.0, 0.0, 0.0])[:3, :3]
    M = np.zeros((16, 16))
    for r in range(3):  # rows of R: d/dt R[r, :] = R[r, :] W
        M[3 * r : 3 * r + 3, 3 * r : 3 * r + 3] = W.T
        M[9 + r, 3 * r : 3 * r + 3] = a  # v̇_r = R[r, :] a + g_r
        M[9 + r, 15] = G[r]
        M[12 + r, 9 + r] = 1.0
    z = scipy.linalg.expm(M * t) @ np.r_[R0.ravel(), v0, p0, 1.0]
    return z[:9].reshape(3, 3), z[9:12], z[12:15]


def test_noise_free_constant_imu_trajectory_is_reproduced(builtin_robot):
    """Constant body rate and specific force (the trunk's twist rate constant in its frame) for
    2 s: the propagation, and the whole filter with no foot in contact, land on the exact
    solution to 1e-9 (without the AHRS update: the readings hold no orientation)."""
    R0 = matrix_from_euler([0.1, -0.2, 0.3])
    v0, p0 = np.array([0.5, -0.2, 0.1]), np.array([1.0, 2.0, 0.3])
    w, a = np.array([0.3, -0.4, 0.8]), np.array([0.2, 0.1, 9.9])
    n = 400
    R_ex, v_ex, p_ex = _linear_ode_solution(R0, v0, p0, w, a, n * DT)
    R, cols = R0, np.zeros((6, 3))
    cols[0], cols[1] = v0, p0
    for _ in range(n):
        R, cols, _ = propagate(R, cols, w, a, DT)
    np.testing.assert_allclose(R, R_ex, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cols[0], v_ex, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cols[1], p_ex, rtol=0, atol=1e-9)

    kf = InEKF(builtin_robot, InEKFConfig(ahrs_update=False))  # the IMU alone
    x0 = np.zeros(12)
    x0[0:3] = [0.1, -0.2, 0.3]
    x0[3:6], x0[9:12], x0[6:9] = p0, v0, R0 @ w
    kf.reset(x0)
    q = builtin_robot.stand_pose
    imu = IMUReading(0.0, np.r_[1.0, 0, 0, 0], np.zeros(3), w, a)
    for k in range(n + 1):
        x = kf.step(SensorReading(k * DT, imu, q, np.zeros(12)), np.zeros(12), np.zeros(4))
    np.testing.assert_allclose(kf.R, R_ex, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[3:6], p_ex, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[9:12], v_ex, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[6:9], R_ex @ w, rtol=0, atol=1e-9)


# -- the 12-state output -----------------------------------------------------------------------
def test_output_covariance_is_the_first_order_map(builtin_robot, flat_log):
    """cov = T P Tᵀ + the gyro reading's noise, T checked against finite differences of the
    output under exp(ξ) X̂ and b̂ + ζ."""
    kf = InEKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(120):
        kf.step(*flat_log.inputs(k))
    gyro = flat_log.reading(119).imu.gyro_b

    def out(xi):
        X = sek3_exp(xi[:21]) @ _group(kf.R, kf.cols)
        x, cov = np.empty(12), np.empty((12, 12))
        b = kf.bias + xi[21:27]
        _output(X[:3, :3].copy(), X[:3, 3:].T.copy(), b, np.zeros((N_ERR, N_ERR)), gyro,
                kf.state[2], 0.0, x, cov)  # fmt: skip
        return x

    h = 1e-6
    T = np.empty((12, N_ERR))
    for i in range(N_ERR):
        e = np.zeros(N_ERR)
        e[i] = h
        T[:, i] = (out(e) - out(-e)) / (2 * h)
    cov = np.empty((12, 12))
    _output(kf.R, kf.cols, kf.bias, kf.P, gyro, kf.state[2], 0.0, np.empty(12), cov)
    np.testing.assert_allclose(cov, T @ kf.P @ T.T, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(
        kf.cov - cov, kf.config.omega_noise**2 * np.diag(np.r_[0, 0, 0, 0, 0, 0, 1, 1, 1, 0, 0, 0])
    )


# -- on simulated runs -------------------------------------------------------------------------
def _rmse(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=0))


def _errors(x: np.ndarray, truth: np.ndarray) -> np.ndarray:
    e = x - truth
    e[:, 0:3] = wrap_angle(e[:, 0:3])
    return e


def test_registered_and_tracks_a_trot(builtin_robot, flat_log):
    assert "inekf" in estimators.available()
    kf = estimators.make("inekf", builtin_robot)
    assert isinstance(kf, InEKF)
    x = replay(flat_log, kf)
    e = _errors(x, flat_log["true_state"])
    rmse = _rmse(e)
    lin = _rmse(_errors(replay(flat_log, estimators.make("linear_kf", builtin_robot)),
                        flat_log["true_state"]))  # fmt: skip
    assert np.isfinite(x).all() and kf.rejected_total == 0
    assert rmse[0:2].max() < 0.01  # roll, pitch (rad)
    assert rmse[5] < 0.01  # height (m)
    assert np.linalg.norm(rmse[9:12]) < 0.03  # velocity (m/s)
    assert np.linalg.norm(rmse[9:12]) < np.linalg.norm(lin[9:12])  # the linear KF's: 0.024


def test_feet_join_after_the_touchdown_delay_and_leave_at_lift_off(builtin_robot, flat_log):
    kf = InEKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    delay = kf.config.touchdown_delay
    contact = flat_log["contact"] > 0.5
    since = np.where(contact[0], np.inf, 0.0)  # legs in contact at the start are settled
    joined = 0
    for k in range(len(flat_log)):
        if k:
            since = np.where(contact[k], np.where(contact[k - 1], since + DT, 0.0), 0.0)
        before = kf.in_state.copy()
        kf.step(*flat_log.inputs(k))
        np.testing.assert_array_equal(kf.in_state, contact[k] & (since >= delay - 1e-9))
        joined += int((kf.in_state & ~before).sum())
        out = ~kf.in_state
        assert np.all(kf.P[9:21][np.repeat(out, 3)] == 0.0)  # a foot out of the state: no rows
    assert joined > 20


def test_replay_is_deterministic(builtin_robot, flat_log):
    a = replay(flat_log, InEKF(builtin_robot))
    b = replay(flat_log, InEKF(builtin_robot))
    np.testing.assert_array_equal(a, b)


def _nees(robot, seeds, seconds):
    """(len(seeds), ticks) NEES of the 12-state output at every tick of each truth-fed run."""
    from optistate_env.study.trial import run_trial

    out = []
    for seed in seeds:
        rec = run_trial("optistate_kf", "flat", seed, seconds, command="random",
                        feedback="truth", robot=robot, record=True)["recording"]  # fmt: skip
        kf = InEKF(robot)
        kf.reset(rec["true_state"][0])
        row = []
        for k in range(len(rec)):
            x = kf.step(*rec.inputs(k))
            e = _errors(x[None], rec["true_state"][k][None])[0]
            row.append(float(e @ np.linalg.solve(kf.cov, e)))
        out.append(row)
    return np.array(out)


def test_mean_nees_in_the_95_percent_band(builtin_robot):
    """20 independent 2 s flat trots (seeds 0–19): the mean NEES of the 12-state output, over
    the runs and the ticks of 0.5–2 s, lies in the two-sided 95 % band of χ²(20·12)/20 (the band
    of one instant; averaging a run's correlated ticks narrows the true band, so this is the
    permissive form). The mean at single instants is not in it throughout: it grows over a run
    (docs/estimation.md gives the figures)."""
    seeds, dof = range(20), 12
    nees = _nees(builtin_robot, seeds, 2.0)
    m = len(seeds)
    lo, hi = scipy.stats.chi2.ppf([0.025, 0.975], m * dof) / m
    mean = float(nees[:, 100:].mean())
    assert lo <= mean <= hi, (mean, lo, hi)


# -- bad input ---------------------------------------------------------------------------------
def _with_imu(reading: SensorReading, **changes) -> SensorReading:
    imu = reading.imu
    fields = {"gyro_b": imu.gyro_b, "accel_b": imu.accel_b} | changes
    return SensorReading(
        reading.time,
        IMUReading(imu.time, imu.quat_wxyz, imu.euler, fields["gyro_b"], fields["accel_b"]),
        reading.q,
        reading.dq,
    )


@pytest.mark.parametrize(("field", "reason"), [("gyro_b", "gyro"), ("accel_b", "accel")])
@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e4])
def test_bad_imu_readings_are_rejected_and_counted(builtin_robot, flat_log, field, reason, bad):
    kf = InEKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(100):
        reading, f, c = flat_log.inputs(k)
        if 40 <= k < 50:
            reading = _with_imu(reading, **{field: np.full(3, bad)})
        x = kf.step(reading, f, c)
        assert np.isfinite(x).all() and np.isfinite(kf.cov).all()
    assert kf.rejections[reason] == 10 and kf.rejected_total == 10
    assert abs(x[5] - flat_log["true_state"][99, 5]) < 0.02


def test_bad_encoders_are_rejected(builtin_robot, flat_log):
    kf = InEKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(100):
        reading, f, c = flat_log.inputs(k)
        if k in (30, 31):
            q = reading.q.copy()
            q[4] = np.nan
            reading = SensorReading(reading.time, reading.imu, q, reading.dq)
        x = kf.step(reading, f, c)
        assert np.isfinite(x).all()
    assert kf.rejections["joints"] == 2 and kf.rejected_total == 2


def test_wrong_inputs_and_settings_are_refused(builtin_robot, flat_log):
    kf = InEKF(builtin_robot)
    reading, f, c = flat_log.inputs(0)
    with pytest.raises(ValueError, match="forces_w"):
        kf.step(reading, f[:6], c)
    with pytest.raises(ValueError, match="contact"):
        kf.step(reading, f, c[:3])
    with pytest.raises(ValueError, match="x0"):
        kf.reset(np.full(12, np.nan))
    with pytest.raises(ValueError, match="contact_noise"):
        InEKFConfig(contact_noise=-1.0)
    with pytest.raises(ValueError, match="config"):
        InEKF(builtin_robot, config={"dt": 0.005})


def test_starts_without_x0_from_the_ahrs_and_the_feet(builtin_robot, flat_log):
    kf = InEKF(builtin_robot)
    x = replay(flat_log, kf, x0_from_truth=False)[:200]
    truth = flat_log["true_state"][:200]
    assert np.abs(wrap_angle(x[:, 0:2] - truth[:, 0:2])).max() < 0.05
    assert np.abs(x[:, 5] - truth[:, 5]).max() < 0.03


# -- the AHRS orientation update ------------------------------------------------------------------
def test_ahrs_innovation_jacobian_matches_finite_differences():
    """The AHRS innovation ``Log(R̂ R_mᵀ Rz(ê_a))`` at ``R̂ = Exp(ξ_R) R``, ``ê_a = e_a + ζ_a``
    with ``R_m = Rz(e_a) R`` is zero at the truth and its derivative is the update's ``H``:
    ``+I`` on ξ_R and ``+e_z`` on ζ_a (central differences)."""
    from optistate_env.estimation.inekf import _ahrs_innovation

    rng = np.random.default_rng(3)
    R, _ = _random_state(rng)
    e_a = 0.3
    Rz = matrix_from_euler(np.array([0.0, 0.0, e_a]))
    Rm = Rz @ R

    def y(d):  # d = (ξ_R (3), ζ_a)
        out = np.empty(3)
        _ahrs_innovation(sek3_exp(np.r_[d[:3], 0.0, 0.0, 0.0])[:3, :3] @ R, Rm, e_a + d[3], out)
        return out

    np.testing.assert_allclose(y(np.zeros(4)), 0.0, atol=1e-12)
    h = 1e-6
    num = np.empty((3, 4))
    for i in range(4):
        d = np.zeros(4)
        d[i] = h
        num[:, i] = (y(d) - y(-d)) / (2 * h)
    H = np.c_[np.eye(3), [0.0, 0.0, 1.0]]
    np.testing.assert_allclose(num, H, rtol=0, atol=1e-8)


def test_ahrs_update_holds_the_heading_and_can_be_turned_off(builtin_robot, flat_log):
    """With the AHRS update the yaw error stays within the AHRS's own (its drift over 4 s is a
    few mrad); without it the filter is the gyro-only one, and its yaw is not corrected."""
    truth = flat_log["true_state"]
    on = replay(flat_log, InEKF(builtin_robot))
    off = replay(flat_log, InEKF(builtin_robot, InEKFConfig(ahrs_update=False)))
    ahrs_err = np.abs(wrap_angle(flat_log["imu_euler"][:, 2] - truth[:, 2])).max()
    assert np.abs(wrap_angle(on[:, 2] - truth[:, 2])).max() < ahrs_err + 0.005
    assert np.abs(wrap_angle(on[:, 0:2] - truth[:, 0:2])).max() < 0.01
    assert not np.array_equal(on[:, 2], off[:, 2])


def test_bad_ahrs_readings_are_rejected_as_orientation(builtin_robot, flat_log):
    kf = InEKF(builtin_robot)
    kf.reset(flat_log["true_state"][0])
    for k in range(100):
        reading, f, c = flat_log.inputs(k)
        if 40 <= k < 45:
            imu = reading.imu
            bad = np.array([np.nan, 0.0, 0.0])
            reading = SensorReading(reading.time, IMUReading(imu.time, imu.quat_wxyz, bad,
                                    imu.gyro_b, imu.accel_b), reading.q, reading.dq)  # fmt: skip
        x = kf.step(reading, f, c)
        assert np.isfinite(x).all()
    assert kf.rejections["orientation"] == 5 and kf.rejected_total == 5


def test_feet_roll_with_the_shank():
    """The stance feet move as rolling spheres: ``(R̂ ω_shank) × (ρ e_z)`` a tick, the shank
    rate from the gyro and the hip, thigh and knee rates (hip about x, thigh and knee about the
    hip-rotated y)."""
    from optistate_env.estimation.inekf import _roll_feet

    R = matrix_from_euler(np.array([0.1, -0.2, 0.7]))
    cols = np.zeros((6, 3))
    feet = np.array([True, False, True, True])
    w = np.array([0.3, -0.5, 0.2])
    q = np.tile([0.2, 0.8, -1.6], 4)
    dq = np.tile([0.5, 2.0, -1.0], 4)
    legs = np.zeros((4, 7))
    legs[:, 0], legs[:, 1:4], legs[:, 4:7] = 0.02, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    _roll_feet(R, cols, feet, w, q, dq, legs, DT)
    Rx = matrix_from_euler(np.array([0.2, 0.0, 0.0]))
    om = R @ (w + 0.5 * np.array([1.0, 0.0, 0.0]) + 1.0 * Rx @ [0.0, 1.0, 0.0])
    expect = np.cross(om, [0.0, 0.0, 0.02]) * DT
    for j in range(4):
        np.testing.assert_allclose(cols[2 + j], expect if feet[j] else 0.0, atol=1e-15)
