"""ROS bags written with rosbags (standard message types) import; the round trip against the
substituted replay; a missing mapped topic, joint names not in the robot, a zero-norm
orientation, each refused with the topic named and nothing left behind."""

from __future__ import annotations

import numpy as np
import pytest

from optistate_env import estimators
from optistate_env.estimation.recording import replay
from optistate_env.logs import LogImportError, open_log
from optistate_env.logs.bag import default_topic_map, export_bag, import_bag
from optistate_env.logs.importer import with_substitutions


@pytest.mark.parametrize("version", [1, 2])
def test_bag_round_trip_without_orientation(tmp_path, sim_recording, robot_model, version):
    bag = tmp_path / ("log.bag" if version == 1 else "log")
    export_bag(sim_recording, robot_model, bag, version=version, orientation=False)
    meta = import_bag(bag, robot_model, tmp_path / "imported", default_topic_map(),
                      progress=False)  # fmt: skip
    assert meta["rows_read"] == 4 * len(sim_recording)
    assert meta["substitutions"]["orientation"].startswith("attitude filter")
    rec = open_log(tmp_path / "imported").recording()
    np.testing.assert_allclose(rec["true_state"], sim_recording["true_state"], atol=1e-9)
    substituted = with_substitutions(sim_recording, robot_model)
    for name in ("optistate_kf", "inekf"):
        a = replay(rec, estimators.make(name, robot_model))
        b = replay(substituted, estimators.make(name, robot_model))
        np.testing.assert_allclose(a, b, atol=1e-9, rtol=0, err_msg=name)


def test_bag_with_the_ahrs_and_a_pose_truth(tmp_path, sim_recording, robot_model):
    """The IMU's orientation is the AHRS (no substitution); a PoseStamped truth gets its
    velocity from the positions."""
    bag = tmp_path / "log"
    export_bag(sim_recording, robot_model, bag, version=2, orientation=True, truth="pose")
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
    assert types["/ground_truth"] == "geometry_msgs/msg/PoseStamped"
    assert types["/imu"] == "sensor_msgs/msg/Imu"
    meta = import_bag(bag, robot_model, tmp_path / "imported", default_topic_map(),
                      progress=False)  # fmt: skip
    assert "orientation" not in meta["substitutions"] and "ahrs" not in meta["lacks"]
    rec = open_log(tmp_path / "imported").recording()
    np.testing.assert_allclose(rec["imu_quat_wxyz"], sim_recording["imu_quat_wxyz"], atol=1e-12)
    np.testing.assert_allclose(rec["imu_euler"], sim_recording["imu_euler"], atol=1e-12)
    v, v_true = rec["true_state"][2:, 9:12], sim_recording["true_state"][2:, 9:12]
    assert np.median(np.abs(v - v_true)) < 0.05
    substituted = with_substitutions(sim_recording, robot_model, orientation=False)
    # a pose-only truth's velocities are differentiated: the estimators start from those
    substituted.columns["true_state"] = rec["true_state"]
    for name in ("optistate_kf", "linear_kf"):
        a = replay(rec, estimators.make(name, robot_model))
        b = replay(substituted, estimators.make(name, robot_model))
        np.testing.assert_allclose(a, b, atol=1e-9, rtol=0, err_msg=name)


def _refused(tmp_path, bag, robot, topics, match):
    with pytest.raises(LogImportError, match=match):
        import_bag(bag, robot, tmp_path / "out" / "imported", topics, progress=False)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_bag_refusals(tmp_path, sim_recording, robot_model):
    bag = tmp_path / "log"
    export_bag(sim_recording, robot_model, bag, version=2)
    topics = default_topic_map() | {"contact": "/feet"}
    _refused(tmp_path, bag, robot_model, topics, r"mapped topic contact: /feet is not in the bag")
    other = load_other_robot()
    _refused(tmp_path, bag, other, default_topic_map(),
             r"topic /joint_states, message 1: joint names .* are not joints")  # fmt: skip
    bad = dict(sim_recording.columns)
    bad["imu_quat_wxyz"] = bad["imu_quat_wxyz"].copy()
    bad["imu_quat_wxyz"][7] = 0.0
    from optistate_env.estimation.recording import Recording

    zero = tmp_path / "zero"
    export_bag(Recording(bad, sim_recording.meta), robot_model, zero, version=2)
    _refused(tmp_path, zero, robot_model, default_topic_map(),
             r"topic /imu, message 8: imu_quat_wxyz quaternion .* zero norm")  # fmt: skip


def load_other_robot():
    from optistate_env.robots import load_robot_model

    return load_robot_model("tests/assets/anymal_like.xml")
