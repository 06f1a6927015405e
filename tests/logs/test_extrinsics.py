"""IMU extrinsics (``imu_extrinsics=``): a log whose IMU is turned and off the IMU site, written
here with an independent forward transform (scipy's rotations), imports back to the site's
readings; identity extrinsics change nothing; bad values are refused naming the setting."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from optistate_env.cli import main
from optistate_env.estimation.recording import Recording
from optistate_env.logs import importer, open_log
from optistate_env.logs.csvlog import SENSOR_FILE, export_csv, import_csv
from optistate_env.logs.extrinsics import ImuExtrinsics

DT = 0.005  # the 200 Hz tick grid the CSVs below are sampled on
POSE = Rotation.from_euler("xyz", [0.4, -0.3, 2.1])  # b_R_s: the IMU frame in the trunk frame
R_B = np.array([0.12, -0.035, 0.06])  # m, the IMU's position from the IMU site, trunk frame
EXTRINSICS = {"quat_xyzw": POSE.as_quat().tolist(), "translation": R_B.tolist()}


def _to_imu_frame(gyro_b: np.ndarray, accel_b: np.ndarray, alpha_b: np.ndarray):
    """What an IMU at (POSE, R_B) reads, given the IMU site's gyro, specific force and the
    angular acceleration (all trunk frame): ω_s = b_R_sᵀ ω_b, a_s = b_R_sᵀ (a_b + α_b × r_b +
    ω_b × (ω_b × r_b)) (a rigid body's acceleration at a point off its origin)."""
    lever = np.cross(alpha_b, R_B) + np.cross(gyro_b, np.cross(gyro_b, R_B))
    return POSE.inv().apply(gyro_b), POSE.inv().apply(accel_b + lever)


def _sensor_csv(folder, t, gyro, accel):
    rows = np.zeros((len(t), 35))
    rows[:, 0], rows[:, 1:4], rows[:, 4:7] = t, gyro, accel
    rows[:, 31:35] = 1.0
    folder.mkdir(parents=True, exist_ok=True)
    np.savetxt(folder / SENSOR_FILE, rows, delimiter=",", fmt="%.17g")


def test_constant_rate_lever_arm_is_exact(tmp_path, robot_model):
    """Spinning at a constant rate (α = 0 exactly, so no finite difference enters): the trunk's
    gyro and specific force come back to 1e-12."""
    n = 400
    t = np.arange(n) * DT
    gyro_b = np.tile([0.7, -0.4, 1.3], (n, 1))
    accel_b = np.stack((np.sin(3 * t), 0.5 * np.cos(2 * t), 9.81 + 0.2 * t), axis=1)
    gyro_s, accel_s = _to_imu_frame(gyro_b, accel_b, np.zeros((n, 3)))
    assert np.abs(accel_s - POSE.inv().apply(accel_b)).max() > 0.1  # the lever arm matters
    _sensor_csv(tmp_path / "csv", t, gyro_s, accel_s)
    meta = import_csv(tmp_path / "csv", robot_model, tmp_path / "log", progress=False,
                      imu_extrinsics=EXTRINSICS)  # fmt: skip
    rec = open_log(tmp_path / "log").recording()
    assert len(rec) == n
    np.testing.assert_allclose(rec["gyro_b"], gyro_b, atol=1e-12, rtol=0)
    np.testing.assert_allclose(rec["accel_b"], accel_b, atol=1e-12, rtol=0)
    recorded = json.loads((tmp_path / "log" / "meta.json").read_text())["imu_extrinsics"]
    assert recorded == meta["imu_extrinsics"]
    np.testing.assert_allclose(recorded["quat_xyzw"], POSE.as_quat(), atol=1e-15)
    assert recorded["translation_m"] == R_B.tolist()


def test_a_simulated_recording_through_a_mounted_imu(
    tmp_path, sim_recording, robot_model, monkeypatch
):
    """The simulator's readings moved to a turned, offset IMU (α_b the backward difference of
    the site's gyro on the tick grid, the rule the importer documents, with the first tick
    taking the second's), exported and imported with that pose: the site's readings again.

    Tolerances: the gyro is one rotation and its inverse (a few ulp: 1e-12). The importer's α
    is differentiated from the recovered gyro, whose error ε ≲ 1e-14 rad/s gives an α error of
    at most 2ε / dt ≈ 4e-12 rad/s², times |r_b| = 0.14 m: far below the 1e-9 m/s² asserted
    (the rest is rounding of ω × (ω × r), ≲ 1e-13)."""
    rec = sim_recording
    gyro_b, accel_b = rec["gyro_b"], rec["accel_b"]
    alpha_b = np.empty_like(gyro_b)
    alpha_b[1:] = (gyro_b[1:] - gyro_b[:-1]) / DT
    alpha_b[0] = alpha_b[1]
    gyro_s, accel_s = _to_imu_frame(gyro_b, accel_b, alpha_b)
    mounted = Recording({**rec.columns, "gyro_b": gyro_s, "accel_b": accel_s}, dict(rec.meta))
    export_csv(mounted, robot_model, tmp_path / "mounted")
    import_csv(tmp_path / "mounted", robot_model, tmp_path / "log", progress=False,
               imu_extrinsics=EXTRINSICS)  # fmt: skip
    back = open_log(tmp_path / "log").recording()
    assert np.abs(alpha_b).max() > 1.0  # a walking trunk: α matters at this lever arm
    np.testing.assert_allclose(back["gyro_b"], gyro_b, atol=1e-12, rtol=0)
    np.testing.assert_allclose(back["accel_b"], accel_b, atol=1e-9, rtol=0)
    # before the attitude filter: it sees the site's readings, as for the unmounted log
    export_csv(rec, robot_model, tmp_path / "site")
    import_csv(tmp_path / "site", robot_model, tmp_path / "site_log", progress=False)
    site = open_log(tmp_path / "site_log").recording()
    np.testing.assert_allclose(back["imu_quat_wxyz"], site["imu_quat_wxyz"], atol=1e-9, rtol=0)
    # α carries over the importer's chunks: small chunks give the same bits
    monkeypatch.setattr(importer, "GRID_CHUNK", 37)
    import_csv(tmp_path / "mounted", robot_model, tmp_path / "chunked", progress=False,
               imu_extrinsics=EXTRINSICS)  # fmt: skip
    chunked = open_log(tmp_path / "chunked").recording()
    for k in ("gyro_b", "accel_b"):
        np.testing.assert_array_equal(chunked[k], back[k], err_msg=k)
    # without the extrinsics the mounted log reads wrong: the test would see them ignored
    import_csv(tmp_path / "mounted", robot_model, tmp_path / "raw", progress=False)
    assert np.abs(open_log(tmp_path / "raw").recording()["gyro_b"] - gyro_b).max() > 0.1


def test_identity_extrinsics_change_nothing(tmp_path, sim_recording, robot_model):
    export_csv(sim_recording, robot_model, tmp_path / "csv")
    import_csv(tmp_path / "csv", robot_model, tmp_path / "plain", progress=False)
    identity = {"quat_xyzw": [0, 0, 0, 1], "translation": [0, 0, 0]}
    assert main(["import", f"path={tmp_path / 'csv'}", f"out={tmp_path / 'identity'}",
                 "progress=false", f"imu_extrinsics={json.dumps(identity)}"]) == 0  # fmt: skip
    plain, ident = open_log(tmp_path / "plain"), open_log(tmp_path / "identity")
    assert plain.meta["imu_extrinsics"] is None
    assert ident.meta["imu_extrinsics"]["quat_xyzw"] == [0.0, 0.0, 0.0, 1.0]
    files = sorted(p.name for p in (tmp_path / "plain" / "columns").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "identity" / "columns").iterdir())
    for name in files:
        a = (tmp_path / "plain" / "columns" / name).read_bytes()
        assert a == (tmp_path / "identity" / "columns" / name).read_bytes(), name


