"""URDF quadrupeds: the structure the loaders need, read from the URDF text alone (no MuJoCo).

:func:`prepare_urdf` checks that the URDF is a quadruped the project can use and rewrites it into
the text both loaders build from (pinocchio's ``buildModelFromXML`` for
:func:`~optistate_env.robots.model.load_robot_model`, MuJoCo's URDF import for
:func:`~optistate_env.robots.load_robot`), so the two never disagree:

- the **trunk** is the root link (with whatever hangs off it on fixed joints); a URDF has no
  floating joint, and the loaders add the free-flyer base at the root. A ``floating`` joint from
  a root link (``world``) is taken as that base and dropped.
- the **legs** are the chains of three revolute joints from the trunk whose last link (or a link
  fixed to it) has a sphere collision, the foot. Other movable joints (a sensor pan-tilt, a
  gripper) are set aside: made fixed at zero, and listed in :attr:`PreparedUrdf.set_aside`.
- **geometry**: visuals are dropped; a collision mesh whose file is absent (or that MuJoCo cannot
  read) becomes a primitive: a cylinder from the link's origin to its one child joint, a box
  spanning the child joints where there are several, nothing on a leaf. Inertias are the URDF's
  ``<inertial>`` (missing meshes never change the dynamics).
- every unnamed collision is named ``{link}_collision{k}`` (``k`` its index in the link), the
  name MuJoCo's import and the pinocchio model both use for the foot geom.

Raises ``ValueError`` naming the reason: not a URDF, a root link that is not the trunk, not four
three-joint legs, a leg without a sphere foot.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["PreparedUrdf", "UrdfFoot", "is_urdf", "prepare_urdf"]

log = logging.getLogger(__name__)

_MOVABLE = ("revolute", "continuous", "prismatic", "planar", "floating")
_REVOLUTE = ("revolute", "continuous")
_MESH_FORMATS = (".stl", ".obj", ".msh")  # what MuJoCo reads


@dataclass(frozen=True)
class UrdfFoot:
    """A leg's foot sphere as the URDF states it."""

    link: str  # the link the sphere belongs to (the last leg link or one fixed to it)
    geom: str  # collision name, ``{link}_collision{k}`` where the URDF names none
    pos: tuple[float, float, float]  # (3,) sphere centre in the link frame, m
    radius: float  # m


@dataclass(frozen=True)
class PreparedUrdf:
    """A URDF quadruped, checked and rewritten for the loaders."""

    text: str  # the rewritten URDF
    name: str  # robot name
    trunk: str  # root link
    legs: tuple[tuple[str, str, str], ...]  # (4,) leg chains' joint names, hip to knee
    feet: tuple[UrdfFoot, ...]  # (4,) same order
    set_aside: tuple[str, ...]  # movable joints made fixed (not part of a leg)
    replaced_meshes: tuple[str, ...]  # collision mesh files absent or unreadable, replaced


def is_urdf(path: Path) -> bool:
    """A ``.urdf`` file, or XML whose root element is URDF's ``<robot>`` (MJCF's is
    ``<mujoco>``)."""
    if path.suffix.lower() == ".urdf":
        return True
    try:
        for _, elem in ET.iterparse(path, events=("start",)):
            return elem.tag == "robot"
    except (ET.ParseError, OSError):
        return False  # the MJCF parser reports the problem
    return False


