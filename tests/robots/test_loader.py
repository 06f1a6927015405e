"""Robot loading: the built-in robot, a second robot unlike it, explicit maps and bad MJCF."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from optistate_env.robots import LEG_NAMES, load_robot
from optistate_env.robots.robot import DEPTH_CAMERA, IMU_SITE, MOTOR_PREFIX

from ..conftest import SECOND_ROBOT


def test_builtin_robot_is_go1_class(builtin_robot):
    r = builtin_robot
    assert 12.0 < r.mass < 13.5
    assert [leg.name for leg in r.legs] == list(LEG_NAMES)
    assert r.joint_names[:3] == ("FL_hip_joint", "FL_thigh_joint", "FL_calf_joint")
    np.testing.assert_allclose(r.torque_limit, [23.7, 23.7, 35.55] * 4)
    model = r.compile()
    thigh = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "FL_thigh")
    calf = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "FL_calf")
    assert np.isclose(np.linalg.norm(model.body_pos[calf]), 0.213)
    assert model.body_parentid[calf] == thigh
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "depth")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    optical_axis = -data.cam_xmat[cam].reshape(3, 3)[:, 2]  # cameras look along -z
    np.testing.assert_allclose(optical_axis, [np.sqrt(0.5), 0.0, -np.sqrt(0.5)], atol=1e-6)
    assert 0.25 < r.stand_height < 0.32


def _assert_torque_motors(robot):
    model = robot.compile()
    assert model.nu == 12
    for i, joint in enumerate(robot.joint_names):
        a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{MOTOR_PREFIX}_{joint}")
        assert a == i  # actuators in the project's leg order
        assert model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
        assert model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        assert model.actuator_gainprm[a, 0] == 1.0
        assert model.actuator_trnid[a, 0] == mujoco.mj_name2id(
            model, mujoco.mjtObj.mjOBJ_JOINT, joint
        )


def test_second_robot_differs_and_maps_by_name(second_robot):
    r = second_robot
    assert r.name == "anymal_like"
    # LF/RF/LH/RH names land in the project's FL, FR, RL, RR order
    assert [leg.joints[0] for leg in r.legs] == ["LF_HAA", "RF_HAA", "LH_HAA", "RH_HAA"]
    assert [leg.foot_geom for leg in r.legs] == ["LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"]
    assert r.mass == pytest.approx(28.0)
    assert r.imu_site == IMU_SITE and r.camera == DEPTH_CAMERA  # added by the loader
    np.testing.assert_allclose(r.torque_limit, 40.0)  # from the position actuators' forcerange
    _assert_torque_motors(r)
    src = mujoco.MjModel.from_xml_path(str(SECOND_ROBOT))
    assert all(src.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE for a in range(src.nu))


def test_builtin_has_torque_motors(builtin_robot):
    _assert_torque_motors(builtin_robot)


def test_legs_found_by_geometry_when_names_say_nothing(tmp_path):
    xml = SECOND_ROBOT.read_text()
    for old, new in {"LF": "alpha", "RF": "bravo", "LH": "charlie", "RH": "delta"}.items():
        xml = xml.replace(old, new)
    path = tmp_path / "anon.xml"
    path.write_text(xml)
    r = load_robot(path)
    assert [leg.joints[0] for leg in r.legs] == [
        "alpha_HAA",
        "bravo_HAA",
        "charlie_HAA",
        "delta_HAA",
    ]


def test_explicit_leg_map(tmp_path):
    leg_map = {
        "FL": {"joints": ["LF_HAA", "LF_HFE", "LF_KFE"], "foot": "LF_FOOT"},
        "FR": {"joints": ["RF_HAA", "RF_HFE", "RF_KFE"]},
        "RL": {"joints": ["LH_HAA", "LH_HFE", "LH_KFE"]},
        "RR": {"joints": ["RH_HAA", "RH_HFE", "RH_KFE"]},
    }
    r = load_robot(SECOND_ROBOT, leg_map=leg_map)
    assert r.legs[2].joints == ("LH_HAA", "LH_HFE", "LH_KFE")
    bad = dict(leg_map)
    bad["FL"] = {"joints": ["LF_HAA", "LF_HFE"]}
    with pytest.raises(ValueError, match="expected 3 joint names"):
        load_robot(SECOND_ROBOT, leg_map=bad)
    with pytest.raises(ValueError, match="expected keys"):
        load_robot(SECOND_ROBOT, leg_map={"FL": leg_map["FL"]})


def _edited(tmp_path: Path, xml: str) -> Path:
    p = tmp_path / "robot.xml"
    p.write_text(xml)
    return p


def _drop_leg(xml: str, leg: str) -> str:
    lines = xml.splitlines()
    start = next(i for i, line in enumerate(lines) if f'<body name="{leg}_HIP"' in line)
    indent = lines[start].index("<")
    end = next(
        i for i in range(start + 1, len(lines)) if lines[i].startswith(" " * indent + "</body>")
    )
    kept = lines[:start] + lines[end + 1 :]
    return "\n".join(line for line in kept if f'joint="{leg}_' not in line)


def test_wrong_number_of_legs(tmp_path):
    with pytest.raises(ValueError, match=r"expected 12 hinge joints \(4 legs × 3\), found 9"):
        load_robot(_edited(tmp_path, _drop_leg(SECOND_ROBOT.read_text(), "LH")))


def test_wrong_number_of_joints_per_leg(tmp_path):
    xml = SECOND_ROBOT.read_text()
    # move RF's knee joint into LF's shank: legs of 4 and 2 hinges
    xml = re.sub(r'<joint name="RF_KFE"[^>]*/>', "", xml)
    xml = xml.replace(
        '<joint name="LF_KFE"',
        '<joint name="RF_KFE" axis="1 0 0"/>\n            <joint name="LF_KFE"',
    )
    with pytest.raises(ValueError, match=r"expected 4 legs of 3 hinge joints.*\[2, 3, 3, 4\]"):
        load_robot(_edited(tmp_path, xml))


def test_no_free_joint(tmp_path):
    xml = SECOND_ROBOT.read_text().replace("<freejoint/>", "")
    with pytest.raises(ValueError, match=r"expected exactly one free joint.*found 0"):
        load_robot(_edited(tmp_path, xml))


def test_missing_feet(tmp_path):
    xml = re.sub(r'<geom name="RH_FOOT"[^>]*/>', "", SECOND_ROBOT.read_text())
    with pytest.raises(ValueError, match="expected a sphere foot geom below joint 'RH_KFE'"):
        load_robot(_edited(tmp_path, xml))


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ValueError, match="robot MJCF not found"):
        load_robot(tmp_path / "nope.xml")
    with pytest.raises(ValueError, match="could not parse robot MJCF"):
        load_robot(_edited(tmp_path, "<mujoco><worldbody><body></mujoco>"))


def test_slide_joints_rejected(tmp_path):
    xml = SECOND_ROBOT.read_text().replace(
        '<joint name="LF_HAA" axis="1 0 0"', '<joint name="LF_HAA" type="slide" axis="1 0 0"'
    )
    with pytest.raises(ValueError, match="expected only hinge joints"):
        load_robot(_edited(tmp_path, xml))
