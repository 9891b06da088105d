"""ROS 1 bags, ROS 2 bags (sqlite3 or mcap storage) and bare .mcap/.db3 files, through rosbags.

:class:`RosbagReader` streams, in stamp order and without loading the bag:

- :class:`~mapweave.types.Scan` from sensor_msgs/PointCloud2 (any layout, see
  :mod:`mapweave.io.ros_cloud` for the per-point time rule); empty clouds are skipped;
- :class:`~mapweave.types.ImuBatch` from sensor_msgs/Imu: the consecutive samples between two
  other messages of the ordered stream form one batch (so a batch is the IMU between scans or
  frames; at most ``max_imu_batch`` samples);
- :class:`~mapweave.types.CameraFrame` from sensor_msgs/Image and CompressedImage, carrying the
  CameraModel of the matching CameraInfo with ``T_cam_lidar`` from tf_static when present.

Order: messages are decoded in bag (receive-time) order and re-sorted by header stamp in a
buffer of ``reorder_window`` seconds of bag time. A message whose stamp is not later than the
last one emitted on its topic (out of order by more than the window, or duplicated) is dropped
and counted in a warning. A header stamp of zero is replaced by the bag receive time.

Topics are chosen by argument or, when there is exactly one of a kind, automatically; several
candidates raise an InputError naming them and the option to use (the choice is made only for
the kinds a call streams, so an ambiguous camera does not stop :meth:`RosbagReader.scans`).
"""

from __future__ import annotations

import heapq
import io
import logging
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from mapweave.errors import InputError
from mapweave.io import ouster
from mapweave.io import ros_msgs as rm
from mapweave.io.base import InputInfo, Reader
from mapweave.io.images import MAX_IMAGE_PIXELS, image_size
from mapweave.io.ros_cloud import scan_from_cloud
from mapweave.io.ros_info import KIND_OF_TYPE, bag_info
from mapweave.io.ros_source import open_bag
from mapweave.io.ros_tf import TransformTree, first_message
from mapweave.types import CameraFrame, CameraModel, ImuBatch, Scan

log = logging.getLogger(__name__)

OPTION = {
    "lidar": "lidar_topic (--lidar-topic)",
    "imu": "imu_topic (--imu-topic)",
    "camera": "camera_topic (--camera-topic)",
    "camera_info": "camera_info_topic (--camera-info-topic)",
}
WANTED = {
    "lidar": "sensor_msgs/PointCloud2",
    "imu": "sensor_msgs/Imu",
    "camera": "sensor_msgs/Image or CompressedImage",
    "camera_info": "sensor_msgs/CameraInfo",
}