def prepare_urdf(path: str | Path) -> PreparedUrdf:
    """Check and rewrite the URDF at ``path`` (see the module)."""
    path = Path(path)
    try:
        root = ET.fromstring(path.read_text())
    except (OSError, ET.ParseError) as exc:
        raise ValueError(f"could not parse robot URDF {str(path)!r}: {exc}") from exc
    if root.tag != "robot":
        raise ValueError(f"{path}: expected a URDF (root element <robot>), got <{root.tag}>")
    links = {link.get("name"): link for link in root.findall("link")}
    joints = root.findall("joint")

    def kids(link: str) -> list[ET.Element]:
        return [j for j in joints if j.find("parent").get("link") == link]  # type: ignore[union-attr]

    children = {j.find("child").get("link") for j in joints}  # type: ignore[union-attr]
    roots = [n for n in links if n not in children]
    if len(roots) != 1:
        raise ValueError(f"{path}: expected one root link, found {roots}")
    trunk = roots[0]
    floating = [j for j in joints if j.get("type") == "floating"]
    if floating:
        top = kids(trunk)
        if len(floating) > 1 or len(top) != 1 or top[0] is not floating[0]:
            raise ValueError(
                f"{path}: a floating joint is accepted only as the one joint from the root link "
                f"to the trunk; found {[j.get('name') for j in floating]}"
            )
        root.remove(links.pop(trunk))
        root.remove(floating[0])
        joints.remove(floating[0])
        trunk = floating[0].find("child").get("link")  # type: ignore[union-attr]

    def group(link: str) -> list[str]:
        """``link`` and the links fixed to it (transitively)."""
        out = [link]
        for j in kids(link):
            if j.get("type") not in _MOVABLE:
                out += group(j.find("child").get("link"))  # type: ignore[union-attr]
        return out

    def movable_out(links_: list[str]) -> list[ET.Element]:
        return [j for n in links_ for j in kids(n) if j.get("type") in _MOVABLE]

    # Chains of movable joints from the trunk: each movable joint leaving the trunk's group
    # starts one; a chain ends at a group with no movable joint below it.
    legs, feet, set_aside, branching = [], [], [], []
    for start in movable_out(group(trunk)):
        chain, link = [start], start.find("child").get("link")  # type: ignore[union-attr]
        while True:
            below = movable_out(group(link))
            if len(below) != 1:
                break
            chain.append(below[0])
            link = below[0].find("child").get("link")  # type: ignore[union-attr]
        names = [j.get("name") or "" for j in chain]
        if len(movable_out(group(link))) > 1:
            branching.append((names, link))
            continue
        foot = _foot(links, group(link))
        if len(chain) == 3 and all(j.get("type") in _REVOLUTE for j in chain) and foot:
            legs.append(tuple(names))
            feet.append(foot)
        else:
            set_aside += chain
    if branching:
        names, link = branching[0]
        raise ValueError(
            f"{path}: root link {trunk!r} is not the trunk (or a leg branches): the movable "
            f"joints {names} lead to link {link!r}, from which {len(movable_out(group(link)))} "
            "chains branch; the loader puts the floating base at the root link, so the root must "
            "be the trunk the four legs hang off"
        )
    if len(legs) != 4:
        extra = [j.get("name") for j in set_aside]
        raise ValueError(
            f"{path}: expected 4 legs (chains of three revolute joints from the trunk "
            f"{trunk!r}, each ending in a link with a sphere collision, the foot), found "
            f"{len(legs)}: {[list(leg) for leg in legs]}; movable joints set aside: {extra}"
        )
    for j in set_aside:
        log.info("%s: joint %r is not part of a leg: fixed at zero", path, j.get("name"))
        j.set("type", "fixed")
        for tag in ("limit", "axis", "dynamics", "mimic", "safety_controller", "calibration"):
            for e in j.findall(tag):
                j.remove(e)
    replaced = _prepare_geometry(root, links, joints, path.parent)
    return PreparedUrdf(
        text=ET.tostring(root, encoding="unicode"),
        name=root.get("name") or path.stem,
        trunk=trunk,
        legs=tuple(legs),  # type: ignore[arg-type]
        feet=tuple(feet),
        set_aside=tuple(j.get("name") or "" for j in set_aside),
        replaced_meshes=tuple(replaced),
    )


def _collisions(link: ET.Element) -> list[tuple[str, ET.Element]]:
    out = []
    for k, c in enumerate(link.findall("collision")):
        out.append((c.get("name") or f"{link.get('name')}_collision{k}", c))
    return out


