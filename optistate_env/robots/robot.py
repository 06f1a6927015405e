"""Loading a quadruped MJCF or URDF into one robot object: every name resolved once, legs FL, FR,
RL, RR.

A robot is any MJCF with a free-floating base, four legs of three hinge joints each and one foot
geom per leg, or a URDF that MuJoCo's import turns into one (:mod:`optistate_env.robots.urdf`:
the floating base added at the root link, joints outside the legs fixed, missing meshes replaced
by primitives). Its standing pose is a keyframe that passes the checks of
:mod:`optistate_env.robots.stand` (here with self-collision and the motors' static torque), else
solved. :func:`load_robot` finds the legs by name (``FL``/``FR``/``RL``/``RR``,
``LF``/``RF``/``LH``/``RH``, ``front_left`` …), by geometry where the names say nothing, or from an
explicit mapping; it replaces whatever actuators the model has by torque motors, and adds an IMU
site and a depth camera where the model has none. The edited :class:`mujoco.MjSpec` is the single
source for both the simulator and the pinocchio model (:mod:`optistate_env.robots.kinematics`).

Names are resolved to ids against a compiled model by :meth:`Robot.index`, once per compiled
world (terrain geoms shift geom ids, so indices belong to the world, not to the robot).
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from optistate_env.conventions import LEG_NAMES
from optistate_env.robots.kinematics import Kinematics
from optistate_env.robots.legs import LegSpec, leg_from_name
from optistate_env.robots.model import BUILTIN_ROBOT, builtin_robot_path
from optistate_env.robots.stand import (
    STAND_KEYFRAMES,
    StandPose,
    choose_stand_pose,
    torque_failure,
)
from optistate_env.robots.urdf import is_urdf, prepare_urdf
from optistate_env.rotations import quat_wxyz_from_matrix

__all__ = [
    "Robot",
    "RobotIndex",
    "load_robot",
]

log = logging.getLogger(__name__)


# Names of what the loader adds to a model that lacks it.
IMU_SITE = "optistate_imu"
DEPTH_CAMERA = "optistate_depth"
SENSOR_GYRO = "optistate_gyro"
SENSOR_ACCEL = "optistate_accel"
SENSOR_QUAT = "optistate_quat"
MOTOR_PREFIX = "optistate_motor"

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)

DEFAULT_TORQUE_LIMIT = 33.5  # N m, used (with a warning) when a model states no limit at all


@dataclass(frozen=True)
class RobotIndex:
    """Ids and addresses of a robot inside one compiled :class:`mujoco.MjModel`."""

    base_body: int
    free_qpos: int  # qpos address of the free joint (7 entries: pos, quat wxyz)
    free_dof: int  # dof address of the free joint (6 entries: lin vel world, ang vel body)
    joint_qpos: np.ndarray  # (12,) qpos addresses, legs FL, FR, RL, RR × (hip, thigh, knee)
    joint_dof: np.ndarray  # (12,) dof addresses
    actuators: np.ndarray  # (12,) actuator ids, same order
    foot_geoms: np.ndarray  # (4,)
    foot_bodies: np.ndarray  # (4,)
    robot_geoms: np.ndarray  # every geom of the robot's bodies
    robot_bodies: np.ndarray  # every body of the robot (base subtree)
    imu_site: int
    camera: int
    gyro_adr: int  # sensordata addresses (3 entries each, quat 4)
    accel_adr: int
    quat_adr: int


class Robot:
    """A quadruped ready to simulate: an edited MjSpec plus its resolved structure.

    Attributes:
        name: model name.
        source: path the MJCF was loaded from.
        spec: the edited :class:`mujoco.MjSpec` (torque motors, IMU sensors, depth camera). Worlds
            copy it before adding terrain; do not edit it in place.
        legs: four :class:`LegSpec` in the order FL, FR, RL, RR.
        base_body: name of the floating base body.
        joint_names: (12,) hinge names, legs FL, FR, RL, RR × (hip, thigh, knee).
        torque_limit: (12,) N m, symmetric limits of the torque motors.
        joint_range: (12, 2) rad, (lower, upper); ±inf where the joint is unlimited.
        joint_damping: (12,) N m s/rad, the model's viscous joint damping (MJCF ``damping``).
        joint_friction: (12,) N m, the model's dry joint friction (MJCF ``frictionloss``).
        mass: total mass, kg.
        stand_pose: (12,) joint angles of the nominal standing pose, rad
            (:mod:`optistate_env.robots.stand`).
        stand_pose_source: where it came from: ``"keyframe"``, ``"ik"`` or ``"argument"``.
        stand_pose_reason: why: the keyframe's name, or why the keyframe was rejected or absent.
        stand_height: base height above flat ground in that pose (feet touching), m.
    """

    def __init__(
        self,
        *,
        name: str,
        source: Path,
        spec: mujoco.MjSpec,
        legs: tuple[LegSpec, ...],
        base_body: str,
        torque_limit: np.ndarray,
        joint_range: np.ndarray,
        stand_pose: np.ndarray | None = None,
        keyframe: tuple[str, np.ndarray] | None = None,
        imu_site: str = IMU_SITE,
        camera: str = DEPTH_CAMERA,
    ) -> None:
        self.name = name
        self.imu_site = imu_site
        self.camera = camera
        self.source = source
        self.spec = spec
        self.legs = legs
        self.base_body = base_body
        self.joint_names: tuple[str, ...] = tuple(j for leg in legs for j in leg.joints)
        self.torque_limit = np.asarray(torque_limit, dtype=float)
        self.joint_range = np.asarray(joint_range, dtype=float)
        self._xml = spec.to_xml()
        model = self.compile()
        self.mass = float(np.sum(model.body_mass))
        dofs = [model.jnt_dofadr[model.joint(n).id] for n in self.joint_names]
        self.joint_damping = model.dof_damping[dofs].copy()
        self.joint_friction = model.dof_frictionloss[dofs].copy()
        self._kinematics = None
        kin = self.kinematics
        if stand_pose is not None:
            stand = StandPose(np.asarray(stand_pose, dtype=float), "argument", "given")
        else:
            checks = (
                lambda q: _self_collision(self, model, q),
                lambda q: torque_failure(kin, q, self.mass, self.torque_limit, self.joint_names),
            )
            # stacklevel: the warning points at load_robot's caller
            stand = choose_stand_pose(kin, keyframe, checks, stacklevel=4)
        self.stand_pose = stand.q
        self.stand_pose_source = stand.source
        self.stand_pose_reason = stand.reason
        feet_b = kin.foot_positions(self.stand_pose)
        radius = np.array([leg.foot_radius for leg in legs])
        self.stand_height = float(np.mean(-feet_b[:, 2] + radius))

    @property
    def kinematics(self) -> Kinematics:
        """The pinocchio :class:`~optistate_env.robots.kinematics.Kinematics` of this robot."""
        if self._kinematics is None:
            self._kinematics = Kinematics(self)
        return self._kinematics

    # -- models ---------------------------------------------------------------------------
    def mjcf_xml(self) -> str:
        """The edited robot as MJCF text (what both MuJoCo and pinocchio are built from)."""
        return self._xml

    def compile(self) -> mujoco.MjModel:
        """Compile the robot alone (no terrain)."""
        return self.spec.copy().compile()

    def index(self, model: mujoco.MjModel) -> RobotIndex:
        """Resolve every name of this robot to ids in ``model`` (a world that contains it)."""

        def oid(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                raise ValueError(f"robot part {name!r} not found in the compiled model")
            return i

        base = oid(mujoco.mjtObj.mjOBJ_BODY, self.base_body)
        free = [
            j
            for j in range(model.njnt)
            if model.jnt_bodyid[j] == base and model.jnt_type[j] == _FREE
        ]
        joints = [oid(mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.joint_names]
        acts = [oid(mujoco.mjtObj.mjOBJ_ACTUATOR, f"{MOTOR_PREFIX}_{n}") for n in self.joint_names]
        bodies = [b for b in range(model.nbody) if _is_descendant(model, b, base)]
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies]
        sensor = {
            n: oid(mujoco.mjtObj.mjOBJ_SENSOR, n) for n in (SENSOR_GYRO, SENSOR_ACCEL, SENSOR_QUAT)
        }
        return RobotIndex(
            base_body=base,
            free_qpos=int(model.jnt_qposadr[free[0]]),
            free_dof=int(model.jnt_dofadr[free[0]]),
            joint_qpos=np.array([model.jnt_qposadr[j] for j in joints]),
            joint_dof=np.array([model.jnt_dofadr[j] for j in joints]),
            actuators=np.array(acts),
            foot_geoms=np.array(
                [oid(mujoco.mjtObj.mjOBJ_GEOM, leg.foot_geom) for leg in self.legs]
            ),
            foot_bodies=np.array(
                [oid(mujoco.mjtObj.mjOBJ_BODY, leg.foot_body) for leg in self.legs]
            ),
            robot_geoms=np.array(geoms),
            robot_bodies=np.array(bodies),
            imu_site=oid(mujoco.mjtObj.mjOBJ_SITE, self.imu_site),
            camera=oid(mujoco.mjtObj.mjOBJ_CAMERA, self.camera),
            gyro_adr=int(model.sensor_adr[sensor[SENSOR_GYRO]]),
            accel_adr=int(model.sensor_adr[sensor[SENSOR_ACCEL]]),
            quat_adr=int(model.sensor_adr[sensor[SENSOR_QUAT]]),
        )

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, mass={self.mass:.2f} kg, legs="
            f"{ {leg.name: leg.joints for leg in self.legs} })"
        )


def _self_collision(robot: Robot, model: mujoco.MjModel, q: np.ndarray) -> str | None:
    """``"self-collision: ..."`` naming the pairs of the robot's geoms in contact at joint
    angles ``q`` (12,) (base upright, far above anything else in the file), else None."""
    idx = robot.index(model)
    data = mujoco.MjData(model)
    data.qpos[idx.free_qpos : idx.free_qpos + 7] = [0.0, 0.0, 100.0, 1.0, 0.0, 0.0, 0.0]
    data.qpos[idx.joint_qpos] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    mine = set(idx.robot_geoms.tolist())

    def name(g: int) -> str:
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
        return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"{body} geom {g}"

    pairs = sorted(
        {
            f"{name(c.geom1)} with {name(c.geom2)}"
            for c in data.contact[: data.ncon]
            if c.geom1 in mine and c.geom2 in mine and c.dist < 0.0
        }
    )
    return f"self-collision: {', '.join(pairs)}" if pairs else None


def _is_descendant(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(model.body_parentid[body])
    return ancestor == 0


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------


def load_robot(
    path: str | Path | None = None,
    *,
    leg_map: Mapping[str, str | Mapping[str, object]] | None = None,
    imu_site: str | None = None,
    camera: str | None = None,
) -> Robot:
    """Load a quadruped MJCF or URDF (``None`` or ``"builtin"``: the built-in Go1-class robot).

    Args:
        path: MJCF or URDF file (a URDF through MuJoCo's import, prepared by
            :func:`~optistate_env.robots.urdf.prepare_urdf`: the floating base added at the root
            link, joints outside the legs fixed, missing meshes replaced by primitives).
        leg_map: explicit legs, overriding name and geometry detection, for all four legs
            (FL, FR, RL, RR). Each value is either the name of the leg's first body (the one
            hanging off the base; the three hinge joints in its subtree are the leg's, ordered
            from the base, and its sphere is the foot), ``{"FL": "LF_HIP", ...}``, or the
            joints and optionally the foot geom,
            ``{"FL": {"joints": ["j1", "j2", "j3"], "foot": "geom_name"}, ...}`` (joints
            listed hip to knee).
        imu_site: name of an existing site to use as the IMU (default: a site named ``imu``,
            else one is added at the base origin).
        camera: name of an existing camera to use as the depth camera (default: a camera named
            ``depth``, else one is added at the front of the base pointing 45° down).

    Warns:
        StandPoseWarning: the stand keyframe is not a plausible stand (the message names the
            failed checks); the pose is solved instead (:mod:`optistate_env.robots.stand`).

    Raises:
        ValueError: the file is missing or not valid MJCF / URDF, the model is not a quadruped of
            this kind (free base, 4 legs × 3 hinges, a foot geom per leg; for a URDF, the root
            link the trunk), its legs cannot stand within the joint limits, or its motors cannot
            hold it standing; the message names what was expected and what was found.
    """
    if path is None or str(path) == BUILTIN_ROBOT:
        path = builtin_robot_path()
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"robot MJCF not found: expected a file, got {str(path)!r}")
    if is_urdf(path):
        spec = _spec_from_urdf(path)
        try:
            model = spec.compile()
        except Exception as exc:
            raise ValueError(
                f"could not build a simulation model from the URDF {str(path)!r}: {exc}; to be "
                "simulated a URDF needs an <inertial> of positive mass on every moving link and "
                "collision meshes MuJoCo reads (STL, OBJ) or none"
            ) from exc
    else:
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            model = spec.compile()
        except Exception as exc:  # mujoco raises ValueError / mujoco.FatalError variants
            raise ValueError(f"could not parse robot MJCF {str(path)!r}: {exc}") from exc

    base = _find_base(model, path)
    legs = _find_legs(model, base, leg_map)
    joint_names = [name for leg in legs for name in leg.joints]
    torque_limit = _torque_limits(model, joint_names)
    joint_range = np.array(
        [
            model.jnt_range[_jid(model, n)]
            if model.jnt_limited[_jid(model, n)]
            else (-np.inf, np.inf)
            for n in joint_names
        ]
    )
    keyframe = _keyframe_stand_pose(model, joint_names)

    _replace_actuators(spec, joint_names, torque_limit)
    base_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, base)
    site_name = _ensure_imu(spec, model, base, base_name, imu_site)
    cam_name = _ensure_camera(spec, model, base, base_name, camera)
    _add_imu_sensors(spec, site_name)

    robot = Robot(
        name=spec.modelname or path.stem,
        source=path,
        spec=spec,
        legs=tuple(legs),
        base_body=base_name,
        torque_limit=torque_limit,
        joint_range=joint_range,
        keyframe=keyframe,
        imu_site=site_name,
        camera=cam_name,
    )
    return robot


def _jid(model: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)


def _spec_from_urdf(path: Path) -> mujoco.MjSpec:
    """The URDF through MuJoCo's import, prepared by :func:`~optistate_env.robots.urdf.prepare_urdf`
    (legs checked, set-aside joints fixed, missing meshes replaced by primitives), with the
    floating base added at the trunk. Fixed links are fused into their parents; links without an
    ``<inertial>`` weigh nothing, as in pinocchio."""
    prepared = prepare_urdf(path)
    root = ET.fromstring(prepared.text)
    ext = ET.Element("mujoco")
    ET.SubElement(
        ext,
        "compiler",
        fusestatic="true",
        discardvisual="true",
        strippath="false",
        inertiafromgeom="false",
    )
    root.insert(0, ext)
    try:
        spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    except Exception as exc:
        raise ValueError(f"MuJoCo could not import the URDF {str(path)!r}: {exc}") from exc
    spec.body(prepared.trunk).add_freejoint(name="root")
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if prepared.replaced_meshes:
        log.info("%s: collision meshes replaced by primitives: %s", path, prepared.replaced_meshes)
    return spec


def _find_base(model: mujoco.MjModel, path: Path | None = None) -> int:
    free = [j for j in range(model.njnt) if model.jnt_type[j] == _FREE]
    if len(free) != 1:
        where = f" in {str(path)!r}" if path is not None else ""
        hint = (
            ": add <freejoint/> to the trunk body (a fixed-base model cannot walk)"
            if not free
            else ": one robot per file"
        )
        raise ValueError(
            f"expected exactly one free joint (the floating base), found {len(free)}{where}{hint}"
        )
    return int(model.jnt_bodyid[free[0]])


def _find_legs(
    model: mujoco.MjModel, base: int, leg_map: Mapping[str, str | Mapping[str, object]] | None
) -> list[LegSpec]:
    mujoco_data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, mujoco_data)
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == _HINGE]
    others = [j for j in range(model.njnt) if model.jnt_type[j] not in (_HINGE, _FREE)]
    if others:
        raise ValueError(
            f"expected only hinge joints besides the free base joint, found {len(others)} "
            "slide/ball joints"
        )
    if leg_map is not None:
        return _legs_from_map(model, base, leg_map)
    if len(hinges) != 12:
        raise ValueError(f"expected 12 hinge joints (4 legs × 3), found {len(hinges)}")

    # Group hinges by the child-of-base body whose subtree holds them.
    groups: dict[int, list[int]] = {}
    for j in hinges:
        b = int(model.jnt_bodyid[j])
        top = b
        while int(model.body_parentid[top]) != base:
            top = int(model.body_parentid[top])
            if top == 0:
                raise ValueError("expected every hinge joint to belong to the base's subtree")
        groups.setdefault(top, []).append(j)
    if len(groups) != 4 or any(len(g) != 3 for g in groups.values()):
        found = sorted(len(g) for g in groups.values())
        raise ValueError(
            f"expected 4 legs of 3 hinge joints hanging off the base, found {len(groups)} "
            f"chains with {found} joints"
        )

    w_R_base = mujoco_data.xmat[base].reshape(3, 3)
    legs: dict[str, LegSpec] = {}
    for top, joints in groups.items():
        joints.sort(key=lambda j: _depth(model, int(model.jnt_bodyid[j])))
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or "" for j in joints]
        bodies = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.jnt_bodyid[j])) or ""
            for j in joints
        ]
        by_name = {leg_from_name(n) for n in names + bodies} - {None}
        hip_b = w_R_base.T @ (mujoco_data.xpos[top] - mujoco_data.xpos[base])
        by_geom = ("F" if hip_b[0] > 0 else "R") + ("L" if hip_b[1] > 0 else "R")
        if len(by_name) == 1:
            leg = by_name.pop()
            if leg != by_geom:
                log.warning(
                    "leg %s named %s sits where %s would: trusting the name", names, leg, by_geom
                )
        else:
            leg = by_geom
        if leg in legs:
            raise ValueError(f"expected one leg each of {LEG_NAMES}, found two {leg} legs")
        foot = _find_foot(model, joints[-1], None)
        legs[leg] = _leg_spec(model, leg, joints, foot)
    return [legs[n] for n in LEG_NAMES]


_LEG_MAP_FORMS = (
    'the name of the leg\'s first body ("FL": "LF_HIP") or its joints and foot '
    '("FL": {"joints": [hip, thigh, knee], "foot": geom})'
)


def _legs_from_map(
    model: mujoco.MjModel, base: int, leg_map: Mapping[str, str | Mapping[str, object]]
) -> list[LegSpec]:
    if not isinstance(leg_map, Mapping):
        raise ValueError(
            f"leg_map: expected a mapping of {LEG_NAMES} to {_LEG_MAP_FORMS}, got "
            f"{type(leg_map).__name__}"
        )
    if set(leg_map) != set(LEG_NAMES):
        raise ValueError(f"leg_map: expected keys {LEG_NAMES}, got {sorted(leg_map)}")
    out = []
    for leg in LEG_NAMES:
        entry = leg_map[leg]
        if isinstance(entry, str):
            joints, foot_name = _leg_of_body(model, base, leg, entry), None
        elif isinstance(entry, Mapping):
            extra = sorted(set(entry) - {"joints", "foot"})
            if extra:
                raise ValueError(
                    f"leg_map[{leg!r}]: unknown key(s) {extra}: expected 'joints' and optionally "
                    "'foot'"
                )
            names = entry.get("joints", [])
            if isinstance(names, str) or not isinstance(names, (list, tuple)) or len(names) != 3:
                raise ValueError(
                    f"leg_map[{leg!r}]['joints']: expected 3 joint names (hip to knee), "
                    f"got {names!r}"
                )
            joints = []
            for n in names:
                j = _jid(model, str(n))
                if j < 0 or model.jnt_type[j] != _HINGE:
                    raise ValueError(f"leg_map[{leg!r}]: {n!r} is not a hinge joint of the model")
                joints.append(j)
            foot_name = entry.get("foot")
        else:
            raise ValueError(
                f"leg_map[{leg!r}]: expected {_LEG_MAP_FORMS}, got {type(entry).__name__} {entry!r}"
            )
        foot = _find_foot(model, joints[-1], foot_name)  # type: ignore[arg-type]
        out.append(_leg_spec(model, leg, joints, foot))
    return out


def _leg_of_body(model: mujoco.MjModel, base: int, leg: str, body_name: str) -> list[int]:
    """The three hinge joints in the subtree of the body named ``body_name``, from the base."""
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if b < 0:
        tops = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i)
            for i in range(model.nbody)
            if int(model.body_parentid[i]) == base and i != base
        ]
        raise ValueError(
            f"leg_map[{leg!r}]: {body_name!r} is not a body of the model: expected the name of "
            f"the leg's first body, one of {tops}"
        )
    joints = [
        j
        for j in range(model.njnt)
        if model.jnt_type[j] == _HINGE and _is_descendant(model, int(model.jnt_bodyid[j]), b)
    ]
    if len(joints) != 3:
        raise ValueError(
            f"leg_map[{leg!r}]: body {body_name!r} holds {len(joints)} hinge joints in its "
            "subtree, expected 3 (hip abduction, hip flexion, knee)"
        )
    return sorted(joints, key=lambda j: _depth(model, int(model.jnt_bodyid[j])))


def _depth(model: mujoco.MjModel, body: int) -> int:
    d = 0
    while body > 0:
        body = int(model.body_parentid[body])
        d += 1
    return d


def _find_foot(model: mujoco.MjModel, last_joint: int, name: str | None) -> int:
    """The foot geom: given by name, else a sphere in the last link's subtree (named foot first,
    else the one farthest from the knee)."""
    if name is not None:
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, str(name))
        if g < 0:
            raise ValueError(f"foot geom {name!r} not found in the model")
        return g
    link = int(model.jnt_bodyid[last_joint])
    jname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, last_joint)
    spheres = [
        g
        for g in range(model.ngeom)
        if model.geom_type[g] == _SPHERE and _is_descendant(model, int(model.geom_bodyid[g]), link)
    ]
    if not spheres:
        raise ValueError(
            f"expected a sphere foot geom below joint {jname!r}, found none (missing foot)"
        )
    named = [
        g
        for g in spheres
        if "foot" in (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").lower()
    ]
    pool = named or spheres
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    knee = data.xanchor[last_joint]
    return max(pool, key=lambda g: float(np.linalg.norm(data.geom_xpos[g] - knee)))


def _leg_spec(model: mujoco.MjModel, leg: str, joints: list[int], foot: int) -> LegSpec:
    def name(kind: mujoco.mjtObj, i: int, what: str) -> str:
        n = mujoco.mj_id2name(model, kind, i)
        if not n:
            raise ValueError(
                f"expected every {what} of leg {leg} to be named in the MJCF, found an unnamed "
                f"{what} (id {i})"
            )
        return n

    jn = [name(mujoco.mjtObj.mjOBJ_JOINT, j, "joint") for j in joints]
    bn = [name(mujoco.mjtObj.mjOBJ_BODY, int(model.jnt_bodyid[j]), "link") for j in joints]
    fb = int(model.geom_bodyid[foot])
    return LegSpec(
        name=leg,
        joints=(jn[0], jn[1], jn[2]),
        bodies=(bn[0], bn[1], bn[2]),
        foot_geom=name(mujoco.mjtObj.mjOBJ_GEOM, foot, "foot geom"),
        foot_body=name(mujoco.mjtObj.mjOBJ_BODY, fb, "foot link"),
        foot_pos_body=tuple(float(v) for v in model.geom_pos[foot]),  # type: ignore[arg-type]
        foot_radius=float(model.geom_size[foot][0]),
    )


def _torque_limits(model: mujoco.MjModel, joint_names: list[str]) -> np.ndarray:
    limits = np.full(12, np.nan)
    for i, n in enumerate(joint_names):
        j = _jid(model, n)
        if model.jnt_actfrclimited[j]:
            limits[i] = float(np.max(np.abs(model.jnt_actfrcrange[j])))
    for a in range(model.nu):
        if model.actuator_trntype[a] != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j = int(model.actuator_trnid[a, 0])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if name not in joint_names:
            continue
        i = joint_names.index(name)
        gear = abs(float(model.actuator_gear[a, 0])) or 1.0
        if model.actuator_forcelimited[a]:
            lim = float(np.max(np.abs(model.actuator_forcerange[a]))) * gear
        elif _is_motor(model, a) and model.actuator_ctrllimited[a]:
            lim = float(np.max(np.abs(model.actuator_ctrlrange[a]))) * gear
        else:
            continue
        limits[i] = lim if np.isnan(limits[i]) else min(limits[i], lim)
    if np.isnan(limits).any():
        missing = [joint_names[i] for i in np.flatnonzero(np.isnan(limits))]
        log.warning("no torque limit stated for %s: using %.1f N m", missing, DEFAULT_TORQUE_LIMIT)
        limits[np.isnan(limits)] = DEFAULT_TORQUE_LIMIT
    return limits


def _is_motor(model: mujoco.MjModel, a: int) -> bool:
    return (
        model.actuator_dyntype[a] == int(mujoco.mjtDyn.mjDYN_NONE)
        and model.actuator_gaintype[a] == int(mujoco.mjtGain.mjGAIN_FIXED)
        and model.actuator_biastype[a] == int(mujoco.mjtBias.mjBIAS_NONE)
    )


def _replace_actuators(spec: mujoco.MjSpec, joint_names: list[str], limits: np.ndarray) -> None:
    """Delete every actuator; add one torque motor per leg joint in the project's order."""
    kinds = {a.name or "?": _spec_actuator_kind(a) for a in spec.actuators}
    if any(k != "motor" for k in kinds.values()):
        log.info("replacing non-torque actuators by torque motors: %s", kinds)
    for a in list(spec.actuators):
        spec.delete(a)
    for name, lim in zip(joint_names, limits, strict=True):
        spec.add_actuator(
            name=f"{MOTOR_PREFIX}_{name}",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=True,
            ctrlrange=[-lim, lim],
        )


