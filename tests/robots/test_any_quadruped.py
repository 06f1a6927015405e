"""Robots of other sizes and conventions: the test robots of tests/assets/ load, stand at a pose
that passes every check, and stand 1 s in the world; a wrong keyframe is rejected with a
warning; a URDF gives the same kinematics as the MJCF of the same robot; bad models are refused
with the reason."""

from __future__ import annotations

import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from optistate_env.control.pd import JointPD
from optistate_env.robots import StandPoseWarning, load_robot, load_robot_model
from optistate_env.robots.robot import _self_collision
from optistate_env.robots.stand import HEIGHT_FRACTION, geometric_failures, torque_failure
from optistate_env.robots.urdf import prepare_urdf
from optistate_env.sim import World

ASSETS = Path(__file__).resolve().parents[1] / "assets"
SMALL, SHORT, HEAVY = (ASSETS / f"{n}.xml" for n in ("small_5kg", "short_9kg", "heavy_50kg"))
SHORT_URDF = ASSETS / "short_9kg.urdf"

# file -> (mass kg, thigh + calf m, torque limits hip/thigh/knee N m, stand-pose source)
FIGURES = {
    "small_5kg.xml": (5.0, 0.28, (6, 6, 10), "keyframe"),
    "short_9kg.xml": (9.016, 0.41, (17, 17, 26), "ik"),
    "heavy_50kg.xml": (50.0, 0.62, (80, 80, 120), "keyframe"),
    "short_9kg.urdf": (9.016, 0.41, (17, 17, 26), "ik"),
}