def test_a_log_orientation_becomes_the_trunks(robot_model):
    """An AHRS orientation of the IMU frame (a bag's Imu.orientation) → the trunk's:
    w_R_b = w_R_s b_R_sᵀ."""
    w_R_b = Rotation.from_euler("xyz", np.random.default_rng(0).uniform(-1, 1, (20, 3)))
    w_q_s = (w_R_b * POSE).as_quat()[:, [3, 0, 1, 2]]  # (w, x, y, z)
    got = ImuExtrinsics(**EXTRINSICS).trunk_orientation(w_q_s)
    want = w_R_b.as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(got * np.sign(got[:, :1] * want[:, :1]), want, atol=1e-12)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ({"quat_xyzw": [0, 0, 0, 2]}, r"imu_extrinsics.quat_xyzw: expected a unit quaternion"),
        ({"quat_xyzw": [0, 0, 0.707, 0.707]}, r"unit quaternion .* norm 0.99984"),
        ({"quat_xyzw": [0, 0, 0]}, r"imu_extrinsics.quat_xyzw: expected 4 finite numbers, got 3"),
        ({"quat_xyzw": [0, 0, float("nan"), 1]}, r"imu_extrinsics.quat_xyzw: .*finite.*nan"),
        ({"quat_xyzw": [0, 0, 0, 1], "translation": [0.1, 0]}, r"translation: expected 3"),
        ({"quat_xyzw": [0, 0, 0, 1], "translation": [0, float("inf"), 0]}, r"translation.*inf"),
        ({"quat_xyzw": [0, 0, 0, 1], "translation": "0.1"}, r"translation: expected 3"),
        ({"quat_xyzw": ["a", 0, 0, 1]}, r"imu_extrinsics.quat_xyzw: expected 4 finite"),
        ({"translation": [0, 0, 0]}, r"imu_extrinsics: quat_xyzw: .* is required"),
        ({"quat_xyzw": [0, 0, 0, 1], "rpy": [0, 0, 0]}, r"imu_extrinsics: unknown keys \['rpy'\]"),
        ([0, 0, 0, 1, 0, 0, 0], r"imu_extrinsics: expected a mapping"),
    ],
)
def test_refuses_bad_extrinsics(tmp_path, robot_model, value, match):
    _sensor_csv(tmp_path / "csv", np.arange(10) * DT, np.zeros((10, 3)), np.zeros((10, 3)))
    with pytest.raises(ValueError, match=match):
        import_csv(tmp_path / "csv", robot_model, tmp_path / "log", progress=False,
                   imu_extrinsics=value)  # fmt: skip
    assert not (tmp_path / "log").exists()


def test_the_command_refuses_bad_extrinsics(tmp_path, caplog):
    _sensor_csv(tmp_path / "csv", np.arange(10) * DT, np.zeros((10, 3)), np.zeros((10, 3)))
    code = main(["import", f"path={tmp_path / 'csv'}", f"out={tmp_path / 'log'}",
                 "progress=false", "imu_extrinsics={quat_xyzw: [1, 1, 0, 0]}"])  # fmt: skip
    assert code == 2
    assert "imu_extrinsics.quat_xyzw: expected a unit quaternion" in caplog.text
    assert not (tmp_path / "log").exists()
