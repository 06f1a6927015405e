"""CSV export and import: the round trip against the substituted replay, the benchmark layout,
resampling, logs without truth, and bad input (named by file and row, nothing left behind)."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env import estimators
from optistate_env.estimation.recording import replay
from optistate_env.logs import LogImportError, open_log
from optistate_env.logs.csvlog import SENSOR_FILE, TRUTH_FILE, export_csv, import_csv
from optistate_env.logs.importer import with_substitutions
from optistate_env.rotations import matrix_from_euler, quat_wxyz_from_euler

ESTIMATORS = ("optistate_kf", "linear_kf", "inekf")


def _imported(tmp_path, rec, robot, **kw):
    export_csv(rec, robot, tmp_path / "csv")
    import_csv(tmp_path / "csv", robot, tmp_path / "log", progress=False, **kw)
    return open_log(tmp_path / "log")


def test_round_trip_gives_the_substituted_replay(tmp_path, sim_recording, robot_model):
    lg = _imported(tmp_path, sim_recording, robot_model)
    rec = lg.recording()
    assert len(rec) == len(sim_recording)
    for k in ("gyro_b", "accel_b", "joint_pos", "joint_vel", "contact", "true_state"):
        np.testing.assert_allclose(rec[k], sim_recording[k], atol=1e-12, rtol=0, err_msg=k)
    assert np.isnan(rec["command"]).all()
    assert lg.meta["forces"] == "static_split"
    assert set(lg.meta["lacks"]) >= {"ahrs", "mpc_forces", "command", "depth"}
    assert "ground_truth" not in lg.meta["lacks"]
    substituted = with_substitutions(sim_recording, robot_model)
    for name in ESTIMATORS:
        a = replay(rec, estimators.make(name, robot_model))
        b = replay(substituted, estimators.make(name, robot_model))
        assert np.isfinite(a).all()
        np.testing.assert_allclose(a, b, atol=1e-9, rtol=0, err_msg=name)
    # the substitution changed what the KF saw: the test would see a wrong substitution
    live = replay(sim_recording, estimators.make("optistate_kf", robot_model))
    assert np.abs(live - replay(rec, estimators.make("optistate_kf", robot_model))).max() > 1e-3


def _benchmark_files(folder, rec, velocity_frame="world", header=True):
    """The public benchmark's layout exactly: 35 sensor columns, 11 truth columns."""
    folder.mkdir(parents=True, exist_ok=True)
    t = rec["time"][:, None]
    sensor = np.concatenate(
        (t, rec["gyro_b"], rec["accel_b"], rec["joint_pos"], rec["joint_vel"], rec["contact"]),
        axis=1,
    )
    x = rec["true_state"]
    quat = np.array([quat_wxyz_from_euler(e) for e in x[:, :3]])
    v = x[:, 9:12]
    if velocity_frame == "body":
        v = np.array([matrix_from_euler(e).T @ vw for e, vw in zip(x[:, :3], v, strict=True)])
    truth = np.concatenate((t, x[:, 3:6], quat[:, [1, 2, 3, 0]], v), axis=1)
    head = ["timestamp", "imu_wx", "imu_wy", "imu_wz", "imu_ax", "imu_ay", "imu_az"]
    head += [f"joint_pos_{i}" for i in range(12)] + [f"joint_vel_{i}" for i in range(12)]
    head += [f"contact_{i}" for i in range(4)]
    np.savetxt(folder / SENSOR_FILE, sensor, delimiter=",", fmt="%.17g",
               header=",".join(head) if header else "", comments="")  # fmt: skip
    gt_head = "timestamp,px,py,pz,qx,qy,qz,qw,vx,vy,vz"
    np.savetxt(folder / TRUTH_FILE, truth, delimiter=",", fmt="%.17g",
               header=gt_head if header else "", comments="")  # fmt: skip
    return folder