def _load(path: Path, **kw):
    """load_robot, letting short_9kg's expected keyframe warning pass (tested on its own)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "keyframe 'home' rejected", StandPoseWarning)
        return load_robot(path, **kw)


@pytest.fixture(scope="module", params=sorted(FIGURES))
def robot(request):
    return _load(ASSETS / request.param)


def test_figures_and_a_plausible_stand(robot):
    mass, leg, tau, source = FIGURES[robot.source.name]
    assert robot.mass == pytest.approx(mass, rel=1e-9)
    np.testing.assert_allclose(robot.torque_limit, list(tau) * 4)
    assert robot.stand_pose_source == source
    kin = robot.kinematics
    _, reach, _ = kin.leg_geometry()
    assert np.all(reach > leg) and np.all(reach < leg + 0.02)  # thigh + calf, hip offset
    q = robot.stand_pose
    assert geometric_failures(kin, q) == []
    assert _self_collision(robot, robot.compile(), q) is None
    assert torque_failure(kin, q, robot.mass, robot.torque_limit, robot.joint_names) is None
    lo, hi = HEIGHT_FRACTION
    assert lo * leg < robot.stand_height < hi * (leg + 0.05)


def test_stands_one_second_in_the_world(robot):
    world = World(robot=robot, terrain="flat", seed=0)
    scale = robot.mass / 12.7  # the built-in robot's standing gains, scaled with the mass
    pd = JointPD(60.0 * scale, 2.0 * np.sqrt(scale), robot.torque_limit)
    heights = []
    for _ in range(1000):
        q, dq = world.joint_state()
        world.step(pd(robot.stand_pose, q, dq))
        heights.append(world.true_state()[5])
    assert not world.fallen()
    assert min(heights) > 0.85 * robot.stand_height
    assert max(np.abs(world.true_state()[:2])) < 0.05  # level


def test_a_folded_keyframe_is_rejected_and_the_ik_pose_used():
    with pytest.warns(StandPoseWarning, match=r"keyframe 'home' rejected: stand height: .* 0\.16"):
        robot = load_robot(SHORT)
    assert robot.stand_pose_source == "ik"
    assert robot.stand_pose_reason.startswith("keyframe 'home' rejected: stand height")
    key = mujoco.MjModel.from_xml_path(str(SHORT)).key_qpos[0, 7:]
    assert np.max(np.abs(robot.stand_pose - key)) > 0.5
    # the solved pose keeps the model's knee directions (forward in front, backward behind)
    # and its joint signs (thigh and knee about -y: front thigh > 0, knee < 0; rear the reverse)
    kin, q = robot.kinematics, robot.stand_pose
    pin.forwardKinematics(kin.model, kin.data, kin._config(q))
    feet = kin.foot_positions(q)
    for i, leg in enumerate(robot.legs):
        knee = kin.data.oMi[kin.model.getJointId(leg.joints[2])].translation
        front = leg.name.startswith("F")
        assert (knee[0] > feet[i, 0]) == front, leg.name
        assert (q[3 * i + 1] > 0) == front and (q[3 * i + 2] < 0) == front, leg.name
    # load_robot_model makes the same decision without MuJoCo
    with pytest.warns(StandPoseWarning, match="stand height"):
        model = load_robot_model(SHORT)
    assert model.stand_pose_source == "ik"
    np.testing.assert_allclose(model.stand_pose, robot.stand_pose, atol=1e-12)


def _with_key(tmp_path: Path, xml: str, qpos: str, name: str = "bad.xml") -> Path:
    xml = re.sub(r'(<key name="home" qpos="[^"]*?1 0 0 0)[^"]*"', rf'\1  {qpos}"', xml)
    path = tmp_path / name
    path.write_text(xml)
    return path


@pytest.mark.parametrize(
    ("leg_q", "check"),
    [
        ("0 3.0 -0.6", "feet below hips"),  # thigh up: the feet above the hips
        ("0 -0.5 -0.6", "feet under hips"),  # the feet far in front of the hips
        ("0 1.25 -2.5", "stand height"),  # a deep crouch: 0.31 of the reach
        ("0 0.8 -2.9", "joint limits"),  # the knee past its range
    ],
)
def test_each_keyframe_check_names_itself(tmp_path, leg_q, check):
    path = _with_key(tmp_path, SMALL.read_text(), "  ".join([leg_q] * 4))
    with pytest.warns(StandPoseWarning, match=rf"keyframe 'home' rejected: .*{check}"):
        robot = load_robot(path)
    assert robot.stand_pose_source == "ik" and check in robot.stand_pose_reason
    assert geometric_failures(robot.kinematics, robot.stand_pose) == []


def test_a_self_colliding_keyframe_is_rejected(tmp_path):
    # a skirt on the trunk where the front-left knee sits in a deep crouch, clear of it at the
    # solved stand
    xml = SMALL.read_text().replace(
        '<site name="imu"',
        '<geom name="skirt" type="box" size="0.01 0.01 0.01" pos="0 0.08 -0.07"/>\n'
        '      <site name="imu"',
    )
    path = _with_key(tmp_path, xml, "  ".join(["0 1.05 -2.1"] * 4))
    with pytest.warns(StandPoseWarning, match=r"self-collision: .*skirt"):
        robot = load_robot(path)
    assert robot.stand_pose_source == "ik"
    assert _self_collision(robot, robot.compile(), robot.stand_pose) is None


def test_legs_that_cannot_stand_within_their_limits(tmp_path):
    # knees locked nearly straight: no pose puts the feet under the hips below full reach
    xml = re.sub(
        r'(name="\w\w_calf_joint" axis="0 1 0" range=")[^"]*"', r'\1-0.05 0.05"', SMALL.read_text()
    )
    xml = re.sub(r"<keyframe>.*</keyframe>", "", xml, flags=re.S)
    path = tmp_path / "locked.xml"
    path.write_text(xml)
    with pytest.raises(ValueError, match=r"cannot stand at any pose within the joint limits"):
        load_robot(path)


def test_a_robot_too_heavy_for_its_motors(tmp_path):
    xml = SMALL.read_text().replace('mass="2.8"', 'mass="60"')
    path = tmp_path / "heavy.xml"
    path.write_text(xml)
    with (
        pytest.warns(StandPoseWarning, match="torque: holding m g / 4"),
        pytest.raises(ValueError, match=r"cannot stand: .*torque: .*calf_joint .* N m > 10\.0"),
    ):
        load_robot(path)


# -- URDF ------------------------------------------------------------------------------------


def test_urdf_kinematics_equal_the_mjcf_ones():
    """pinocchio from the URDF, pinocchio from the MJCF, and the URDF through MuJoCo's import."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=StandPoseWarning)
        from_mjcf = load_robot_model(SHORT).kinematics
    from_urdf = load_robot_model(SHORT_URDF).kinematics
    simulated = _load(SHORT_URDF)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 12)
        p = from_mjcf.foot_positions(q)
        J = from_mjcf.jacobians(q)
        for kin in (from_urdf, simulated.kinematics):
            np.testing.assert_allclose(kin.foot_positions(q), p, rtol=0, atol=1e-9)
            np.testing.assert_allclose(kin.jacobians(q), J, rtol=0, atol=1e-9)
    m1, c1, i1 = from_mjcf.centroidal(np.zeros(12))
    m2, c2, i2 = from_urdf.centroidal(np.zeros(12))
    assert m2 == pytest.approx(m1, rel=1e-12)
    np.testing.assert_allclose(c2, c1, atol=1e-12)
    np.testing.assert_allclose(i2, i1, atol=1e-12)
    # and MuJoCo's feet of the imported URDF where pinocchio puts them
    model = simulated.compile()
    data = mujoco.MjData(model)
    idx = simulated.index(model)
    data.qpos[idx.joint_qpos] = q
    mujoco.mj_kinematics(model, data)
    feet_mj = data.geom_xpos[idx.foot_geoms] - data.xpos[idx.base_body]
    np.testing.assert_allclose(feet_mj, simulated.kinematics.foot_positions(q), atol=1e-9)