def _spec_actuator_kind(a: mujoco.MjsActuator) -> str:
    if (
        a.dyntype == mujoco.mjtDyn.mjDYN_NONE
        and a.gaintype == mujoco.mjtGain.mjGAIN_FIXED
        and a.biastype == mujoco.mjtBias.mjBIAS_NONE
    ):
        return "motor"
    return "position/velocity/other"


def _keyframe_stand_pose(
    model: mujoco.MjModel, joint_names: list[str]
) -> tuple[str, np.ndarray] | None:
    """(name, (12,) joint angles) of the first keyframe named as a stand, else None."""
    for k in range(model.nkey):
        kname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_KEY, k) or ""
        if kname.lower() in STAND_KEYFRAMES:
            return kname, np.array(
                [model.key_qpos[k, model.jnt_qposadr[_jid(model, n)]] for n in joint_names]
            )
    return None


def _ensure_imu(
    spec: mujoco.MjSpec, model: mujoco.MjModel, base: int, base_name: str, name: str | None
) -> str:
    if name is not None:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) < 0:
            raise ValueError(f"IMU site {name!r} not found in the model")
        return name
    for candidate in ("imu", "IMU", "imu_site"):
        s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, candidate)
        if s >= 0 and model.site_bodyid[s] == base:
            return candidate
    spec.body(base_name).add_site(name=IMU_SITE, pos=[0.0, 0.0, 0.0], size=[0.01, 0.01, 0.01])
    return IMU_SITE