class RosbagReader(Reader):
    """Reader of ROS 1/2 bags; see the module docstring for order, batching and topic choice.

    ``lidar_topic``, ``imu_topic``, ``camera_topic`` and ``camera_info_topic`` pick topics
    (default: the only one of its kind; an image topic ``X/compressed`` published beside ``X``
    counts as the same stream; the CameraInfo beside the camera topic). ``reorder_window`` is
    the re-sorting window in seconds of bag time, ``max_imu_batch`` the largest ImuBatch.
    """

    kind = "ros2-bag"
    takes_topics = True

    def __init__(
        self,
        path: str | Path,
        lidar_topic: str | None = None,
        imu_topic: str | None = None,
        camera_topic: str | None = None,
        camera_info_topic: str | None = None,
        *,
        reorder_window: float = 1.0,
        max_imu_batch: int = 2000,
        metadata: str | Path | None = None,
    ):
        super().__init__(path)
        self.kind = "ros1-bag" if self.path.suffix == ".bag" else "ros2-bag"
        self.reorder_window = reorder_window
        self.max_imu_batch = max_imu_batch
        self._bag = open_bag(self.path)
        self.topics: dict[str, tuple[str, int]] = {}  # name → (msgtype, count)
        for c in self._bag.connections:
            typ, n = self.topics.get(c.topic, (c.msgtype, 0))
            self.topics[c.topic] = (typ, n + c.msgcount)
        self._requested = {
            "lidar": lidar_topic,
            "imu": imu_topic,
            "camera": camera_topic,
            "camera_info": camera_info_topic,
        }
        for kind, topic in self._requested.items():
            if topic is not None:
                self._check_requested(kind, topic)
        self._tree: TransformTree | None = None
        self._camera: CameraModel | None | bool = False  # False: not looked up yet
        self._metadata = None if metadata is None else Path(metadata)
        self._ouster: ouster.OusterDecoder | None = None

    # -- topic choice ---------------------------------------------------------------------
    def topics_of(self, kind: str) -> list[str]:
        return sorted(
            t
            for t, (typ, _) in self.topics.items()
            if (KIND_OF_TYPE.get(typ) or ouster.packet_kind(t, typ)) == kind
        )

    def _listing(self) -> str:
        return ", ".join(f"{t} ({typ}, {n})" for t, (typ, n) in sorted(self.topics.items()))

    def _check_requested(self, kind: str, topic: str) -> None:
        if topic not in self.topics_of(kind):
            have = self.topics_of(kind) or ["none"]
            raise InputError(
                f"topic {topic!r} is not a {WANTED[kind]} topic of this bag "
                f"(candidates: {', '.join(have)}; topics: {self._listing()})",
                path=self.path,
                field=OPTION[kind].split(" ")[0],
            )

    def topic(self, kind: str) -> str | None:
        """The topic used for ``kind``: the requested one, the only candidate, or None."""
        if self._requested.get(kind):
            return self._requested[kind]
        cands = self.topics_of(kind)
        # X/compressed beside X is the same image stream: the raw one is used
        cands = [
            c
            for c in cands
            if c.removesuffix("/compressed") == c or c.removesuffix("/compressed") not in cands
        ]
        if len(cands) > 1:
            raise InputError(
                f"several {WANTED[kind]} topics ({', '.join(cands)}); choose one "
                f"with {OPTION[kind]}",
                path=self.path,
            )
        return cands[0] if cands else None

    def _topic_or_none(self, kind: str) -> str | None:
        """Like :meth:`topic`, but None instead of an error when the choice is ambiguous."""
        try:
            return self.topic(kind)
        except InputError:
            return None

    def image_topic(self) -> str | None:
        """The camera topic (:meth:`topic`), None when there is none or several."""
        return self._topic_or_none("camera")

    def require_lidar(self) -> str:
        """The LiDAR topic, or an InputError listing the bag's topics when there is none."""
        topic = self.topic("lidar")
        if topic is None:
            raise InputError(
                "no usable LiDAR topic (sensor_msgs/PointCloud2 or Ouster packets); topics: "
                f"{self._listing() or 'none'}",
                path=self.path,
            )
        return topic

    # -- streaming ------------------------------------------------------------------------
    def scans(self) -> Iterator[Scan]:
        self.require_lidar()
        yield from self.messages(("lidar",))

    def imu(self) -> Iterator[ImuBatch]:
        yield from self.messages(("imu",))

    def frames(self) -> Iterator[CameraFrame]:
        yield from self.messages(("camera",))

    def messages(self, kinds: tuple[str, ...] | None = None):
        """Scans, IMU batches and camera frames of the chosen topics of ``kinds`` (default:
        all three), in stamp order; only those topics are read."""
        kinds = ("lidar", "imu", "camera") if kinds is None else kinds
        chosen = {k: t for k in kinds if (t := self.topic(k)) is not None}
        if not chosen:
            return
        if "camera" in chosen:
            self.camera_model()  # calibration is read before the main pass starts
        ordered = self._ordered(self._decoded({t: k for k, t in chosen.items()}))
        yield from self._batched(ordered)

    @property
    def bag(self):
        """The open rosbags reader (or :class:`~mapweave.io.ros_source.RecoveredMcap`)."""
        return self._bag

    @property
    def note(self) -> str | None:
        """What opening the bag had to work around (a cut-off MCAP file), else None."""
        return getattr(self._bag, "note", None)  # only RecoveredMcap has one

    def raw(self, topics):
        """(connection, bag ns, raw) of ``topics``; a read error ends the stream with a warning."""
        conns = [c for c in self._bag.connections if c.topic in topics]
        it = self._bag.messages(conns) if conns else iter(())
        n = 0
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except Exception as err:  # rosbags raises several types on damaged data
                log.warning(
                    "%s: reading stopped after %d messages: %s (the bag is damaged or "
                    "cut off; the rest is not read)",
                    self.path,
                    n,
                    err,
                )
                return
            n += 1
            yield item

    def _decoded(self, kind_of: dict[str, str]):
        """(stamp s, bag s, kind, topic, payload) for each message of the chosen topics."""
        lidar = self.topic("lidar") if "lidar" in kind_of.values() else None
        max_sweep = self._sweep_bound(lidar) if lidar else 1.0
        packets = {t for t in kind_of if self.topics[t][0] in ouster.PACKET_TYPES}
        decoder = self.ouster_decoder() if packets else None
        frames = decoder.assembler() if packets else None  # this pass's own frame assembly
        empty, last_ns = 0, 0
        for conn, ts, raw in self.raw(set(kind_of)):
            kind, bag_s = kind_of[conn.topic], rm.ns_to_seconds(ts)
            if conn.topic in packets:
                last_ns = ts
                yield from self._packet(decoder, frames, conn, ts, raw, kind)
                continue
            try:
                msg = self._bag.deserialize(raw, conn.msgtype)
            except Exception as err:  # a corrupt message: skip it, keep the stream
                log.warning(
                    "%s: %s: message at %.9f cannot be decoded (%s); skipped",
                    self.path,
                    conn.topic,
                    bag_s,
                    err,
                )
                continue
            if kind == "lidar":
                scan = scan_from_cloud(msg, conn.topic, max_sweep=max_sweep)
                if len(scan) == 0:
                    empty += 1
                    continue
                scan.stamp = scan.stamp or bag_s
                yield scan.stamp, bag_s, kind, conn.topic, scan
            elif kind == "imu":
                ns, w, a = rm.imu_sample(msg)
                yield (
                    rm.ns_to_seconds(ns) or bag_s,
                    bag_s,
                    kind,
                    conn.topic,
                    (w, a, msg.header.frame_id or "imu"),
                )
            else:
                frame = self._frame(msg, conn.msgtype, conn.topic, bag_s)
                if frame is not None:
                    yield frame.stamp, bag_s, kind, conn.topic, frame
        if empty:
            log.warning("%s: skipped %d empty PointCloud2 messages on %s", self.path, empty, lidar)
        if frames is not None and (scan := decoder.flush(frames, last_ns)) is not None:
            yield scan.stamp, rm.ns_to_seconds(last_ns), "lidar", lidar, scan
        if decoder is not None and decoder.bad_packets:
            log.warning(
                "%s: skipped %d Ouster packets whose size is not that of the metadata's "
                "profile (%s)",
                self.path,
                decoder.bad_packets,
                decoder.info.format.udp_profile_lidar,
            )
            decoder.bad_packets = 0

    def _packet(self, decoder, frames, conn, ts: int, raw, kind: str):
        """The Scan (when a packet completes one) or IMU sample of one Ouster packet."""
        try:
            buf = self._bag.deserialize(raw, conn.msgtype).buf
        except Exception as err:  # a corrupt message: skip it, keep the stream
            log.warning(
                "%s: %s: packet at %d cannot be decoded (%s)", self.path, conn.topic, ts, err
            )
            return
        if kind == "lidar":
            scan = decoder.lidar(buf, ts, frames)
            if scan is not None:
                yield scan.stamp, rm.ns_to_seconds(ts), kind, conn.topic, scan
        elif (sample := decoder.imu(buf, ts)) is not None:
            stamp, w, a = sample
            yield stamp, rm.ns_to_seconds(ts), kind, conn.topic, (w, a, "os_imu")

    def ouster_decoder(self) -> ouster.OusterDecoder:
        """The Ouster packet decoder, built once from ``metadata`` (a file) or the bag's
        metadata topic; an InputError when there is neither or ouster-sdk is missing."""
        if self._ouster is not None:
            return self._ouster
        lidar = self._topic_or_none("lidar") or next(iter(self.topics_of("lidar")), "")
        if self._metadata is not None:
            text, source = ouster.read_metadata_file(self._metadata), self._metadata
            field = "--metadata"
        else:
            topic = ouster.metadata_topic(self.topics, lidar)
            msg = first_message(self._bag, self.raw, topic) if topic else None
            if msg is None:
                raise InputError(
                    "Ouster packets need the sensor's metadata JSON, and this bag has no "
                    f"metadata topic (std_msgs/String); pass it with --metadata FILE "
                    f"(topics: {self._listing()})",
                    path=self.path,
                    field="metadata",
                )
            text, source, field = msg.data, self.path, topic
        ouster.require_sdk(self.path)
        self._ouster = ouster.OusterDecoder(text, source, field=field)
        if lidar and self.topics[lidar][0] in ouster.PACKET_TYPES:
            for conn, ts, raw in self.raw({lidar}):
                self._ouster.prime_clock(self._bag.deserialize(raw, conn.msgtype).buf, ts)
                break
        return self._ouster

    def _sweep_bound(self, topic: str) -> float:
        """1.5 x the topic's message period (count over bag duration), clamped to [0.01, 1.5]."""
        n = self.topics[topic][1]
        period = self._bag.duration * 1e-9 / (n - 1) if n > 1 else 1.0
        return min(max(1.5 * period, 0.01), 1.5)

    def _frame(self, msg, msgtype: str, topic: str, bag_s: float) -> CameraFrame | None:
        if msgtype.endswith("CompressedImage"):
            if (size := self._oversized(msg)) is not None:
                log.warning(
                    "%s: %s: %dx%d image at %.9f skipped: above the %g-megapixel limit",
                    self.path,
                    topic,
                    *size,
                    bag_s,
                    MAX_IMAGE_PIXELS / 1e6,
                )
                return None
            img = rm.image_from_compressed(msg, topic)
            if img is None:
                log.warning(
                    "%s: %s: undecodable %s image at %.9f skipped",
                    self.path,
                    topic,
                    msg.format,
                    bag_s,
                )
                return None
        else:
            img = rm.image_from_msg(msg, topic)
        stamp = rm.ns_to_seconds(rm.stamp_ns(msg.header)) or bag_s
        return CameraFrame(
            stamp=stamp,
            image=img,
            camera=self.camera_model(),
            frame_id=msg.header.frame_id or "camera",
        )

    @staticmethod
    def _oversized(msg) -> tuple[int, int] | None:
        """(width, height) of a compressed image above :data:`MAX_IMAGE_PIXELS`, read from
        its header before decoding (a few kilobytes of PNG can decode to gigabytes)."""
        size = image_size(io.BytesIO(bytes(msg.data)))
        return size if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS else None

    def _ordered(self, items):
        """Re-sort by stamp within the window; drop stamps not after the topic's last one."""
        heap, seq, last, dropped = [], 0, {}, Counter()
        for stamp, bag_s, kind, topic, payload in items:
            heapq.heappush(heap, (stamp, seq, kind, topic, payload))
            seq += 1
            while heap and (heap[0][0] < bag_s - self.reorder_window or len(heap) > 10000):
                yield from self._keep(heapq.heappop(heap), last, dropped)
        while heap:
            yield from self._keep(heapq.heappop(heap), last, dropped)
        for topic, n in dropped.items():
            log.warning(
                "%s: dropped %d messages on %s whose stamps were duplicated or out of "
                "order by more than %.2f s",
                self.path,
                n,
                topic,
                self.reorder_window,
            )

    @staticmethod
    def _keep(item, last, dropped):
        stamp, _, kind, topic, payload = item
        if topic in last and stamp <= last[topic]:
            if not dropped[topic]:
                log.warning(
                    "%s: stamp %.9f is not after the previous one (%.9f)", topic, stamp, last[topic]
                )
            dropped[topic] += 1
            return
        last[topic] = stamp
        yield stamp, kind, topic, payload

    def _batched(self, ordered):
        """Group consecutive IMU samples into ImuBatch objects; number scans and frames."""
        samples, frame_id, index = [], "imu", Counter()
        for stamp, kind, _, payload in ordered:
            if kind == "imu":
                w, a, frame_id = payload
                samples.append((stamp, w, a))
                if len(samples) < self.max_imu_batch:
                    continue
            if samples:
                yield rm.imu_batch(samples, frame_id)
                samples = []
            if kind != "imu":
                payload.index = index[kind]
                index[kind] += 1
                yield payload
        if samples:
            yield rm.imu_batch(samples, frame_id)

    # -- calibration ----------------------------------------------------------------------
    def transform_tree(self) -> TransformTree:
        """All tf_static transforms (read once)."""
        if self._tree is None:
            self._tree = TransformTree.from_bag(self._bag, self.raw, self.topics_of("tf"))
        return self._tree

    def static_transform(self, parent: str, child: str):
        """4x4 ``T_parent_child`` from tf_static (chained through the tree), or None; for
        Ouster packets without tf, ``T_imu_lidar`` comes from the sensor metadata."""
        T = self.transform_tree().lookup(parent, child)
        if T is None and (parent, child) == ("imu", "lidar") and self._packet_lidar():
            T = self.ouster_decoder().T_imu_lidar()
        return T

    def _packet_lidar(self) -> bool:
        lidar = self._topic_or_none("lidar")
        return lidar is not None and self.topics[lidar][0] in ouster.PACKET_TYPES

    def transforms(self):
        """(stamp s, parent, child, T_parent_child) of each /tf and /tf_static entry, bag order."""
        tf_topics = set(self.topics_of("tf"))
        for conn, _, raw in self.raw(tf_topics):
            for tf in self._bag.deserialize(raw, conn.msgtype).transforms:
                yield (
                    rm.ns_to_seconds(rm.stamp_ns(tf.header)),
                    tf.header.frame_id,
                    tf.child_frame_id,
                    rm.transform_matrix(tf.transform),
                )

    def camera_info_topic(self) -> str | None:
        """The CameraInfo beside the camera topic (same namespace), else the only one."""
        if self._requested["camera_info"]:
            return self._requested["camera_info"]
        infos = self.topics_of("camera_info")
        cam = self._topic_or_none("camera")
        if cam:
            base = cam.removesuffix("/compressed").rsplit("/", 1)[0]
            if f"{base}/camera_info" in infos:
                return f"{base}/camera_info"
        return infos[0] if len(infos) == 1 else None

    def camera_model(self) -> CameraModel | None:
        """CameraModel of the matching CameraInfo, with T_cam_lidar from tf_static if found."""
        if self._camera is False:
            self._camera = None
            topic = self.camera_info_topic()
            msg = first_message(self._bag, self.raw, topic) if topic else None
            if msg is not None:
                cam = rm.camera_model_from_info(msg, topic)
                lidar = None if self._packet_lidar() else self._topic_or_none("lidar")
                cloud = first_message(self._bag, self.raw, lidar) if lidar else None
                if cloud is not None and cloud.header.frame_id:
                    cam.T_cam_lidar = self.static_transform(cam.frame_id, cloud.header.frame_id)
                self._camera = cam
        return self._camera

    # -- metadata -------------------------------------------------------------------------
    def info(self) -> InputInfo:
        return bag_info(self)

    def close(self) -> None:
        self._bag.close()