def _urdf(tmp_path: Path, edit, name: str = "robot.urdf") -> Path:
    root = ET.fromstring(SHORT_URDF.read_text())
    edit(root)
    path = tmp_path / name
    path.write_text(ET.tostring(root, encoding="unicode"))
    return path


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrs)


def _joint(root, name, kind, parent, child, xyz="0 0 0"):
    j = _sub(root, "joint", name=name, type=kind)
    _sub(j, "parent", link=parent)
    _sub(j, "child", link=child)
    _sub(j, "origin", xyz=xyz, rpy="0 0 0")
    if kind == "revolute":
        _sub(j, "axis", xyz="0 0 1")
        _sub(j, "limit", lower="-1", upper="1", effort="5", velocity="5")


def _link(root, name, mass="0.1"):
    link = _sub(root, "link", name=name)
    inertial = _sub(link, "inertial")
    _sub(inertial, "mass", value=mass)
    _sub(inertial, "inertia", ixx="1e-4", iyy="1e-4", izz="1e-4", ixy="0", ixz="0", iyz="0")
    return link


def test_urdf_meshes_missing(tmp_path):
    """Visual and collision meshes that are not there: kinematics for the estimators, primitive
    collisions for the simulator."""

    def meshes(root):
        for link in root.findall("link"):
            name = link.get("name")
            visual = ET.Element("visual")
            _sub(_sub(visual, "geometry"), "mesh", filename=f"package://short/meshes/{name}.dae")
            link.append(visual)
            if name.endswith(("_thigh", "trunk")):
                geometry = link.find("collision/geometry")
                for g in list(geometry):
                    geometry.remove(g)
                _sub(geometry, "mesh", filename=f"package://short/meshes/{name}.stl")

    path = _urdf(tmp_path, meshes)
    prepared = prepare_urdf(path)
    assert len(prepared.replaced_meshes) == 5 and "package://short/meshes/trunk.stl" in (
        prepared.replaced_meshes
    )
    model = load_robot_model(path)
    robot = _load(path)
    q = np.random.default_rng(0).uniform(-1.0, 1.0, 12)
    ref = load_robot_model(SHORT_URDF).kinematics.foot_positions(q)
    for kin in (model.kinematics, robot.kinematics):
        np.testing.assert_allclose(kin.foot_positions(q), ref, atol=1e-12)
    assert robot.mass == pytest.approx(9.016)
    compiled = robot.compile()
    kinds = {int(t) for t in compiled.geom_type}
    assert int(mujoco.mjtGeom.mjGEOM_MESH) not in kinds  # the trunk and thighs: primitives now


