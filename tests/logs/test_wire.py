"""The vectorised wire decoding of bag messages against rosbags' deserialisers, bit for bit:
ROS 1 and ROS 2, every type with a schema, frame_id strings of several lengths (so the fields
after them sit at every alignment), joint names in two orders, empty and full sequences, more
layouts of one length than are tried at once, and messages the walk refuses (big-endian CDR, a
truncated message), which go through rosbags."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from optistate_env.logs.wire import MAX_LAYOUTS, SCHEMAS, decode, from_message

ROS = {1: Stores.ROS1_NOETIC, 2: Stores.ROS2_HUMBLE}
JOINTS = [f"{leg}_{j}_joint" for leg in ("FL", "FR", "RL", "RR") for j in ("hip", "thigh", "knee")]


def _messages(ts, version: int, rng: np.random.Generator) -> list[tuple[str, object]]:
    T = ts.types
    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    frames = ["", "b", "imu", "base", "base_", "trunk_1", "odom_fra", "a_long_frame_id"]

    def header(k: int) -> object:
        stamp = T["builtin_interfaces/msg/Time"](sec=int(rng.integers(0, 2_000_000_000)),
                                                 nanosec=int(rng.integers(0, 10**9)))  # fmt: skip
        frame = frames[k % len(frames)]
        if version == 1:
            return T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec() -> object:
        return Vec(*rng.standard_normal(3))

    def quat() -> object:
        return Quat(*rng.standard_normal(4))

    out: list[tuple[str, object]] = []
    for k in range(40):
        out.append(("sensor_msgs/msg/Imu", T["sensor_msgs/msg/Imu"](
            header=header(k), orientation=quat(), orientation_covariance=rng.standard_normal(9),
            angular_velocity=vec(), angular_velocity_covariance=rng.standard_normal(9),
            linear_acceleration=vec(), linear_acceleration_covariance=rng.standard_normal(9),
        )))  # fmt: skip
        names = JOINTS if k % 3 else JOINTS[::-1]
        n_eff = 0 if k % 4 == 0 else 12
        out.append(("sensor_msgs/msg/JointState", T["sensor_msgs/msg/JointState"](
            header=header(k), name=names, position=rng.standard_normal(12),
            velocity=rng.standard_normal(12), effort=rng.standard_normal(n_eff),
        )))  # fmt: skip
        Point = T["geometry_msgs/msg/Point"]
        pose = T["geometry_msgs/msg/Pose"](position=Point(*rng.standard_normal(3)),
                                           orientation=quat())  # fmt: skip
        out.append(("geometry_msgs/msg/PoseStamped",
                    T["geometry_msgs/msg/PoseStamped"](header=header(k), pose=pose)))  # fmt: skip
        twist = T["geometry_msgs/msg/Twist"](linear=vec(), angular=vec())
        out.append(("nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
            header=header(k), child_frame_id=frames[(k + 3) % len(frames)],
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                           covariance=rng.standard_normal(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                             covariance=rng.standard_normal(36)),
        )))  # fmt: skip
        dims = (
            []
            if k % 2
            else [T["std_msgs/msg/MultiArrayDimension"](label="legs"[: k % 5], size=4, stride=4)]
        )
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=k % 3)
        for kind, dtype in (("Float64", np.float64), ("Float32", np.float32), ("Int32", np.int32)):
            data = (10 * rng.standard_normal(4 + k % 2)).astype(dtype)
            out.append((f"std_msgs/msg/{kind}MultiArray",
                        T[f"std_msgs/msg/{kind}MultiArray"](layout=layout, data=data)))  # fmt: skip
    return out


def _same(block_a, ja, block_b, jb) -> None:
    assert (block_a.t is None) == (block_b.t is None)
    if block_a.t is not None:
        assert block_a.t[ja].tobytes() == block_b.t[jb].tobytes()
    assert block_a.names == block_b.names
    assert block_a.fields.keys() == block_b.fields.keys()
    for k, v in block_b.fields.items():
        got = block_a.fields[k][ja]
        assert got.dtype == v[jb].dtype and got.tobytes() == v[jb].tobytes(), k


@pytest.mark.parametrize("version", [1, 2])
def test_wire_decoding_equals_rosbags(version):
    ts = get_typestore(ROS[version])
    ser = ts.serialize_ros1 if version == 1 else ts.serialize_cdr
    deser = ts.deserialize_ros1 if version == 1 else ts.deserialize_cdr
    by_type: dict[str, list] = {}
    for msgtype, msg in _messages(ts, version, np.random.default_rng(version)):
        by_type.setdefault(msgtype, []).append(bytes(ser(msg, msgtype)))
    assert set(SCHEMAS) <= set(by_type)
    for msgtype, raws in by_type.items():
        calls = []

        def counting(raw, typ, calls=calls):
            calls.append(raw)
            return deser(raw, typ)

        blocks = decode(raws, msgtype, version == 2, counting)
        rows = np.concatenate([b.rows for b in blocks])
        assert sorted(rows) == list(range(len(raws))), msgtype
        if msgtype in SCHEMAS:
            assert not calls, f"{msgtype}: {len(calls)} messages went through rosbags"
            assert max(len(b.rows) for b in blocks) > 1, msgtype  # batched, not one by one
        for b in blocks:
            for j, row in enumerate(b.rows):
                ref = from_message(deser(raws[row], msgtype), msgtype, int(row))
                _same(b, j, ref, 0)


def test_wire_refused_messages_go_through_rosbags():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(3)
    msgs = [m for t, m in _messages(ts, 2, rng) if t == "sensor_msgs/msg/Imu"][:6]
    raws = [bytes(ts.serialize_cdr(m, "sensor_msgs/msg/Imu")) for m in msgs]
    raws[1] = bytes(ts.serialize_cdr(msgs[1], "sensor_msgs/msg/Imu", little_endian=False))
    padded = raws[2] = raws[2] + b"\x00" * 8  # bytes left over: not the layout
    calls = []

    def counting(raw, typ):
        calls.append(raw)
        if raw == padded:
            raw = raw[:-8]
        return ts.deserialize_cdr(raw, typ)

    blocks = decode(raws, "sensor_msgs/msg/Imu", True, counting)
    assert len(calls) == 2
    for b in blocks:
        for j, row in enumerate(b.rows):
            ref = from_message(msgs[row], "sensor_msgs/msg/Imu", int(row))
            _same(b, j, ref, 0)


def test_wire_many_layouts_of_one_length():
    """More distinct frame_ids of one length than MAX_LAYOUTS: the rest one by one, equal."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    rng = np.random.default_rng(4)
    raws, msgs = [], []
    for k in range(3 * MAX_LAYOUTS):
        stamp = T["builtin_interfaces/msg/Time"](sec=k, nanosec=int(rng.integers(0, 10**9)))
        h = T["std_msgs/msg/Header"](stamp=stamp, frame_id=f"f{k:03d}")
        m = T["geometry_msgs/msg/PoseStamped"](header=h, pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](*rng.standard_normal(3)),
            orientation=T["geometry_msgs/msg/Quaternion"](*rng.standard_normal(4))))  # fmt: skip
        msgs.append(m)
        raws.append(bytes(ts.serialize_cdr(m, "geometry_msgs/msg/PoseStamped")))
    blocks = decode(raws, "geometry_msgs/msg/PoseStamped", True, ts.deserialize_cdr)
    assert len(blocks) == len(raws)
    for b in blocks:
        ref = from_message(msgs[b.rows[0]], "geometry_msgs/msg/PoseStamped", int(b.rows[0]))
        _same(b, 0, ref, 0)
