"""The gyro + AHRS heading oracle (study/heading.py) on a recorded trot with its sensors rewritten:
drifts it must undo, and the path it must give back."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env.estimation.recording import Recording
from optistate_env.rotations import matrix_from_euler
from optistate_env.study.heading import heading_oracle, oracle_trajectory
from optistate_env.study.trial import run_trial


@pytest.fixture(scope="module")
def walk(builtin_robot) -> Recording:
    return run_trial("truth", "flat", 0, 4.0, command="random", feedback="truth",
                     robot=builtin_robot, record=True)["recording"]  # fmt: skip


def _with_sensors(rec: Recording, gyro_bias_z: float, ahrs_drift: float) -> Recording:
    """``rec`` with a noise-free gyro (true body rates + a constant z bias) and an AHRS whose
    yaw is the truth's plus ``ahrs_drift · t``."""
    truth, t = rec["true_state"], rec["time"]
    cols = {k: np.array(v) for k, v in rec.columns.items()}
    cols["gyro_b"] = np.array([matrix_from_euler(x[0:3]).T @ x[6:9] for x in truth])
    cols["gyro_b"][:, 2] += gyro_bias_z
    cols["imu_euler"] = truth[:, 0:3].copy()
    cols["imu_euler"][:, 2] += ahrs_drift * (t - t[0])
    return Recording(cols, dict(rec.meta))


def test_opposite_drifts_cancel_in_the_fusion(walk):
    # the gyro's yaw runs ahead at b, the AHRS's behind at the same rate: with equal priors the
    # oracle splits the difference, so its heading beats either sensor's by far
    b = 0.003
    rec = _with_sensors(walk, gyro_bias_z=b, ahrs_drift=-b)
    yaw = heading_oracle(rec)
    err_end = abs(yaw[-1] - np.unwrap(walk["true_state"][:, 2])[-1])
    span = walk["time"][-1] - walk["time"][0]
    assert err_end < 0.15 * b * span  # either sensor alone: b · span
    # one sensor drifting, the other exact: the oracle follows the exact one... partly, by its
    # priors: its error lies between none and the drifting sensor's
    yaw_end = np.unwrap(walk["true_state"][:, 2])[-1]
    one = abs(heading_oracle(_with_sensors(walk, b, 0.0))[-1] - yaw_end)
    assert 0.0 < one < b * span


def test_true_heading_gives_back_the_true_path(walk):
    est = oracle_trajectory(walk, np.unwrap(walk["true_state"][:, 2]))
    truth = walk["true_state"]
    # left-rectangle integration of the true velocity at 200 Hz over 4 s: millimetres
    assert np.max(np.abs(est[:, 3:5] - truth[:, 3:5])) < 5e-3
    assert np.array_equal(est[:, 5:], truth[:, 5:])
    # and a heading error turns the path: 0.1 rad throughout turns it about its start
    turned = oracle_trajectory(walk, np.unwrap(truth[:, 2]) + 0.1)
    c, s = np.cos(0.1), np.sin(0.1)
    d = est[:, 3:5] - truth[0, 3:5]
    assert np.allclose(turned[:, 3:5] - truth[0, 3:5], d @ np.array([[c, s], [-s, c]]), atol=1e-12)
    assert np.linalg.norm(turned[-1, 3:5] - est[-1, 3:5]) > 0.05 * np.linalg.norm(d[-1])


def test_a_one_tick_recording_is_refused(walk):
    cols = {k: np.asarray(v)[:1] for k, v in walk.columns.items()}
    with pytest.raises(ValueError, match=">= 2 ticks"):
        heading_oracle(Recording(cols, {}))
