"""``info()`` of a bag: topics, types, counts, times, frames, point fields, calibration.

Per-topic start/end come from one pass over the bag's message records (no decoding) when its
storage files total at most ``FULL_SCAN_BYTES``; for larger bags every topic gets the bag's
start/end (rates are then approximate, and a note says so). Only the first message of each
usable topic is decoded. :data:`KIND_OF_TYPE` (the message types read, by stream kind) is
here so that the bag reader imports this module and not the other way round.
"""

from __future__ import annotations

from pathlib import Path

from mapweave.errors import InputError
from mapweave.io import ouster
from mapweave.io import ros_msgs as rm
from mapweave.io.base import InputInfo, StreamInfo
from mapweave.io.ros_msgs import POINTFIELD_DTYPES
from mapweave.io.ros_tf import first_message

#: The message types a bag reader decodes, and the stream kind of each.
KIND_OF_TYPE = {
    "sensor_msgs/msg/PointCloud2": "lidar",
    "sensor_msgs/msg/Imu": "imu",
    "sensor_msgs/msg/Image": "camera",
    "sensor_msgs/msg/CompressedImage": "camera",
    "sensor_msgs/msg/CameraInfo": "camera_info",
    "tf2_msgs/msg/TFMessage": "tf",
    "tf/msg/tfMessage": "tf",
}
FULL_SCAN_BYTES = 2 * 2**30
CLOCK_GAP = 5.0
VENDOR_NOTES = {
    "ouster_ros/msg/PacketMsg": "raw Ouster packets",
    "velodyne_msgs/msg/VelodyneScan": "raw Velodyne packets",
    "livox_ros_driver/msg/CustomMsg": "Livox custom point format",
    "livox_ros_driver2/msg/CustomMsg": "Livox custom point format",
    "hesai_ros_driver/msg/UdpFrame": "raw Hesai packets",
}
TYPE_NAMES = {
    "i1": "i8",
    "u1": "u8",
    "i2": "i16",
    "u2": "u16",
    "i4": "i32",
    "u4": "u32",
    "f4": "f32",
    "f8": "f64",
}
READ_TYPES = "sensor_msgs PointCloud2, Imu, Image, CompressedImage, CameraInfo; tf2_msgs TFMessage"


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    return path.stat().st_size


def _scan_times(reader) -> tuple[dict[str, list[int]], dict[str, object]]:
    """Per topic [first ns, last ns] and the first decoded message of each usable topic."""
    times: dict[str, list[int]] = {}
    firsts: dict[str, object] = {}
    for conn, ts, raw in reader.raw(set(reader.topics)):
        span = times.setdefault(conn.topic, [ts, ts])
        span[0], span[1] = min(span[0], ts), max(span[1], ts)
        if conn.topic not in firsts and conn.msgtype in KIND_OF_TYPE:
            try:
                firsts[conn.topic] = reader.bag.deserialize(raw, conn.msgtype)
            except Exception:  # reported as undecodable below
                firsts[conn.topic] = None
    return times, firsts


def _describe(stream: StreamInfo, msg) -> None:
    """Frame id, point fields and image/camera details of the first message."""
    header = getattr(msg, "header", None)
    stream.frame_id = header.frame_id if header is not None else ""
    if stream.kind == "lidar":
        order = ">" if msg.is_bigendian else ""
        stream.fields = [
            f"{f.name}:{order}{TYPE_NAMES.get(POINTFIELD_DTYPES.get(f.datatype, ''), '?')}"
            for f in msg.fields
        ]
        stream.note = f"{msg.height}x{msg.width} points"
    elif stream.kind == "camera":
        fmt = getattr(msg, "encoding", None) or getattr(msg, "format", "")
        size = f"{msg.width}x{msg.height} " if hasattr(msg, "width") else ""
        stream.note = f"{size}{fmt}".strip()
    elif stream.kind == "camera_info":
        stream.note = f"{msg.width}x{msg.height} {msg.distortion_model or 'no distortion'}"
    elif stream.kind == "tf":
        stream.frame_id = ", ".join(
            sorted({f"{t.header.frame_id}->{t.child_frame_id}" for t in msg.transforms})
        )


def _clock_note(stream: StreamInfo, msg, span) -> None:
    """Note header stamps far (> CLOCK_GAP s) from the record time: another clock."""
    header = getattr(msg, "header", None)
    if header is None or span is None:
        return
    gap = rm.stamp_ns(header) * 1e-9 - span[0] * 1e-9
    if abs(gap) > CLOCK_GAP:
        note = f"header stamps are {gap:+.1f} s from record time (another clock?)"
        stream.note = f"{stream.note}; {note}" if stream.note else note


