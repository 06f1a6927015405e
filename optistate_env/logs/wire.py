"""The standard messages of a bag decoded from their wire bytes, vectorised over a batch.

``rosbags``' deserialisers build one Python object per message (most of a bag import's time);
the messages an import reads (``sensor_msgs/Imu``, ``sensor_msgs/JointState``,
``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``, ``std_msgs/Float64MultiArray`` and
``Float32MultiArray``) have a layout fixed apart from their strings and sequences, so a batch of
them is decoded at once:

1. the first message of the batch is walked field by field (:func:`layout`: ROS 2's little-endian
   CDR, each primitive aligned to its size from the end of the 4-byte encapsulation header, a
   string's length counting its NUL, an empty sequence not aligned; or ROS 1's packed
   serialisation), giving the byte offsets of its stamp and number fields and a mask of its
   *structural* bytes (string contents and lengths, sequence counts, padding);
2. every message of the batch with the same length and the same structural bytes has the same
   layout: their number fields are read at once, ``(m, L)`` bytes viewed as little-endian
   float64 columns;
3. the others start a layout of their own (a different ``frame_id``, another joint order); after
   :data:`MAX_LAYOUTS` layouts of one length, or for a message the walk does not accept
   (big-endian CDR, a length or count that runs past the message, bytes left over), the message
   goes through ``rosbags``' deserialiser instead (:func:`decode`'s ``deserialize``).

The values are the ones the deserialiser gives, bit for bit (``tests/logs/test_wire.py``, ROS 1
and ROS 2, every type above, ``frame_id`` strings of several lengths). A decoded batch is a list
of :class:`Block` s: rows of the batch that share a layout, with the stamp (``sec + nanosec ·
1e-9`` s, as a header's stamp reads) and the fields as arrays.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["MAX_LAYOUTS", "SCHEMAS", "Block", "Layout", "assemble", "decode", "from_message"]

MAX_LAYOUTS = 8  # layouts tried per message length before the rest go one by one

# A schema lists a message's wire fields in order:
#   ("header",): std_msgs/Header (ROS 1: seq, stamp, frame_id; ROS 2: stamp, frame_id)
#   ("string",): a string; ("strings", NAME): a sequence of strings (kept as a tuple)
#   ("f64", NAME, n): n float64 (a Vector3, a Quaternion, a covariance); NAME None: not kept
#   ("seq", NAME, dtype): a sequence of primitives
#   ("dims",): std_msgs/MultiArrayLayout (dims of label, size, stride; data_offset)
SCHEMAS: dict[str, tuple[tuple, ...]] = {
    "sensor_msgs/msg/Imu": (
        ("header",),
        ("f64", "orientation", 4),  # x, y, z, w
        ("f64", "orientation_covariance", 9),
        ("f64", "angular_velocity", 3),
        ("f64", None, 9),
        ("f64", "linear_acceleration", 3),
        ("f64", None, 9),
    ),
    "sensor_msgs/msg/JointState": (
        ("header",),
        ("strings", "name"),
        ("seq", "position", "<f8"),
        ("seq", "velocity", "<f8"),
        ("seq", "effort", "<f8"),
    ),
    "nav_msgs/msg/Odometry": (
        ("header",),
        ("string",),  # child_frame_id
        ("f64", "position", 3),
        ("f64", "orientation", 4),  # x, y, z, w
        ("f64", None, 36),
        ("f64", "linear", 3),  # twist, child (body) frame
        ("f64", "angular", 3),
        ("f64", None, 36),
    ),
    "geometry_msgs/msg/PoseStamped": (
        ("header",),
        ("f64", "position", 3),
        ("f64", "orientation", 4),
    ),
    "std_msgs/msg/Float64MultiArray": (("dims",), ("seq", "data", "<f8")),
    "std_msgs/msg/Float32MultiArray": (("dims",), ("seq", "data", "<f4")),
}

_U32 = struct.Struct("<I")
_CDR_LE = b"\x00\x01"  # the encapsulation of little-endian plain CDR


@dataclass
class Layout:
    """Where one message's values lie: ``stamp`` (sec offset, nanosec offset, sec dtype) or
    None, ``fields`` name → (offset, count, dtype), ``names`` (a JointState's), and ``mask``
    (L,) True on the structural bytes (module docstring)."""

    length: int
    stamp: tuple[int, int, str] | None
    fields: dict[str, tuple[int, int, str]]
    names: tuple[str, ...] | None
    mask: np.ndarray


@dataclass
class Block:
    """Rows (indices into the decoded batch) sharing a layout: ``t`` (m,) header stamps in s
    (None for a header-less message), ``fields`` name → (m, count) arrays (float64, or the
    sequence's dtype), ``names`` a JointState's names."""

    rows: np.ndarray
    t: np.ndarray | None
    fields: dict[str, np.ndarray]
    names: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class _Bad(Exception):
    """The walk does not accept this message."""


def layout(raw: bytes, schema: Sequence[tuple], ros2: bool) -> Layout | None:
    """Walk one message (module docstring, step 1); None where it is not the layout expected."""
    try:
        return _walk(raw, schema, ros2)
    except (_Bad, struct.error, UnicodeDecodeError):
        return None


def _walk(raw: bytes, schema: Sequence[tuple], ros2: bool) -> Layout:
    n = len(raw)
    if ros2:
        if raw[:2] != _CDR_LE:
            raise _Bad
        base = 4
    else:
        base = 0
    data = np.ones(n, dtype=bool)  # becomes the structural mask
    fields: dict[str, tuple[int, int, str]] = {}
    stamp = None
    names = None
    p = 0  # position from the start of the data

    def align(p: int, a: int) -> int:
        return (p + a - 1) & -a if ros2 else p

    def u32(p: int) -> int:
        if base + p + 4 > n:
            raise _Bad
        return _U32.unpack_from(raw, base + p)[0]

    def string(p: int) -> tuple[int, str]:
        p = align(p, 4)
        length = u32(p)
        end = base + p + 4 + length
        if end > n:
            raise _Bad
        if ros2:
            if length < 1 or raw[end - 1] != 0:
                raise _Bad
            text = raw[base + p + 4 : end - 1].decode()
        else:
            text = raw[base + p + 4 : end].decode()
        return p + 4 + length, text

    def number_field(p: int, name: str | None, count: int, dtype: str) -> int:
        size = np.dtype(dtype).itemsize
        if count:
            p = align(p, size)
        end = base + p + size * count
        if end > n:
            raise _Bad
        data[base + p : end] = False
        if name is not None:
            fields[name] = (base + p, count, dtype)
        return p + size * count

    for item in schema:
        kind = item[0]
        if kind == "header":
            if not ros2:
                data[base + p : base + p + 4] = False  # seq changes from message to message
                p += 4
            p = align(p, 4)
            if base + p + 8 > n:
                raise _Bad
            stamp = (base + p, base + p + 4, "<i4" if ros2 else "<u4")
            data[base + p : base + p + 8] = False
            p, _ = string(p + 8)
        elif kind == "string":
            p, _ = string(p)
        elif kind == "strings":
            p = align(p, 4)
            count = u32(p)
            p += 4
            out = []
            for _ in range(count):
                p, text = string(p)
                out.append(text)
            names = tuple(out)
        elif kind == "f64":
            p = number_field(p, item[1], item[2], "<f8")
        elif kind == "seq":
            p = align(p, 4)
            count = u32(p)
            p = number_field(p + 4, item[1], count, item[2])
        elif kind == "dims":
            p = align(p, 4)
            count = u32(p)
            p += 4
            for _ in range(count):
                p, _ = string(p)
                p = align(p, 4) + 8  # size, stride
            p = align(p, 4) + 4  # data_offset
        else:  # pragma: no cover - the schemas above
            raise ValueError(f"wire schema: unknown item {item!r}")
    rest = n - (base + p)
    if rest < 0 or rest > (3 if ros2 else 0):
        raise _Bad
    return Layout(n, stamp, fields, names, data)


def _extract(lay: Layout, rows: np.ndarray, buf: np.ndarray) -> Block:
    """The values of the messages ``buf`` (m, L) bytes, all of layout ``lay``."""
    t = None
    if lay.stamp is not None:
        s_off, ns_off, s_dtype = lay.stamp
        sec = np.ascontiguousarray(buf[:, s_off : s_off + 4]).view(s_dtype)[:, 0]
        nsec = np.ascontiguousarray(buf[:, ns_off : ns_off + 4]).view("<u4")[:, 0]
        t = sec.astype(np.float64) + nsec.astype(np.float64) * 1e-9
    fields = {}
    for name, (off, count, dtype) in lay.fields.items():
        size = np.dtype(dtype).itemsize
        a = np.ascontiguousarray(buf[:, off : off + size * count]).view(dtype)
        fields[name] = a.reshape(len(rows), count).astype(np.dtype(dtype).type)
    return Block(rows, t, fields, lay.names)


def decode(
    raws: Sequence[bytes],
    msgtype: str,
    ros2: bool,
    deserialize: Callable[[bytes, str], Any],
) -> list[Block]:
    """Blocks covering every message of ``raws`` (module docstring); ``deserialize(raw,
    msgtype)`` (rosbags') decodes the messages the walk does not take, and every message of a
    type without a schema."""
    schema = SCHEMAS.get(msgtype)
    if schema is None:
        return [from_message(deserialize(r, msgtype), msgtype, i) for i, r in enumerate(raws)]
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
    blocks: list[Block] = []
    for length in np.unique(lengths):
        rows = np.flatnonzero(lengths == length)
        buf = np.frombuffer(b"".join([raws[i] for i in rows]), dtype=np.uint8)
        buf = buf.reshape(len(rows), int(length))
        tried = 0
        while len(rows):
            if tried == MAX_LAYOUTS:  # the rest one by one: a layout each, or rosbags
                blocks += [_one(raws[j], int(j), schema, msgtype, ros2, deserialize) for j in rows]
                break
            i = int(rows[0])
            lay = layout(raws[i], schema, ros2)
            if lay is None:
                blocks.append(from_message(deserialize(raws[i], msgtype), msgtype, i))
                rows, buf = rows[1:], buf[1:]
                continue
            tried += 1
            same = (buf[:, lay.mask] == buf[0, lay.mask]).all(axis=1)
            blocks.append(_extract(lay, rows[same], buf[same]))
            rows, buf = rows[~same], buf[~same]
    blocks.sort(key=lambda b: int(b.rows[0]))
    return blocks


def _one(raw: bytes, row: int, schema, msgtype: str, ros2: bool, deserialize) -> Block:
    lay = layout(raw, schema, ros2)
    if lay is None:
        return from_message(deserialize(raw, msgtype), msgtype, row)
    return _extract(lay, np.array([row]), np.frombuffer(raw, dtype=np.uint8)[None])


def _xyz(v: Any) -> list[float]:
    return [v.x, v.y, v.z]


def from_message(msg: Any, msgtype: str, row: int) -> Block:
    """The :class:`Block` of one message deserialised by rosbags (the reference the decoded
    blocks equal): the fields of its type's schema, as (1, count) arrays."""
    h = getattr(msg, "header", None)
    t = None if h is None else np.array([h.stamp.sec + h.stamp.nanosec * 1e-9])
    names = None
    if msgtype == "sensor_msgs/msg/Imu":
        o = msg.orientation
        f = {
            "orientation": [o.x, o.y, o.z, o.w],
            "orientation_covariance": list(msg.orientation_covariance),
            "angular_velocity": _xyz(msg.angular_velocity),
            "linear_acceleration": _xyz(msg.linear_acceleration),
        }
    elif msgtype == "sensor_msgs/msg/JointState":
        names = tuple(msg.name)
        f = {k: np.asarray(getattr(msg, k), dtype=np.float64) for k in
             ("position", "velocity", "effort")}  # fmt: skip
    elif msgtype in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"):
        pose = msg.pose.pose if msgtype == "nav_msgs/msg/Odometry" else msg.pose
        o = pose.orientation
        f = {"position": _xyz(pose.position), "orientation": [o.x, o.y, o.z, o.w]}
        if msgtype == "nav_msgs/msg/Odometry":
            f |= {"linear": _xyz(msg.twist.twist.linear), "angular": _xyz(msg.twist.twist.angular)}
    else:  # the MultiArrays, of any element type
        data = np.asarray(msg.data)
        f = {"data": data.astype(np.float32 if data.dtype == np.float32 else np.float64)}
    fields = {k: np.asarray(v, dtype=getattr(v, "dtype", np.float64))[None] for k, v in f.items()}
    return Block(np.array([row]), t, fields, names)


def assemble(blocks: Sequence[Block], n: int, key: str) -> np.ndarray:
    """Field ``key`` of every row, (n, count) float64, from blocks of one count (a fixed-size
    field); raises ValueError where the counts differ (the caller names the message)."""
    counts = {b.fields[key].shape[1] for b in blocks}
    if len(counts) != 1:
        raise ValueError(f"field {key}: counts {sorted(counts)} differ between messages")
    out = np.empty((n, counts.pop()))
    for b in blocks:
        out[b.rows] = b.fields[key]
    return out
