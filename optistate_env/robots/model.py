"""A robot model through pinocchio alone: what the estimators need, with no MuJoCo installed.

:func:`optistate_env.robots.load_robot` loads a quadruped for simulation and needs MuJoCo (it
edits the model through :class:`mujoco.MjSpec`). A filter on a real robot needs only the robot's
kinematics, mass, inertia, leg order and standing pose; :func:`load_robot_model` builds those
from the same MJCF with ``pinocchio.buildModelFromMJCF`` and the MJCF text itself, and returns a
:class:`RobotModel` that the estimators (:mod:`optistate_env.estimation`) take wherever they take
a :class:`~optistate_env.robots.robot.Robot`.

What it reads: the free-flyer base; four legs, each a chain of three one-dof joints hanging off
the base, named by their joint or body names (``FL``/``LF``/``front_left`` …) or, where the names
say nothing, by the hip's side (x > 0 front, y > 0 left) in the neutral pose; each leg's foot, a
sphere geom of the last body (one named ``*foot*`` where there are several), with its ``pos`` and
``size`` resolved through the MJCF's default classes (pinocchio's geometry parser does not apply
a class's ``pos``); the joint limits; the standing pose from a keyframe named ``home``,
``stand``, ``standing``, ``init`` or ``default`` that passes the geometric checks of
:mod:`optistate_env.robots.stand`, else solved as the MuJoCo loader does (which also checks
self-collision and the motors' torque). A URDF is read the same way once
:func:`~optistate_env.robots.urdf.prepare_urdf` has checked and rewritten it (no mesh files
needed; each foot is the leg's sphere collision). The tests check it against
:func:`~optistate_env.robots.load_robot` on the built-in robot, and the URDF's kinematics against
the same robot's MJCF.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

from optistate_env.conventions import LEG_NAMES
from optistate_env.robots.kinematics import Kinematics
from optistate_env.robots.legs import LegSpec, leg_from_name
from optistate_env.robots.stand import STAND_KEYFRAMES, StandPose, choose_stand_pose
from optistate_env.robots.urdf import is_urdf, prepare_urdf

__all__ = ["BUILTIN_ROBOT", "RobotModel", "builtin_robot_path", "load_robot_model"]

BUILTIN_ROBOT = "builtin"


def builtin_robot_path() -> Path:
    """Path of the built-in Go1-class quadruped MJCF shipped with the package."""
    return Path(str(resources.files("optistate_env.robots") / "assets" / "quadruped.xml"))


class RobotModel:
    """The estimator-facing part of a robot (no MuJoCo): legs, kinematics, mass, stand pose.

    Attributes (as on :class:`~optistate_env.robots.robot.Robot`):
        name: model name.
        source: path the MJCF or URDF was loaded from.
        legs: four :class:`~optistate_env.robots.legs.LegSpec` in the order FL, FR, RL, RR.
        base_body: name of the floating base body.
        joint_names: (12,) joint names, legs FL, FR, RL, RR × (hip, thigh, knee).
        joint_range: (12, 2) rad, (lower, upper); ±inf where the joint is unlimited.
        mass: total mass, kg.
        stand_pose: (12,) joint angles of the nominal standing pose, rad
            (:mod:`optistate_env.robots.stand`, its geometric checks).
        stand_pose_source: ``"keyframe"``, ``"ik"`` or ``"argument"``.
        stand_pose_reason: the keyframe's name, or why the keyframe was rejected or absent.
        stand_height: base height above flat ground in that pose (feet touching), m.
        kinematics: the pinocchio :class:`~optistate_env.robots.kinematics.Kinematics`.
    """

    def __init__(
        self,
        *,
        name: str,
        source: Path,
        xml: str,
        legs: tuple[LegSpec, ...],
        base_body: str,
        joint_range: np.ndarray,
        stand_pose: np.ndarray | None = None,
        keyframe: tuple[str, np.ndarray] | None = None,
        urdf: str | None = None,
    ) -> None:
        self.name = name
        self.source = source
        self._xml = xml
        self._urdf = urdf
        self.legs = legs
        self.base_body = base_body
        self.joint_names: tuple[str, ...] = tuple(j for leg in legs for j in leg.joints)
        self.joint_range = np.asarray(joint_range, dtype=float)
        self.kinematics = Kinematics(self)
        self.mass = float(sum(inertia.mass for inertia in self.kinematics.model.inertias))
        if stand_pose is not None:
            stand = StandPose(np.asarray(stand_pose, dtype=float), "argument", "given")
        else:
            stand = choose_stand_pose(self.kinematics, keyframe, stacklevel=4)
        self.stand_pose = stand.q
        self.stand_pose_source = stand.source
        self.stand_pose_reason = stand.reason
        feet_b = self.kinematics.foot_positions(self.stand_pose)
        radius = np.array([leg.foot_radius for leg in legs])
        self.stand_height = float(np.mean(-feet_b[:, 2] + radius))

    def mjcf_xml(self) -> str:
        """The MJCF text the model was built from (for a URDF: the URDF, as :meth:`urdf_xml`)."""
        return self._xml

    def urdf_xml(self) -> str | None:
        """The prepared URDF text the model was built from
        (:func:`~optistate_env.robots.urdf.prepare_urdf`), None for an MJCF."""
        return self._urdf

    def __repr__(self) -> str:
        return f"RobotModel({self.name!r}, mass={self.mass:.2f} kg, source={self.source})"


def load_robot_model(
    path: str | Path | None = None, *, stand_pose: np.ndarray | None = None
) -> RobotModel:
    """Build a :class:`RobotModel` from an MJCF or URDF file with pinocchio (``None`` or
    ``"builtin"``: the built-in robot). A URDF needs no mesh files: it is prepared by
    :func:`~optistate_env.robots.urdf.prepare_urdf` and given a free-flyer base at its root link.
    ``stand_pose`` (12,) overrides the keyframe / solved standing pose.

    Warns:
        StandPoseWarning: the stand keyframe fails a geometric check; the pose is solved.

    Raises:
        ValueError: the file cannot be parsed, or is not a quadruped as the module describes.
    """
    if path is None or str(path) == BUILTIN_ROBOT:
        path = builtin_robot_path()
    path = Path(path)
    urdf = prepare_urdf(path) if path.is_file() and is_urdf(path) else None
    try:
        if urdf is not None:
            xml = urdf.text
            model = pin.buildModelFromXML(xml, pin.JointModelFreeFlyer())
        else:
            xml = path.read_text()
            model = pin.buildModelFromMJCF(str(path))
            root = ET.fromstring(xml)
    except Exception as exc:  # OSError, pinocchio's std::exception wrappers, ParseError
        raise ValueError(f"{path}: could not build a pinocchio model: {exc}") from exc
    if model.njoints < 2 or model.joints[1].shortname() != "JointModelFreeFlyer":
        raise ValueError(f"{path}: expected a free-floating base (a <freejoint> on the trunk)")
    bodies: dict[int, str] = {}  # joint id -> name of the body it moves (not the fixed ones)
    for f in model.frames:
        if f.type == pin.FrameType.BODY:
            bodies.setdefault(f.parentJoint, f.name)
    base_body = bodies[1]
    hips = [j for j in range(2, model.njoints) if model.parents[j] == 1]
    if len(hips) != 4:
        raise ValueError(f"{path}: expected four legs on the base, found {len(hips)}")
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    base_pose = data.oMi[1]
    legs: dict[str, LegSpec] = {}
    for hip in hips:
        chain = [hip]
        while len(chain) < 4:
            kids = [j for j in range(2, model.njoints) if model.parents[j] == chain[-1]]
            if not kids:
                break
            if len(kids) > 1:
                raise ValueError(f"{path}: leg at {model.names[hip]!r} branches")
            chain.append(kids[0])
        if len(chain) != 3 or any(model.joints[j].nq != 1 for j in chain):
            raise ValueError(
                f"{path}: expected each leg to be three one-dof joints, got "
                f"{[model.names[j] for j in chain]}"
            )
        names = [model.names[j] for j in chain] + [bodies[j] for j in chain]
        found = {leg_from_name(n) for n in names} - {None}
        if len(found) == 1:
            leg = found.pop()
        else:
            hip_b = base_pose.actInv(data.oMi[hip]).translation
            leg = ("F" if hip_b[0] > 0 else "R") + ("L" if hip_b[1] > 0 else "R")
        if leg in legs:
            raise ValueError(f"{path}: expected one leg each of {LEG_NAMES}, found two {leg} legs")
        if urdf is not None:
            foot = urdf.feet[[tuple(c) for c in urdf.legs].index(tuple(names[:3]))]
            foot_geom, foot_body, foot_pos = foot.geom, foot.link, foot.pos
            foot_radius = foot.radius
        else:
            foot_body = bodies[chain[2]]
            foot_geom, foot_pos, foot_radius = _foot_sphere(root, foot_body, path)
        legs[leg] = LegSpec(
            name=leg,
            joints=tuple(model.names[j] for j in chain),
            bodies=tuple(bodies[j] for j in chain),
            foot_geom=foot_geom,
            foot_body=foot_body,
            foot_pos_body=foot_pos,
            foot_radius=foot_radius,
        )
    ordered = tuple(legs[n] for n in LEG_NAMES)
    joint_names = [j for leg in ordered for j in leg.joints]
    idx_q = [model.joints[model.getJointId(n)].idx_q for n in joint_names]
    lo, hi = model.lowerPositionLimit[idx_q], model.upperPositionLimit[idx_q]
    joint_range = np.column_stack(
        [np.where(lo < -1e10, -np.inf, lo), np.where(hi > 1e10, np.inf, hi)]
    )
    keyframe = next(
        (
            (item.key(), np.asarray(item.data())[idx_q])
            for item in model.referenceConfigurations
            if item.key().lower() in STAND_KEYFRAMES
        ),
        None,
    )
    return RobotModel(
        name=model.name or path.stem,
        source=path,
        xml=xml,
        legs=ordered,
        base_body=base_body,
        joint_range=joint_range,
        stand_pose=stand_pose,
        keyframe=keyframe,
        urdf=urdf.text if urdf is not None else None,
    )


def _foot_sphere(root: ET.Element, body_name: str, path: Path) -> tuple[str, tuple, float]:
    """(name, pos (3,) in the body frame, radius) of the foot sphere of body ``body_name``."""
    parents = {child: parent for parent in root.iter() for child in parent}
    body = next((b for b in root.iter("body") if b.get("name") == body_name), None)
    if body is None:
        raise ValueError(f"{path}: body {body_name!r} not found in the MJCF")
    spheres = [
        g for g in body.findall("geom") if _attr(root, parents, g, "type") in (None, "sphere")
    ]
    named = [g for g in spheres if "foot" in (g.get("name") or "").lower()]
    if not (named or spheres):
        raise ValueError(f"{path}: expected a sphere geom (the foot) on body {body_name!r}")
    g = (named or spheres)[0]
    pos = tuple(float(v) for v in (_attr(root, parents, g, "pos") or "0 0 0").split())
    size = _attr(root, parents, g, "size")
    if size is None:
        raise ValueError(f"{path}: the foot geom of body {body_name!r} has no size")
    return g.get("name") or f"{body_name}_foot", pos, float(size.split()[0])


def _attr(root: ET.Element, parents: dict, geom: ET.Element, key: str) -> str | None:
    """A geom attribute as MJCF resolves it: its own, else its class's defaults (the geom's
    ``class``, else the nearest enclosing body's ``childclass``, else ``main``), inner first."""
    if geom.get(key) is not None:
        return geom.get(key)
    cls, node = geom.get("class"), parents.get(geom)
    while cls is None and node is not None:
        cls, node = node.get("childclass"), parents.get(node)
    defaults = {d.get("class", "main"): d for d in root.iter("default")}
    d = defaults.get(cls or "main")
    while d is not None and d.tag == "default":
        g = d.find("geom")
        if g is not None and g.get(key) is not None:
            return g.get(key)
        d = parents.get(d)
    return None
