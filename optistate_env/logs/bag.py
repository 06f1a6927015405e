"""ROS 1 and ROS 2 bags, read and written with ``rosbags`` (no ROS installation).

A small YAML topic map says which topic is what (``optistate import format=bag topics=MAP``)::

    imu: /imu                   # sensor_msgs/Imu (required): gyro, accelerometer, base frame
    joints: /joint_states       # sensor_msgs/JointState (required): by joint name; effort = torques
    contact: /contacts          # std_msgs/*MultiArray, 4 values FL, FR, RL, RR (> 0.5: contact)
    foot_forces: /foot_forces   # or std_msgs/*MultiArray, 4 foot force magnitudes (N) ...
    contact_threshold: 20.0     # ... in contact above this (N)
    ground_truth: /odom         # optional: nav_msgs/Odometry or geometry_msgs/PoseStamped
    imu_orientation: auto       # auto: Imu.orientation is the AHRS unless its covariance[0] is -1
                                # (ROS: no orientation); false: always the attitude filter

Timestamps are the messages' header stamps (the bag's receive time for the header-less
MultiArrays). ``JointState`` names are matched to the robot model's joints (every model joint
must be there; a name not in the model is refused); ``effort`` of the same length gives the
torques. ``Odometry``'s twist is in its child (body) frame, as REP 105 has it, and rotated to the
world by its pose; a ``PoseStamped`` truth has its velocity differentiated from the positions.
Messages are read in time order and buffered per topic, a few thousand at a time, as their wire
bytes, and each topic's batch is decoded at once (:mod:`optistate_env.logs.wire`: the standard
messages vectorised, anything else through rosbags' deserialiser).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from optistate_env.conventions import LEG_NAMES
from optistate_env.logs.extrinsics import ImuExtrinsics, parse_imu_extrinsics
from optistate_env.logs.importer import DEFAULT_RATE, import_streams
from optistate_env.logs.resample import Chunk, LogImportError, Stream
from optistate_env.logs.wire import Block, assemble, decode
from optistate_env.rotations import matrix_from_quat_wxyz, quat_wxyz_from_euler

__all__ = [
    "BAG_CHUNK",
    "TOPIC_KEYS",
    "default_topic_map",
    "export_bag",
    "import_bag",
    "read_topic_map",
]

log = logging.getLogger(__name__)

BAG_CHUNK = 2_000  # messages per chunk and topic
TOPIC_KEYS = ("imu", "joints", "contact", "foot_forces", "ground_truth")
_OPTIONS = {"contact_threshold": 20.0, "imu_orientation": "auto"}
_MSGTYPES = {
    "imu": ("sensor_msgs/msg/Imu",),
    "joints": ("sensor_msgs/msg/JointState",),
    "ground_truth": ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"),
}
_ARRAYS = tuple(
    f"std_msgs/msg/{k}MultiArray"
    for k in ("Float64", "Float32", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16",
              "UInt32", "UInt64")
)  # fmt: skip


def read_topic_map(path: str | Path | dict) -> dict[str, Any]:
    """The topic map (module docstring) from a YAML file or a dict, checked.

    Raises:
        ValueError: unknown keys, a missing imu or joints topic, no contact source.
    """
    doc = path if isinstance(path, dict) else yaml.safe_load(Path(path).read_text()) or {}
    where = "topic map" if isinstance(path, dict) else f"topic map {path}"
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a mapping of {list(TOPIC_KEYS)}")
    unknown = [k for k in doc if k not in (*TOPIC_KEYS, *_OPTIONS)]
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected {[*TOPIC_KEYS, *_OPTIONS]}")
    for k in ("imu", "joints"):
        if not doc.get(k):
            raise ValueError(f"{where}: {k}: TOPIC is required")
    if not doc.get("contact") and not doc.get("foot_forces"):
        raise ValueError(f"{where}: a contact or foot_forces topic is required (the estimators "
                         "need the feet in contact)")  # fmt: skip
    out = _OPTIONS | {k: v for k, v in doc.items() if v is not None}
    if out["imu_orientation"] not in ("auto", False, "false"):
        raise ValueError(f"{where}: imu_orientation: expected auto or false")
    return out


@dataclass
class _Batch:
    """One topic's messages, decoded: ``blocks`` (:class:`~optistate_env.logs.wire.Block`)
    covering rows 0 … n − 1, ``t_bag`` (n,) the bag's receive times in ns, ``first`` the
    1-based index of row 0 among the topic's messages."""

    blocks: list[Block]
    t_bag: np.ndarray
    first: int

    @property
    def n(self) -> int:
        return len(self.t_bag)

    def stamps(self) -> np.ndarray:
        """(n,) s: the header stamps, the bag's receive time for a header-less message."""
        t = self.t_bag.astype(np.float64) * 1e-9
        for b in self.blocks:
            if b.t is not None:
                t[b.rows] = b.t
        return t

    def field(self, key: str, topic: str) -> np.ndarray:
        try:
            return assemble(self.blocks, self.n, key)
        except ValueError as e:
            raise LogImportError(f"topic {topic}, messages {self.first}-"
                                 f"{self.first + self.n - 1}: {e}") from None  # fmt: skip


