"""The compiled linear KF against a plain-NumPy copy of the filter (dense matrices, one NumPy
expression per equation of ``linear_kf``'s docstring), tick by tick: state, covariance and
rejection counts, over trots with contact switches and bad readings of every kind the filter
screens. ``flat_log`` (conftest) is a 4 s truth-fed trot on flat ground, seed 0."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from optistate_env.estimation.linear_kf import LinearKF, LinearKFConfig
from optistate_env.rotations import matrix_from_euler, wrap_angle

GRAVITY = np.array([0.0, 0.0, -9.81])


class ReferenceLinearKF:
    """The linear KF in dense NumPy: ``s`` (18,), ``P`` (18, 18), ``cov`` (12, 12), rejections."""

    def __init__(self, robot, config: LinearKFConfig, Q: np.ndarray, R: np.ndarray) -> None:
        self.kin, self.c, self.Q, self.R = robot.kinematics, config, Q, R
        self.foot_radius = np.array([leg.foot_radius for leg in robot.legs])
        self.p_stand = np.array(self.kin.foot_positions(robot.stand_pose))
        H = np.zeros((28, 18))
        for i in range(4):
            H[3 * i : 3 * i + 3, 0:3] = -np.eye(3)  # p_rel = p_foot − r
            H[3 * i : 3 * i + 3, 6 + 3 * i : 9 + 3 * i] = np.eye(3)
            H[12 + 3 * i : 15 + 3 * i, 3:6] = np.eye(3)  # v_leg = v
            H[24 + i, 8 + 3 * i] = 1.0  # foot_z = p_foot_z
        self.H = H
        self.leg_of_row = np.r_[
            np.repeat(np.arange(4), 3), np.repeat(np.arange(4), 3), np.arange(4)
        ]

    def reset(self, x0: np.ndarray | None) -> None:
        c = self.c
        self.rejections = dict.fromkeys(LinearKF.rejection_reasons, 0)
        self.slips = 0
        self.aligned, self.started = x0 is not None, False
        x0 = np.zeros(12) if x0 is None else np.asarray(x0, dtype=float)
        self.s = np.r_[x0[3:6], x0[9:12], np.zeros(12)]
        self.P = np.diag(np.repeat([c.p0_position, c.p0_velocity, c.p0_foot], [3, 3, 12]))
        self.theta, self.w_R_b = x0[0:3].copy(), matrix_from_euler(x0[0:3])
        self.gyro_b = self.w_R_b.T @ x0[6:9]
        self.in_contact, self.since_touchdown = np.zeros(4), np.full(4, np.inf)

    def step(self, reading, contact: np.ndarray) -> np.ndarray:
        c, scr, imu = self.c, self.c.screening, reading.imu
        # trust: the contact clipped (NaN: swing), ramped up after each reference touchdown
        cc = np.nan_to_num(np.clip(contact, 0.0, 1.0), nan=0.0)
        if self.started:
            self.since_touchdown[(cc > 0.5) & (self.in_contact <= 0.5)] = 0.0
        self.in_contact = cc
        ramp = np.minimum(self.since_touchdown / c.touchdown_ramp, 1.0) if c.touchdown_ramp else 1
        trust = cc * ramp
        self.since_touchdown += c.dt
        # screening: the last valid orientation and rate are held
        e = np.asarray(imu.euler)
        if np.all(np.abs(e[:2]) <= scr.tilt_limit) and np.isfinite(e[2]):
            self.theta = np.r_[e[:2], self.theta[2] + wrap_angle(e[2] - self.theta[2])]
            self.w_R_b = matrix_from_euler(e)
        else:
            self.rejections["orientation"] += 1
        if np.all(np.abs(imu.gyro_b) <= scr.gyro_limit):
            self.gyro_b = np.array(imu.gyro_b)
        else:
            self.rejections["gyro"] += 1
        a_w = np.zeros(3)
        if np.all(np.abs(imu.accel_b) <= scr.accel_limit):
            a_w = self.w_R_b @ imu.accel_b + GRAVITY
        else:
            self.rejections["accel"] += 1
        fk_ok = np.all(np.abs(reading.q) <= scr.joint_limit) and np.all(
            np.abs(reading.dq) <= scr.joint_rate_limit
        )
        if fk_ok:
            p_b, pdot_b, _ = self.kin.foot_state(reading.q, reading.dq)
        else:
            self.rejections["joints"] += 1
            p_b = self.p_stand
        R_wb = self.w_R_b
        p_rel = p_b @ R_wb.T
        if not self.started:
            if not self.aligned:
                stance = cc > 0.5 if np.any(cc > 0.5) else np.ones(4, dtype=bool)
                self.s[2] = np.mean(self.foot_radius[stance] - p_rel[stance, 2])
            self.s[6:] = (self.s[0:3] + p_rel).ravel()
            self.started = True
        else:
            saved = self.s.copy(), self.P.copy()
            # predict: F = I + ΔT (ṙ = v), swing feet's process noise inflated
            F = np.eye(18)
            F[0:3, 3:6] = c.dt * np.eye(3)
            self.s = F @ self.s + np.r_[np.zeros(3), c.dt * a_w, np.zeros(12)]
            gq = np.r_[np.ones(6), np.repeat(1 + (1 - trust) * (c.swing_q_scale - 1), 3)]
            self.P = F @ self.P @ F.T + self.Q * np.sqrt(np.outer(gq, gq))
            if fk_ok:
                v_leg = -np.array(
                    [R_wb @ (pdot_b[i] + np.cross(self.gyro_b, p_b[i])) for i in range(4)]
                )
                z = np.r_[p_rel.ravel(), v_leg.ravel(), c.ground_height + self.foot_radius]
                good = (np.abs(v_leg).max(axis=1) <= scr.velocity_limit) & (
                    np.abs(p_rel).max(axis=1) <= scr.height_limit
                )
                self.rejections["odometry"] += int(np.sum(~good))
                use = (
                    good[self.leg_of_row]
                    & np.r_[np.ones(24, bool), [c.foot_height_measurement] * 4]
                )
                # slip gate: a leg in contact whose velocity (x, y) disagrees with the
                # prediction is out of contact for this tick (swing R, swing foot noise)
                g_leg = 1 + (1 - trust) * (c.swing_r_scale - 1)
                for i in range(4):
                    if c.slip_gate is None or trust[i] <= 0 or not good[i]:
                        continue
                    a = 12 + 3 * i
                    Sv = self.P[3:5, 3:5] + self.R[a : a + 2, a : a + 2] * g_leg[i]
                    d = v_leg[i, :2] - self.s[3:5]
                    if d @ np.linalg.solve(Sv, d) > c.slip_gate:
                        self.slips += 1
                        g_leg[i] = c.swing_r_scale
                        f = slice(6 + 3 * i, 9 + 3 * i)
                        self.P[f, f] += self.Q[f, f] * (c.swing_q_scale - gq[6 + 3 * i])
                if use.any():
                    gr = g_leg[self.leg_of_row][use]
                    H, Rm = self.H[use], self.R[np.ix_(use, use)] * np.sqrt(np.outer(gr, gr))
                    S = H @ self.P @ H.T + Rm
                    K = self.P @ H.T @ np.linalg.inv(S)
                    self.s = self.s + K @ (z[use] - H @ self.s)
                    A = np.eye(18) - K @ H
                    P = A @ self.P @ A.T + K @ Rm @ K.T  # Joseph form
                    self.P = 0.5 * (P + P.T)
            if not (np.isfinite(self.s).all() and np.isfinite(self.P).all()):
                self.s, self.P = saved
                self.rejections["numerical"] += 1
        rv = np.r_[3:6, 9:12]  # (r, v) in the 12-state layout
        self.cov = np.diag(np.r_[c.theta_var, np.zeros(3), np.full(3, c.omega_var), np.zeros(3)])
        self.cov[np.ix_(rv, rv)] = self.P[0:6, 0:6]
        return np.r_[self.theta, self.s[0:3], R_wb @ self.gyro_b, self.s[3:6]]


def _with(reading, imu=None, **fields):
    if imu:
        fields["imu"] = dataclasses.replace(reading.imu, **imu)
    return dataclasses.replace(reading, **fields)


def _bad_inputs(log, k: int):
    """Tick ``k``'s inputs, with one bad reading of each kind at its own ticks."""
    r, c = log.reading(k), np.array(log["contact"][k], dtype=float)
    q, dq = np.array(r.q), np.array(r.dq)
    if k % 41 == 7:
        r = _with(r, imu={"gyro_b": np.array([np.nan, 0.0, 0.0])})
    if k % 43 == 9:
        r = _with(r, imu={"accel_b": np.array([0.0, 1e6, 0.0])})
    if k % 47 == 11:
        r = _with(r, imu={"euler": np.array([0.0, np.inf, 0.0])})
    if k % 53 == 13:
        q[4] = np.nan
        r = _with(r, q=q)
    if k % 59 == 17:
        dq[7] = 1e4  # beyond the encoder rate limit
        r = _with(r, dq=dq)
    if k % 61 == 19:
        dq[1:3] = 90.0  # in the encoder's range, but the leg velocity is absurd
        r = _with(r, dq=dq)
    if k % 31 == 5:
        c[2] = np.nan  # reads as swing
    if k % 37 == 3:
        c[0] = 1.7  # clipped
    return r, log["forces_w"][k], c