def _streams(reader, times, firsts, approximate: bool) -> list[StreamInfo]:
    bag = reader.bag
    streams = []
    for topic, (typ, count) in sorted(reader.topics.items()):
        kind = KIND_OF_TYPE.get(typ, "other")
        span = times.get(topic)
        if approximate and count:
            span = [bag.start_time, bag.end_time]
        s = StreamInfo(
            name=topic,
            kind=kind,
            msgtype=typ,
            count=count,
            start=rm.ns_to_seconds(span[0]) if span else None,
            end=rm.ns_to_seconds(span[1]) if span else None,
        )
        if typ in ouster.PACKET_TYPES or typ == ouster.METADATA_TYPE:
            _ouster_stream(reader, s)
        if s.kind == "other" and s.usable:
            s.usable = False
            s.note = VENDOR_NOTES.get(typ, "type not read by mapweave")
        elif s.kind in ("lidar", "imu", "metadata") and typ not in KIND_OF_TYPE:
            pass
        elif firsts.get(topic) is not None:
            _describe(s, firsts[topic])
            _clock_note(s, firsts[topic], times.get(topic))
        elif topic in firsts:
            s.usable, s.note = False, "messages cannot be decoded"
        streams.append(s)
    return streams


def _ouster_stream(reader, s: StreamInfo) -> None:
    """Kind, count and note of an Ouster packet or metadata topic (decoded with ouster-sdk)."""
    lidar = next(iter(t for t in reader.topics_of("lidar") if reader.topics[t][0] != s.msgtype), "")
    if s.msgtype == ouster.METADATA_TYPE:
        packets = any(typ in ouster.PACKET_TYPES for typ, _ in reader.topics.values())
        if packets and ouster.metadata_topic(reader.topics, lidar or s.name) == s.name:
            s.kind, s.note = "metadata", "Ouster sensor metadata (JSON)"
        return
    s.kind = ouster.packet_kind(s.name, s.msgtype) or "other"
    if s.kind == "other":
        s.usable, s.note = False, "Ouster packets of an unknown stream"
        return
    try:
        decoder = reader.ouster_decoder()
    except InputError as err:
        s.usable, s.note = False, f"raw Ouster packets: {err.bare_message}"
        return
    s.frame_id = "os_sensor" if s.kind == "lidar" else "os_imu"
    if s.kind == "lidar":
        packets, s.count = s.count, s.count // decoder.packets_per_scan
        if s.end is not None and s.count > 1:  # span of the scans' first packets: rate in scans/s
            n = decoder.packets_per_scan
            s.end -= (n - 1) / n / max(float(decoder.info.format.fps), 1.0)
        s.note = f"{decoder.describe()}; {packets} packets"
    else:
        s.note = "Ouster IMU packets"


def _calibration(reader, firsts) -> list[str]:
    out = []
    for topic in reader.topics_of("camera_info"):
        msg = firsts.get(topic)
        if msg is None:
            continue
        try:
            cam = rm.camera_model_from_info(msg, topic)
        except InputError as err:
            out.append(f"CameraInfo {topic}: unusable ({err.bare_message})")
            continue
        K = cam.K
        out.append(
            f"CameraInfo {topic}: {cam.width}x{cam.height} fx={K[0, 0]:.2f} "
            f"fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f} "
            f"{msg.distortion_model or 'no distortion'} frame {cam.frame_id}"
        )
    out += [f"tf_static: {d}" for d in reader.transform_tree().describe()]
    cam = reader.camera_model()
    if cam is not None and cam.T_cam_lidar is not None:
        out.append(f"T_cam_lidar ({cam.frame_id} <- LiDAR frame) from tf_static")
    return out


def _notes(reader) -> list[str]:
    notes = []
    for kind in ("lidar", "imu", "camera"):
        try:
            topic = reader.topic(kind)
        except InputError as err:
            notes.append(err.bare_message)
            continue
        if topic:
            notes.append(f"{kind} topic: {topic}")
        elif kind == "lidar":
            notes.append(
                "no usable LiDAR topic (sensor_msgs/PointCloud2): mapweave cannot run "
                "odometry or mapping on this bag"
            )
    return notes


def bag_info(reader) -> InputInfo:
    """The InputInfo of an open :class:`~mapweave.io.rosbag.RosbagReader`."""
    approximate = _size(reader.path) > FULL_SCAN_BYTES
    if approximate:
        times = {}
        firsts = {
            t: first_message(reader.bag, reader.raw, t)
            for t, (typ, _) in reader.topics.items()
            if typ in KIND_OF_TYPE
        }
    else:
        times, firsts = _scan_times(reader)
    info = InputInfo(
        path=reader.path,
        kind=reader.kind,
        streams=_streams(reader, times, firsts, approximate),
        calibration=_calibration(reader, firsts),
        notes=_notes(reader),
    )
    if any(not s.usable for s in info.streams):
        info.notes.append(f"unusable topics: mapweave reads {READ_TYPES}")
    if approximate:
        info.notes.append("large bag: topic start/end and rates are taken from the whole bag")
    if reader.note:
        info.notes.append(reader.note)
    return info