def _ensure_camera(
    spec: mujoco.MjSpec, model: mujoco.MjModel, base: int, base_name: str, name: str | None
) -> str:
    if name is not None:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
            raise ValueError(f"camera {name!r} not found in the model")
        return name
    c = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "depth")
    if c >= 0 and model.cam_bodyid[c] == base:
        return "depth"
    # In front of the base's geoms, on its x axis, looking forward and 45° down.
    front = 0.0
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == base:
            front = max(front, float(model.geom_pos[g][0] + model.geom_rbound[g]))
    s = float(np.sqrt(0.5))
    spec.body(base_name).add_camera(
        name=DEPTH_CAMERA,
        pos=[front + 0.01, 0.0, 0.0],
        fovy=58.0,
        quat=_xyaxes_quat([0, -1, 0], [s, 0, s]),
    )
    return DEPTH_CAMERA


def _xyaxes_quat(x: list[float], y: list[float]) -> list[float]:
    xa, ya = np.asarray(x, float), np.asarray(y, float)
    xa /= np.linalg.norm(xa)
    ya -= xa * (xa @ ya)
    ya /= np.linalg.norm(ya)
    return list(quat_wxyz_from_matrix(np.column_stack([xa, ya, np.cross(xa, ya)])))


def _add_imu_sensors(spec: mujoco.MjSpec, site: str) -> None:
    site_t = mujoco.mjtObj.mjOBJ_SITE
    spec.add_sensor(
        name=SENSOR_GYRO, type=mujoco.mjtSensor.mjSENS_GYRO, objtype=site_t, objname=site
    )
    spec.add_sensor(
        name=SENSOR_ACCEL, type=mujoco.mjtSensor.mjSENS_ACCELEROMETER, objtype=site_t, objname=site
    )
    spec.add_sensor(
        name=SENSOR_QUAT, type=mujoco.mjtSensor.mjSENS_FRAMEQUAT, objtype=site_t, objname=site
    )