class _Demux:
    """Messages of several topics in time order, buffered per topic (wire bytes) for their
    streams, decoded a batch at a time."""

    def __init__(self, reader: Any, topics: dict[str, Any]) -> None:
        self.reader = reader
        self.ros2 = bool(reader.is2)
        self.conns = {c.id: c for c in reader.connections if c.topic in topics.values()}
        self.msgtype = {c.topic: c.msgtype for c in self.conns.values()}
        self._it = reader.messages(connections=list(self.conns.values()))
        self.queues: dict[str, deque] = {t: deque() for t in topics.values()}
        self.count: dict[str, int] = dict.fromkeys(topics.values(), 0)
        self.done = False

    def next_batch(self, topic: str, n: int) -> _Batch | None:
        q = self.queues[topic]
        while len(q) < n and not self.done:
            try:
                conn, t_bag, raw = next(self._it)
            except StopIteration:
                self.done = True
                break
            self.count[conn.topic] += 1
            self.queues[conn.topic].append((t_bag, raw, self.count[conn.topic]))
        items = [q.popleft() for _ in range(min(n, len(q)))]
        if not items:
            return None
        raws = [it[1] for it in items]
        blocks = decode(raws, self.msgtype[topic], self.ros2, self.reader.deserialize)
        return _Batch(blocks, np.array([it[0] for it in items], dtype=np.int64), items[0][2])


def _stream(demux: _Demux, topic: str, kinds: dict[str, str], convert) -> Stream:
    def gen() -> Iterator[Chunk]:
        while True:
            batch = demux.next_batch(topic, BAG_CHUNK)
            if batch is None:
                return
            yield Chunk(batch.stamps(), convert(batch), batch.first)

    return Stream(f"topic {topic}", "message", kinds, gen())


def _joint_converter(robot: Any, topic: str):
    model = list(robot.joint_names)
    cache: dict[tuple, np.ndarray] = {}

    def order(names: tuple, index: int) -> np.ndarray:
        if names not in cache:
            unknown = [n for n in names if n not in model]
            if unknown:
                raise LogImportError(
                    f"topic {topic}, message {index}: joint names {unknown} are not joints of "
                    f"the robot {robot.source} (its joints: {model})"
                )
            missing = [n for n in model if n not in names]
            if missing:
                raise LogImportError(
                    f"topic {topic}, message {index}: the robot's joints {missing} are missing"
                )
            cache[names] = np.array([names.index(n) for n in model])
        return cache[names]

    def convert(batch: _Batch) -> dict[str, np.ndarray]:
        n = batch.n
        pos, vel, eff = np.empty((n, 12)), np.empty((n, 12)), np.full((n, 12), np.nan)
        for b in batch.blocks:
            i = batch.first + int(b.rows.min())
            names = b.names or ()
            idx = order(names, i)
            p, v, e = b.fields["position"], b.fields["velocity"], b.fields["effort"]
            if p.shape[1] != len(names) or v.shape[1] != len(names):
                raise LogImportError(
                    f"topic {topic}, message {i}: {len(names)} names, {p.shape[1]} positions, "
                    f"{v.shape[1]} velocities; expected as many of each"
                )
            pos[b.rows] = p[:, idx]
            vel[b.rows] = v[:, idx]
            if e.shape[1] == len(names):
                eff[b.rows] = e[:, idx]
        out = {"joint_pos": pos, "joint_vel": vel}
        if not np.isnan(eff).all():
            out["joint_torque"] = eff
        return out

    return convert