def test_urdf_extra_joints_set_aside_and_a_floating_root(tmp_path):
    def pan_tilt(root):
        _link(root, "pan")
        tilt = _link(root, "camera")
        _sub(_sub(_sub(tilt, "collision"), "geometry"), "box", size="0.03 0.06 0.03")
        _joint(root, "pan_joint", "revolute", "trunk", "pan", "0.12 0 0.05")
        _joint(root, "tilt_joint", "revolute", "pan", "camera")
        _sub(root, "link", name="world")
        _joint(root, "world_to_trunk", "floating", "world", "trunk")

    path = _urdf(tmp_path, pan_tilt)
    assert prepare_urdf(path).set_aside == ("pan_joint", "tilt_joint")
    robot = _load(path)
    model = robot.compile()
    assert model.njnt == 13 and model.nu == 12  # the free base and the legs' 12 hinges
    assert robot.mass == pytest.approx(9.216)
    assert robot.base_body == "trunk"


def test_urdf_root_link_not_the_trunk(tmp_path):
    def mount(root):
        _link(root, "mount", mass="1.0")
        _joint(root, "mount_joint", "revolute", "mount", "trunk")

    with pytest.raises(ValueError, match=r"root link 'mount' is not the trunk"):
        load_robot(_urdf(tmp_path, mount))
    with pytest.raises(ValueError, match=r"root link 'mount' is not the trunk"):
        load_robot_model(_urdf(tmp_path, mount))


def _drop_leg(root, leg="RR"):
    for e in list(root):
        if (e.get("name") or "").startswith(leg):
            root.remove(e)


def test_urdf_with_three_legs_or_a_leg_without_a_foot(tmp_path):
    with pytest.raises(ValueError, match=r"expected 4 legs .* found 3"):
        load_robot(_urdf(tmp_path, _drop_leg))

    def no_foot(root):
        foot = next(link for link in root.findall("link") if link.get("name") == "FL_foot")
        foot.remove(foot.find("collision"))

    with pytest.raises(ValueError, match=r"each ending in a link with a sphere collision"):
        load_robot_model(_urdf(tmp_path, no_foot))


def test_urdf_a_leg_with_two_joints(tmp_path):
    def weld_knee(root):
        knee = next(j for j in root.findall("joint") if j.get("name") == "RL_calf_joint")
        knee.set("type", "fixed")

    with pytest.raises(ValueError, match=r"found 3: .*set aside: \['RL_hip_joint', 'RL_thigh"):
        load_robot(_urdf(tmp_path, weld_knee))


def test_urdf_with_a_massless_base_link_fixed_to_the_trunk(tmp_path):
    """The common published layout: root ``base`` (no inertia) -> fixed joint -> ``trunk``."""

    def base_link(root):
        _sub(root, "link", name="base")
        _joint(root, "floating_base", "fixed", "base", "trunk")

    path = _urdf(tmp_path, base_link)
    robot, model = _load(path), load_robot_model(path)
    assert robot.base_body == model.base_body == "base"
    assert robot.mass == pytest.approx(9.016) and model.mass == pytest.approx(9.016)
    q = np.random.default_rng(1).uniform(-1.0, 1.0, 12)
    ref = load_robot_model(SHORT_URDF).kinematics
    for kin in (robot.kinematics, model.kinematics):
        np.testing.assert_allclose(kin.foot_positions(q), ref.foot_positions(q), atol=1e-12)
        np.testing.assert_allclose(kin.jacobians(q), ref.jacobians(q), atol=1e-12)