@pytest.mark.parametrize(("frame", "header"), [("world", True), ("body", False)])
def test_benchmark_layout(tmp_path, sim_recording, robot_model, frame, header):
    folder = _benchmark_files(tmp_path / "bench", sim_recording, frame, header)
    meta = import_csv(folder, robot_model, tmp_path / "log", gt_velocity_frame=frame,
                      progress=False)  # fmt: skip
    rec = open_log(tmp_path / "log").recording()
    x, y = rec["true_state"], sim_recording["true_state"]
    np.testing.assert_allclose(x[:, :6], y[:, :6], atol=1e-9)
    np.testing.assert_allclose(x[:, 9:12], y[:, 9:12], atol=1e-9)
    # no angular velocity in the layout: the orientation's backward difference, a tick late
    lag = np.abs(x[2:, 6:9] - 0.5 * (y[1:-1, 6:9] + y[2:, 6:9]))
    assert np.median(lag) < 0.05, np.median(lag)
    assert meta["rows_read"] == 2 * len(sim_recording)


def test_resampling_interpolates_and_holds(tmp_path, robot_model):
    """400 Hz samples offset by 1 ms, onto the 200 Hz grid: a linear signal exactly, contacts
    the latest sample at or before each tick."""
    n = 801
    t = 10.0 + 0.001 + np.arange(n) * 0.0025
    rows = np.zeros((n, 35))
    rows[:, 0] = t
    rows[:, 6] = 9.81  # accel z
    rows[:, 7:19] = 0.3 + 0.5 * (t[:, None] - 10.0)  # joint angles, linear in time
    rows[:, 31:35] = (np.arange(n) // 3 % 2)[:, None]  # contact toggles every 3 samples
    (tmp_path / "csv").mkdir()
    np.savetxt(tmp_path / "csv" / SENSOR_FILE, rows, delimiter=",", fmt="%.17g")
    meta = import_csv(tmp_path / "csv", robot_model, tmp_path / "log", progress=False)
    rec = open_log(tmp_path / "log").recording()
    assert meta["time_origin"] == t[0] and meta["dt"] == 0.005
    grid = t[0] + np.arange(len(rec)) * 0.005
    assert len(rec) == 401
    expected = np.repeat(0.3 + 0.5 * (grid[:, None] - 10.0), 12, axis=1)
    np.testing.assert_allclose(rec["joint_pos"], expected, atol=1e-12)
    held = rows[np.searchsorted(t, grid + 1e-12, side="right") - 1, 31:35]
    np.testing.assert_array_equal(rec["contact"], held)
    assert "ground_truth" in meta["lacks"]
    assert np.isnan(rec["true_state"]).all()
    # standing still: the attitude filter stays level, the static split carries the weight
    assert np.abs(rec["imu_euler"]).max() < 1e-6
    stance = rec["contact"].sum(axis=1) > 0
    np.testing.assert_allclose(
        rec["forces_w"][stance].reshape(-1, 4, 3)[:, :, 2].sum(axis=1), robot_model.mass * 9.81
    )


def _sensor_rows(n=50):
    rows = np.zeros((n, 35))
    rows[:, 0] = np.arange(n) * 0.005
    rows[:, 6] = 9.81
    rows[:, 31:35] = 1.0
    return rows


def _write_rows(path, rows, fmt="%.17g"):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, delimiter=",", fmt=fmt)


def _assert_refused(tmp_path, robot, match, **kw):
    out = tmp_path / "out" / "log"
    with pytest.raises(LogImportError, match=match):
        import_csv(tmp_path / "csv", robot, out, progress=False, **kw)
    assert not out.exists()
    assert not list((tmp_path / "out").glob("*")), "a half-written folder was left"


def test_refuses_a_column_count_mismatch(tmp_path, robot_model):
    _write_rows(tmp_path / "csv" / SENSOR_FILE, _sensor_rows()[:, :34])
    _assert_refused(tmp_path, robot_model, r"sensor_data.csv, row 1: 34 columns, expected 35")
    lines = [",".join(map(repr, r)) for r in _sensor_rows().tolist()]
    lines[7] += ",1.0"
    (tmp_path / "csv" / SENSOR_FILE).write_text("\n".join(lines) + "\n")
    _assert_refused(tmp_path, robot_model, r"sensor_data.csv, row 8: 36 columns, expected 35")


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda r: r.__setitem__((10, 0), r[9, 0]), r"row 11: timestamp .* duplicates"),
        (lambda r: r.__setitem__((20, 0), r[18, 0]), r"row 21: timestamp .* goes back"),
        (lambda r: r.__setitem__((30, 5), np.nan), r"row 31: accel_b has a missing"),
    ],
    ids=["duplicate", "non-monotonic", "nan"],
)
def test_refuses_bad_rows(tmp_path, robot_model, edit, match):
    rows = _sensor_rows()
    edit(rows)
    _write_rows(tmp_path / "csv" / SENSOR_FILE, rows)
    _assert_refused(tmp_path, robot_model, r"sensor_data.csv, " + match)