def import_bag(
    path: str | Path,
    robot: Any,
    out: str | Path,
    topics: str | Path | dict,
    *,
    rate: float = DEFAULT_RATE,
    imu_extrinsics: ImuExtrinsics | dict[str, Any] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Import the bag at ``path`` (a ROS 1 ``.bag`` file or a ROS 2 bag folder) with the topic
    map ``topics`` into the imported-log folder ``out``; returns its meta. ``imu_extrinsics``:
    the ``Imu`` frame's pose in the trunk frame (:mod:`optistate_env.logs.extrinsics`).

    Raises:
        LogImportError: a mapped topic missing from the bag or of another message type, bad
            messages (named by topic and message index); nothing is left in ``out``.
    """
    from rosbags.highlevel import AnyReader

    extrinsics = parse_imu_extrinsics(imu_extrinsics)
    tmap = read_topic_map(topics)
    path = Path(path)
    if not path.exists():
        raise LogImportError(f"{path}: no such bag")
    wanted = {k: tmap[k] for k in TOPIC_KEYS if tmap.get(k)}
    with AnyReader([path]) as reader:
        have = {c.topic: c.msgtype for c in reader.connections}
        for key, topic in wanted.items():
            if topic not in have:
                raise LogImportError(
                    f"bag {path}: mapped topic {key}: {topic} is not in the bag (its topics: "
                    f"{sorted(have)})"
                )
            ok = _MSGTYPES.get(key, _ARRAYS)
            if have[topic] not in ok:
                raise LogImportError(
                    f"bag {path}: topic {topic} ({key}) is {have[topic]}, expected {list(ok)}"
                )
        demux = _Demux(reader, wanted)
        use_orientation = tmap["imu_orientation"] == "auto"

        def imu(batch: _Batch) -> dict[str, np.ndarray]:
            out_ = {
                "gyro_b": batch.field("angular_velocity", tmap["imu"]),
                "accel_b": batch.field("linear_acceleration", tmap["imu"]),
            }
            if use_orientation and batch.field("orientation_covariance", tmap["imu"])[0, 0] != -1:
                out_["imu_quat_wxyz"] = batch.field("orientation", tmap["imu"])[:, [3, 0, 1, 2]]
            return out_

        streams = {
            "imu": _stream(demux, tmap["imu"], {"imu_quat_wxyz": "quat"}, imu),
            "joints": _stream(demux, tmap["joints"], {}, _joint_converter(robot, tmap["joints"])),
        }
        if tmap.get("contact"):
            convert = _array_converter(tmap["contact"], "contact", None)
            streams["contact"] = _stream(demux, tmap["contact"], {"contact": "hold"}, convert)
        else:
            streams["contact"] = _stream(
                demux, tmap["foot_forces"], {"contact": "hold"},
                _array_converter(tmap["foot_forces"], "contact", tmap["contact_threshold"]),
            )  # fmt: skip
        meta: dict[str, Any] = {
            "source": {"format": "bag", "bag": str(path), "topics": wanted,
                       "ros": "rosbag1" if path.is_file() else "rosbag2"},
            "name": path.stem,
        }  # fmt: skip
        if tmap.get("ground_truth"):
            kind = have[tmap["ground_truth"]]
            streams["truth"] = _stream(demux, tmap["ground_truth"], {"quat_wxyz": "quat"},
                                       _truth_converter(kind, tmap["ground_truth"]))  # fmt: skip
        else:
            meta["lacks"] = {"ground_truth": "no ground truth: no ground_truth topic mapped"}
        doc = import_streams(
            streams, out, robot, rate=rate, meta=meta, progress=progress,
            imu_extrinsics=extrinsics,
        )  # fmt: skip
    return doc


def _array_converter(topic: str, key: str, threshold: float | None):
    def convert(batch: _Batch) -> dict[str, np.ndarray]:
        for b in batch.blocks:
            if b.fields["data"].shape[1] != 4:
                raise LogImportError(
                    f"topic {topic}, message {batch.first + int(b.rows.min())}: "
                    f"{b.fields['data'].shape[1]} values, expected 4 ({', '.join(LEG_NAMES)})"
                )
        a = batch.field("data", topic)
        return {key: a if threshold is None else (a > threshold).astype(float)}

    return convert


def _truth_converter(msgtype: str, topic: str):
    odom = msgtype == "nav_msgs/msg/Odometry"

    def convert(batch: _Batch) -> dict[str, np.ndarray]:
        out = {
            "position": batch.field("position", topic),
            "quat_wxyz": batch.field("orientation", topic)[:, [3, 0, 1, 2]],
        }
        if odom:
            out["velocity_b"] = batch.field("linear", topic)
            out["omega_b"] = batch.field("angular", topic)
        return out

    return convert


# -- export ----------------------------------------------------------------------------------
def export_bag(
    rec: Any,
    robot: Any,
    out: str | Path,
    *,
    version: int = 2,
    orientation: bool = True,
    torques: np.ndarray | None = None,
    truth: str = "odometry",
) -> Path:
    """Write a :class:`~optistate_env.estimation.recording.Recording` as a bag: ``/imu``
    (``orientation``: the recorded AHRS, else covariance[0] = −1, none), ``/joint_states``
    (the robot's joint names; ``torques`` (N, 12) as effort), ``/contacts``
    (Float64MultiArray) and ``/ground_truth`` where the recording has truth (``truth``:
    ``"odometry"``, nav_msgs/Odometry with the twist in the body frame, or ``"pose"``,
    geometry_msgs/PoseStamped); ``version`` 2: a rosbag2 folder (sqlite3), 1: a rosbag1 file.
    Returns the path; :func:`default_topic_map` is the map that reads it back."""
    from rosbags.typesys import Stores, get_typestore

    out = Path(out)
    if out.exists():
        raise ValueError(f"bag {out} exists: give a new path")
    if version == 2:
        from rosbags.rosbag2 import Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        writer, ser = Writer(out, version=9), ts.serialize_cdr
    elif version == 1:
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        writer, ser = Writer(out), ts.serialize_ros1
    else:
        raise ValueError(f"bag version: expected 1 or 2, got {version!r}")
    T = ts.types
    Time, Vec, Quat = (T["builtin_interfaces/msg/Time"], T["geometry_msgs/msg/Vector3"],
                       T["geometry_msgs/msg/Quaternion"])  # fmt: skip

    def header(t: float, seq: int, frame: str) -> Any:
        ns = round(t * 1e9)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if version == 1:
            return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    if truth not in ("odometry", "pose"):
        raise ValueError(f"bag truth: expected 'odometry' or 'pose', got {truth!r}")
    gt_type = "nav_msgs/msg/Odometry" if truth == "odometry" else "geometry_msgs/msg/PoseStamped"
    truth_x = rec["true_state"]
    has_truth = bool(np.isfinite(truth_x).all())
    names = list(robot.joint_names)
    zeros9 = np.zeros(9)
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    with writer:
        c_imu = writer.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        c_js = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        c_ct = writer.add_connection("/contacts", "std_msgs/msg/Float64MultiArray", typestore=ts)
        c_gt = (writer.add_connection("/ground_truth", gt_type, typestore=ts)
                if has_truth else None)  # fmt: skip
        for k in range(len(rec)):
            t = float(rec["time"][k])
            ns = round(t * 1e9)
            q = rec["imu_quat_wxyz"][k]
            cov = zeros9.copy()
            if not orientation:
                cov[0] = -1.0
                q = np.zeros(4)
            imu = T["sensor_msgs/msg/Imu"](
                header=header(t, k, "base"), orientation=Quat(x=q[1], y=q[2], z=q[3], w=q[0]),
                orientation_covariance=cov, angular_velocity=Vec(*rec["gyro_b"][k]),
                angular_velocity_covariance=zeros9, linear_acceleration=Vec(*rec["accel_b"][k]),
                linear_acceleration_covariance=zeros9,
            )  # fmt: skip
            writer.write(c_imu, ns, ser(imu, "sensor_msgs/msg/Imu"))
            effort = np.zeros(0) if torques is None else np.asarray(torques[k], dtype=float)
            js = T["sensor_msgs/msg/JointState"](
                header=header(t, k, "base"), name=names, position=rec["joint_pos"][k].copy(),
                velocity=rec["joint_vel"][k].copy(), effort=effort,
            )  # fmt: skip
            writer.write(c_js, ns, ser(js, "sensor_msgs/msg/JointState"))
            ct = T["std_msgs/msg/Float64MultiArray"](layout=layout, data=rec["contact"][k].copy())
            writer.write(c_ct, ns, ser(ct, "std_msgs/msg/Float64MultiArray"))
            if c_gt is not None:
                x = truth_x[k]
                qt = quat_wxyz_from_euler(x[:3])
                R = matrix_from_quat_wxyz(qt)
                p = T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](*x[3:6]),
                    orientation=Quat(x=qt[1], y=qt[2], z=qt[3], w=qt[0]),
                )
                if truth == "pose":
                    ps = T["geometry_msgs/msg/PoseStamped"](header=header(t, k, "world"), pose=p)
                    writer.write(c_gt, ns, ser(ps, gt_type))
                    continue
                pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36))
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=Vec(*(R.T @ x[9:12])), angular=Vec(*(R.T @ x[6:9]))
                    ),
                    covariance=np.zeros(36),
                )
                od = T["nav_msgs/msg/Odometry"](
                    header=header(t, k, "world"), child_frame_id="base", pose=pose, twist=twist
                )
                writer.write(c_gt, ns, ser(od, "nav_msgs/msg/Odometry"))
    return out


def default_topic_map(with_truth: bool = True) -> dict[str, Any]:
    """The topic map of a bag :func:`export_bag` wrote."""
    doc: dict[str, Any] = {"imu": "/imu", "joints": "/joint_states", "contact": "/contacts"}
    if with_truth:
        doc["ground_truth"] = "/ground_truth"
    return doc