def _foot(links: dict[str, ET.Element], group: list[str]) -> UrdfFoot | None:
    """The first sphere collision of a leg's last link group (the last link first)."""
    for name in group:
        for geom, c in _collisions(links[name]):
            sphere = c.find("geometry/sphere")
            if sphere is None:
                continue
            origin = c.find("origin")
            xyz = origin.get("xyz", "0 0 0") if origin is not None else "0 0 0"
            pos = tuple(float(v) for v in xyz.split())
            return UrdfFoot(name, geom, pos, float(sphere.get("radius", "0")))  # type: ignore[arg-type]
    return None


def _prepare_geometry(
    root: ET.Element, links: dict[str, ET.Element], joints: list[ET.Element], folder: Path
) -> list[str]:
    """Drop visuals, name collisions, replace unreadable collision meshes; returns the meshes
    replaced."""
    replaced = []
    for name, link in links.items():
        for v in link.findall("visual"):
            link.remove(v)
        for geom, c in _collisions(link):
            c.set("name", geom)
            mesh = c.find("geometry/mesh")
            if mesh is None:
                continue
            found = _mesh_file(mesh.get("filename", ""), folder)
            if found is not None:
                mesh.set("filename", str(found))
                continue
            replaced.append(mesh.get("filename", ""))
            prim = _primitive(name, joints)
            if prim is None:
                link.remove(c)
                continue
            shape, xyz, rpy = prim
            geometry = c.find("geometry")
            geometry.remove(mesh)  # type: ignore[union-attr]
            geometry.append(shape)  # type: ignore[union-attr]
            for o in c.findall("origin"):
                c.remove(o)
            c.insert(0, ET.Element("origin", xyz=xyz, rpy=rpy))
    return replaced


def _mesh_file(filename: str, folder: Path) -> Path | None:
    """The mesh file a URDF names, where it exists and MuJoCo reads it (``package://pkg/x``
    looked up as ``x`` and ``pkg/x`` from the URDF's folder and its parents)."""
    if Path(filename).suffix.lower() not in _MESH_FORMATS:
        return None
    rel = filename.removeprefix("file://")
    candidates = [Path(rel)] if Path(rel).is_absolute() else []
    if rel.startswith("package://"):
        parts = Path(rel.removeprefix("package://")).parts
        rels = [Path(*parts[1:]), Path(*parts)] if len(parts) > 1 else [Path(*parts)]
    else:
        rels = [Path(rel)]
    for base in [folder, *folder.parents][:4]:
        candidates += [base / r for r in rels]
    return next((p.resolve() for p in candidates if p.is_file()), None)


def _primitive(link: str, joints: list[ET.Element]) -> tuple[ET.Element, str, str] | None:
    """(shape, origin xyz, origin rpy) standing in for a missing mesh on ``link``."""
    ends = []
    for j in joints:
        if j.find("parent").get("link") == link:  # type: ignore[union-attr]
            o = j.find("origin")
            xyz = o.get("xyz", "0 0 0") if o is not None else "0 0 0"
            ends.append(np.array([float(v) for v in xyz.split()]))
    ends = [e for e in ends if np.linalg.norm(e) > 1e-6]
    if not ends:
        return None
    if len(ends) == 1:
        e = ends[0]
        length = float(np.linalg.norm(e))
        radius = max(0.01, 0.1 * length)
        # a cylinder along z, turned onto e (pitch then yaw), centred halfway
        yaw = float(np.arctan2(e[1], e[0]))
        pitch = float(np.arctan2(np.hypot(e[0], e[1]), e[2]))
        shape = ET.Element("cylinder", radius=f"{radius:.6g}", length=f"{length:.6g}")
        xyz = " ".join(f"{v:.6g}" for v in e / 2)
        return shape, xyz, f"0 {pitch:.9g} {yaw:.9g}"
    pts = np.array(ends)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = np.maximum(hi - lo, 0.0)
    size[2] = max(size[2], 0.1 * max(size[0], size[1]))
    shape = ET.Element("box", size=" ".join(f"{v:.6g}" for v in size))
    return shape, " ".join(f"{v:.6g}" for v in (lo + hi) / 2), "0 0 0"