def test_refuses_text_and_zero_norm_quaternions(tmp_path, robot_model):
    lines = [",".join(map(repr, r)) for r in _sensor_rows().tolist()]
    lines[4] = lines[4].replace("9.81", "oops", 1)
    (tmp_path / "csv").mkdir()
    (tmp_path / "csv" / SENSOR_FILE).write_text("\n".join(lines) + "\n")
    _assert_refused(tmp_path, robot_model, r"sensor_data.csv, row 5: accel_b has a missing")
    _write_rows(tmp_path / "csv" / SENSOR_FILE, _sensor_rows())
    truth = np.zeros((50, 11))
    truth[:, 0] = np.arange(50) * 0.005
    truth[:, 7] = 1.0
    truth[12, 4:8] = 0.0
    _write_rows(tmp_path / "csv" / TRUTH_FILE, truth)
    _assert_refused(tmp_path, robot_model, r"groundtruth.csv, row 13: quat_wxyz quaternion")


def test_refuses_joint_names_not_in_the_robot(tmp_path, robot_model):
    _write_rows(tmp_path / "csv" / SENSOR_FILE, _sensor_rows())
    names = list(robot_model.joint_names)
    names[3] = "LF_HAA"
    _assert_refused(tmp_path, robot_model, r"joint names \['LF_HAA'\] are not joints", joints=names)


def test_refuses_a_non_empty_output_folder(tmp_path, robot_model):
    _write_rows(tmp_path / "csv" / SENSOR_FILE, _sensor_rows())
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="exists and is not empty"):
        import_csv(tmp_path / "csv", robot_model, tmp_path / "out", progress=False)
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["keep.txt"]


def test_torque_columns_give_the_forces(tmp_path, sim_recording, robot_model):
    """47 columns: the forces come from the torques (the statics the sim's MPC forces make,
    at the orientation the importer's attitude filter gives), and the report says so."""
    import pinocchio as pin

    from optistate_env.rotations import matrix_from_quat_wxyz, quat_wxyz_to_xyzw

    rec = sim_recording
    quat = with_substitutions(rec, robot_model)["imu_quat_wxyz"]
    kin = robot_model.kinematics
    model, data = kin.model, kin.model.createData()
    stance = rec["contact"] > 0.5
    f_w = rec["forces_w"] * np.repeat(stance, 3, axis=1)
    tau = np.empty((len(rec), 12))
    for k in range(len(rec)):
        _, _, J = kin.foot_state(rec["joint_pos"][k], np.zeros(12))
        cfg = pin.neutral(model)
        cfg[kin._idx_q], cfg[3:7] = rec["joint_pos"][k], quat_wxyz_to_xyzw(quat[k])
        g = pin.computeGeneralizedGravity(model, data, cfg)[kin._idx_v]
        R = matrix_from_quat_wxyz(quat[k])
        for leg in range(4):
            sl = slice(3 * leg, 3 * leg + 3)
            tau[k, sl] = g[sl] - J[leg].T @ (R.T @ f_w[k, sl])
    export_csv(rec, robot_model, tmp_path / "csv", torques=tau)
    meta = import_csv(tmp_path / "csv", robot_model, tmp_path / "log", progress=False)
    assert meta["forces"] == "joint_torques" and meta["forces_singular_ticks"] == 0
    lg = open_log(tmp_path / "log")
    np.testing.assert_allclose(lg.recording()["forces_w"], f_w, atol=1e-7)
    np.testing.assert_allclose(lg.columns["joint_torque"], tau, atol=1e-12)