@pytest.mark.parametrize("bad", [False, True], ids=["clean", "bad_inputs"])
@pytest.mark.parametrize("aligned", [True, False], ids=["x0", "no_x0"])
@pytest.mark.parametrize(
    "config",
    [
        LinearKFConfig(),
        LinearKFConfig(foot_height_measurement=True, touchdown_ramp=0.0),
        LinearKFConfig(slip_gate=0.02),  # the gate fires on this walk
        LinearKFConfig(slip_gate=None),
    ],
    ids=["default", "foot_height_no_ramp", "tight_slip_gate", "no_slip_gate"],
)
def test_compiled_filter_matches_the_numpy_reference(builtin_robot, flat_log, config, aligned, bad):
    kf = LinearKF(builtin_robot, config)
    ref = ReferenceLinearKF(builtin_robot, config, kf.Q, kf.R)
    x0 = flat_log["true_state"][0] if aligned else None
    kf.reset(x0)
    ref.reset(x0)
    n = 400
    contact = flat_log["contact"][:n] > 0.5
    assert np.any(contact[1:] & ~contact[:-1]) and np.any(~contact[1:] & contact[:-1])
    worst = 0.0
    for k in range(n):
        reading, forces, c = _bad_inputs(flat_log, k) if bad else flat_log.inputs(k)
        x = kf.step(reading, forces, c)
        x_ref = ref.step(reading, c)
        worst = max(worst, np.abs(x - x_ref).max(), np.abs(kf.P - ref.P).max())
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9, err_msg=f"tick {k}")
        np.testing.assert_allclose(kf.s, ref.s, rtol=0, atol=1e-9, err_msg=f"tick {k}")
        np.testing.assert_allclose(kf.P, ref.P, rtol=1e-9, atol=1e-15, err_msg=f"tick {k}")
        np.testing.assert_allclose(kf.cov, ref.cov, rtol=1e-9, atol=1e-15, err_msg=f"tick {k}")
        assert kf.rejections == ref.rejections, f"tick {k}"
        assert kf.slip_rejections == ref.slips, f"tick {k}"
    np.testing.assert_array_equal(kf.P, kf.P.T)
    if bad:
        assert all(kf.rejections[r] > 0 for r in ("orientation", "gyro", "accel", "joints"))
        assert kf.rejections["odometry"] > 0 and kf.rejections["numerical"] == 0
    assert worst < 1e-9
    if config.slip_gate is not None and config.slip_gate < 0.1:
        assert kf.slip_rejections > 5
