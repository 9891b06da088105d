"""Ouster packet bags: ``ouster_ros`` / ``ouster_sensor_msgs`` PacketMsg decoded with ouster-sdk.

The Ouster ROS driver records the sensor's UDP packets as they came (``<ns>/lidar_packets``,
``<ns>/imu_packets``, message ``PacketMsg`` = ``uint8[] buf``) beside the sensor's metadata
JSON (``<ns>/metadata``, std_msgs/String). :class:`OusterDecoder` turns them into mapweave
types with ouster-sdk (``ouster.sdk.core``: ``SensorInfo`` parses the metadata, ``FrameBatcher``
assembles LiDAR packets into a ``LidarFrame``, ``XYZLut`` gives the points, ``ImuPacket`` the
IMU samples); only the SDK's packet decoding is used, none of its readers or tools.

- A :class:`~mapweave.types.Scan` per completed frame: the valid pixels (range > 0, column
  status valid) as points in the sensor frame (``os_sensor``, what the SDK reports), intensity
  from ``REFLECTIVITY`` (else ``SIGNAL``), ring = beam row, and per-point times for deskew: a
  frame's fields are staggered (each column is one firing), so a pixel's time is its column's
  timestamp; ``time_offsets`` are from the first valid column's timestamp (the scan's stamp).
- IMU samples (gyro rad/s, accel m/s^2 as the SDK reports them) in the IMU frame ``os_imu``;
  :meth:`OusterDecoder.T_imu_lidar` is the IMU-LiDAR extrinsic from the metadata
  (``inv(imu_to_sensor_transform)``, millimetres converted to metres).

Clock: the packets carry the sensor's clock. With PTP (or any clock within :data:`CLOCK_GAP`
of the bag's record time) it is used as is; otherwise (the free-running internal oscillator,
which counts from power-on) sensor time is mapped to bag time by one constant offset, the record
time of the first LiDAR packet minus the sensor time of its last column (a packet is sent when
its last column is measured), for LiDAR and IMU alike, so their relative
timing is the sensor's. Approximation: the driver's receive latency (~1 ms) is in the offset and
oscillator drift over a recording is not corrected.

ouster-sdk is optional (see docs/ouster.md for why it is installed with ``--no-deps``): without
it, packet topics are listed by ``mapweave info`` with a note and reading them raises an
InputError saying how to install it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.types import Scan

log = logging.getLogger(__name__)

#: The message types of recorded Ouster packets (ROS 1 and ROS 2 drivers, older ROS 2 name).
PACKET_TYPES = (
    "ouster_ros/msg/PacketMsg",
    "ouster_sensor_msgs/msg/PacketMsg",
    "ouster_msgs/msg/PacketMsg",
)
#: The definition of PacketMsg (the same in every driver version).
PACKET_MSG = "uint8[] buf"
METADATA_TYPE = "std_msgs/msg/String"
CLOCK_GAP = 5.0
SDK_VERSION = "1.0.1"
INSTALL_HINT = (
    "install ouster-sdk: `make install-ouster` or "
    f"`pip install --no-deps ouster-sdk=={SDK_VERSION}` (docs/ouster.md)"
)


def register_types(store) -> None:
    """Add the PacketMsg definitions to a rosbags typestore (ROS 2 bags carry no definitions
    a reader can rely on)."""
    from rosbags.typesys import get_types_from_msg

    for name in PACKET_TYPES:
        if name not in store.types:
            store.register(get_types_from_msg(PACKET_MSG, name))


def packet_kind(topic: str, msgtype: str) -> str | None:
    """``"lidar"`` or ``"imu"`` for an Ouster packet topic (by the driver's topic names), else
    None."""
    if msgtype not in PACKET_TYPES:
        return None
    leaf = topic.rstrip("/").rsplit("/", 1)[-1]
    if "lidar" in leaf:
        return "lidar"
    if "imu" in leaf:
        return "imu"
    return None


def metadata_topic(topics: dict[str, tuple[str, int]], lidar_topic: str) -> str | None:
    """The metadata String topic beside ``lidar_topic`` (same namespace), else the only one."""
    cands = sorted(t for t, (typ, _) in topics.items() if typ == METADATA_TYPE and "metadata" in t)
    ns = lidar_topic.rsplit("/", 1)[0]
    near = [t for t in cands if t.rsplit("/", 1)[0] == ns]
    if near:
        return near[0]
    return cands[0] if len(cands) == 1 else None


def sdk():
    """``ouster.sdk.core``, or None when ouster-sdk is not installed."""
    try:
        from ouster.sdk import core
    except ImportError:
        return None
    return core


def require_sdk(path: Path | str | None = None):
    core = sdk()
    if core is None:
        raise InputError(f"Ouster packets need ouster-sdk; {INSTALL_HINT}", path=path)
    return core


class OusterDecoder:
    """Decodes one sensor's LiDAR and IMU packets (see the module docstring).

    ``metadata`` is the sensor's metadata JSON text; ``source`` names where it came from (the
    bag topic or the ``--metadata`` file) for error messages.
    """

    def __init__(self, metadata: str, source: Path | str, *, field: str = "metadata"):
        core = require_sdk(source)
        try:
            self.info = core.SensorInfo(metadata)
            self.format = core.PacketFormat(self.info)
        except (RuntimeError, ValueError) as err:
            raise InputError(
                f"not usable Ouster sensor metadata (expected the sensor's metadata JSON: {err})",
                path=source,
                field=field,
            ) from None
        self._core = core
        self._lut = core.XYZLut(self.info)
        self.offset_ns: int | None = None  # bag time - sensor time, set by the first LiDAR packet
        self.bad_packets = 0

    # -- description ------------------------------------------------------------------------
    @property
    def packets_per_scan(self) -> int:
        f = self.info.format
        n = int(f.lidar_packets_per_frame())  # 0 in some metadata: then whole columns
        return n or -(-int(f.columns_per_frame) // int(f.columns_per_packet))

    def describe(self) -> str:
        f = self.info.format
        return (
            f"Ouster {self.info.prod_line} {self.info.config.lidar_mode} {f.udp_profile_lidar}: "
            f"{f.pixels_per_column}x{f.columns_per_frame}, {self.packets_per_scan} packets a scan"
        )

    def T_imu_lidar(self) -> np.ndarray:
        """4x4 ``T_imu_lidar`` (LiDAR points = ``os_sensor`` frame) from the metadata, metres."""
        T_sensor_imu = np.array(self.info.imu_to_sensor_transform, dtype=np.float64)
        T_sensor_imu[:3, 3] *= 1e-3
        return np.linalg.inv(T_sensor_imu)

    # -- clock ----------------------------------------------------------------------------------
    def set_clock(self, record_ns: int, sensor_ns: int) -> None:
        """Fix the sensor-to-bag clock offset from one (record time, sensor time) pair."""
        gap = record_ns - sensor_ns
        self.offset_ns = 0 if abs(gap) <= CLOCK_GAP * 1e9 else gap

    def _seconds(self, sensor_ns: int, record_ns: int) -> float:
        if self.offset_ns is None:
            self.set_clock(record_ns, sensor_ns)
        ns = int(sensor_ns) + int(self.offset_ns)
        return ns // 1_000_000_000 + (ns % 1_000_000_000) / 1e9

    def prime_clock(self, buf, record_ns: int) -> None:
        """Fix the clock offset from a LiDAR packet (the reader passes the first one, so that
        LiDAR and IMU streams read separately share one offset)."""
        packet = self._lidar_packet(buf)
        if packet is not None:
            self.set_clock(int(record_ns), self._packet_time(packet))

    def _packet_time(self, packet) -> int:
        """Sensor time (ns) of a LiDAR packet's last valid column (its last, if none is): the
        packet leaves the sensor after its last column, so its record time is closest to it."""
        col = self._core.ColHeader
        ts = np.asarray(self.format.packet_header(col.TIMESTAMP, packet.buf)).reshape(-1)
        ok = np.asarray(self.format.packet_header(col.STATUS, packet.buf)).reshape(-1) & 1
        return int(ts[np.flatnonzero(ok)[-1]] if ok.any() else ts[-1])

    # -- packets --------------------------------------------------------------------------------
    def _lidar_packet(self, buf):
        data = np.frombuffer(bytes(buf), dtype=np.uint8)
        if len(data) != self.format.lidar_packet_size:
            return None
        packet = self._core.LidarPacket(self.format)
        packet.buf[:] = data
        return packet

    def assembler(self) -> list:
        """A fresh [FrameBatcher, LidarFrame, pending] per pass over a bag: a batcher that has
        seen later frames drops the earlier ones a second pass brings."""
        return [self._core.FrameBatcher(self.info), self._core.LidarFrame(self.info), False]

    def flush(self, assembler, record_ns: int) -> Scan | None:
        """The frame still being assembled at the end of a pass (packets missing, or the bag
        cut mid-sweep): its valid columns as a Scan, else None."""
        if not assembler[2]:
            return None
        assembler[2] = False
        return self._scan(assembler[1], record_ns)

    def lidar(self, buf, record_ns: int, assembler) -> Scan | None:
        """Feed one LiDAR packet to ``assembler`` (:meth:`assembler`); the finished Scan when
        it completes a frame, else None."""
        batcher, frame, _ = assembler
        packet = self._lidar_packet(buf)
        if packet is None:
            self.bad_packets += 1
            return None
        packet.host_timestamp = int(record_ns)
        if self.offset_ns is None:
            self.set_clock(int(record_ns), self._packet_time(packet))
        if not batcher.batch(packet, frame):
            assembler[2] = True
            return None
        assembler[2] = False
        return self._scan(frame, record_ns)

    def _scan(self, frame, record_ns: int) -> Scan | None:
        ranges = np.asarray(frame.field("RANGE"))
        status = np.asarray(frame.status) & 1
        valid = (ranges > 0) & status.astype(bool)[None, :]
        if not valid.any():
            return None
        ts = np.asarray(frame.timestamp, dtype=np.int64)
        cols = np.flatnonzero(status)
        t0 = int(ts[cols[0]])
        rows, cidx = np.nonzero(valid)
        xyz = self._lut(frame)[rows, cidx]
        names = set(frame.fields)
        inten = next((n for n in ("REFLECTIVITY", "SIGNAL") if n in names), None)
        return Scan(
            stamp=self._seconds(t0, record_ns),
            points=xyz.astype(np.float32),
            intensity=None if inten is None else np.asarray(frame.field(inten))[rows, cidx],
            time_offsets=(ts[cidx] - t0) * 1e-9,
            ring=rows.astype(np.uint16),
            frame_id="os_sensor",
        )

    def imu(self, buf, record_ns: int) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(stamp s, gyro (3,), accel (3,)) of one IMU packet, None when it is malformed."""
        data = np.frombuffer(bytes(buf), dtype=np.uint8)
        if len(data) != self.format.imu_packet_size:
            self.bad_packets += 1
            return None
        packet = self._core.ImuPacket(self.format)
        packet.buf[:] = data
        gyro = np.asarray(packet.gyro(), dtype=np.float64).reshape(-1, 3)[0]
        accel = np.asarray(packet.accel(), dtype=np.float64).reshape(-1, 3)[0]
        stamp_ns = int(np.asarray(packet.gyro_ts()).reshape(-1)[0])
        return self._seconds(stamp_ns, record_ns), gyro, accel


def read_metadata_file(path: Path | str) -> str:
    """The text of a ``--metadata`` file, or an InputError naming it."""
    p = Path(path)
    try:
        return p.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read the Ouster metadata file ({err})", path=p) from None
