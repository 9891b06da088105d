"""Helpers for the ROS bag tests: hand-built PointCloud2 messages and raw bag writing.

Clouds are packed here with ``struct`` point by point (slow, but independent of the numpy
decoder under test), so the decoder is checked against values this file put in the bytes.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS2 = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)
CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


def header(ts, ns: int, frame_id: str = "lidar", ros1: bool = False):
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    if ros1:
        return t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def pack_cloud(
    layout,
    columns: dict[str, list],
    ns: int,
    *,
    point_step: int,
    width: int,
    height: int = 1,
    row_pad: int = 0,
    bigendian: bool = False,
    ts=TS2,
    ros1: bool = False,
    frame_id: str = "lidar",
):
    """PointCloud2 with fields ``layout`` = [(name, offset, typecode)], packed with struct.

    ``columns`` holds width*height values per field in row-major order; each row is followed
    by ``row_pad`` junk bytes and each point by junk up to ``point_step``.
    """
    order = ">" if bigendian else "<"
    rows = []
    for r in range(height):
        row = bytearray()
        for c in range(width):
            point = bytearray(b"\xab" * point_step)  # junk padding must be ignored
            for name, off, typ in layout:
                struct.pack_into(order + STRUCT[typ], point, off, columns[name][r * width + c])
            row += point
        rows.append(bytes(row) + b"\xcd" * row_pad)
    data = np.frombuffer(b"".join(rows), dtype=np.uint8)
    t = ts.types
    fields = [
        t["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=CODES[ty], count=1)
        for n, o, ty in layout
    ]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header(ts, ns, frame_id, ros1),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=bigendian,
        point_step=point_step,
        row_step=width * point_step + row_pad,
        data=data,
        is_dense=False,
    )


def write_ros2_raw(path: Path, messages, storage: str = "mcap") -> None:
    """A ROS 2 bag of (topic, msgtype, bag ns, message) written with rosbags directly."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    conns = {}
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for topic, msgtype, ns, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=TS2)
            w.write(conns[topic], ns, TS2.serialize_cdr(msg, msgtype))


TF_MSG_ROS1 = "geometry_msgs/TransformStamped[] transforms\n"


def ros1_typestore():
    """The ROS 1 Noetic store plus tf2_msgs/TFMessage (not in rosbags' Noetic store)."""
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(TF_MSG_ROS1, "tf2_msgs/msg/TFMessage"))
    return ts


def write_ros1(path: Path, messages, ts) -> None:
    """A ROS 1 bag of (topic, msgtype, bag ns, message) written with rosbags.rosbag1.Writer."""
    from rosbags.rosbag1 import Writer

    conns = {}
    with Writer(path) as w:
        for topic, msgtype, ns, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_ros1(msg, msgtype))
