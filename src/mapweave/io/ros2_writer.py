"""Write ROS 2 bags (mcap or sqlite3 storage) from mapweave types, atomically.

Used by the simulator. The bag is built in a temp folder beside ``path`` (through
:func:`mapweave.io.atomic.atomic_dir`) and renamed into place when the ``with`` block ends
without an error; on error nothing is left behind. Every message is stored with its header
stamp as the bag receive time. The bag's ``custom_data`` carries
``mapweave_format_version`` (the layout of the messages written here).

Example::

    with Ros2BagWriter("out/agent0") as bag:
        bag.add_tf_static([("base_link", "lidar", T_base_lidar)], stamp=0.0)
        bag.add_scan("/lidar/points", scan, frame_id="lidar")
        bag.add_imu("/imu", imu_batch)
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from mapweave.errors import InputError
from mapweave.io import ros_msgs as rm
from mapweave.io.atomic import atomic_dir
from mapweave.io.outputs import BAG
from mapweave.io.ros_cloud import cloud_msg
from mapweave.types import CameraFrame, CameraModel, ImuBatch, Scan

log = logging.getLogger(__name__)

FORMAT_VERSION = "1"
STORAGES = ("mcap", "sqlite3")
ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16")


class Ros2BagWriter:
    """Context manager writing one ROS 2 bag folder (``metadata.yaml`` + one storage file)."""

    def __init__(self, path: str | Path, storage: str = "mcap", *, overwrite: bool = False):
        if storage not in STORAGES:
            raise InputError(
                f"unknown storage {storage!r}; expected one of {STORAGES}",
                path=path,
                field="storage",
            )
        self.path = Path(path)
        self.storage = storage
        self.overwrite = overwrite
        self._dir_cm = None
        self._writer = None
        self._connections: dict[str, tuple[object, str]] = {}

    # -- lifecycle ------------------------------------------------------------------------
    def __enter__(self) -> Ros2BagWriter:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self._dir_cm = atomic_dir(self.path, kind=BAG, overwrite=self.overwrite)
        tmp = self._dir_cm.__enter__()
        os.chmod(tmp, 0o755)  # mkdtemp makes 0700; a bag folder is normally world-readable
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        # rosbags names the storage file after its folder, so build the bag in tmp/<name>
        self._inner = tmp / self.path.name
        self._writer = Writer(self._inner, version=9, storage_plugin=plugin)
        self._writer.set_custom_data("mapweave_format_version", FORMAT_VERSION)
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        writer, self._writer = self._writer, None
        try:
            if exc_type is None:
                writer.close()
                tmp = self._inner.parent
                for f in self._inner.iterdir():
                    os.replace(f, tmp / f.name)
                self._inner.rmdir()
            else:
                writer.abort()
                shutil.rmtree(self._inner, ignore_errors=True)
        except BaseException as err:
            self._dir_cm.__exit__(type(err), err, err.__traceback__)
            raise
        self._dir_cm.__exit__(exc_type, exc, tb)
        if exc_type is None:
            log.info("wrote %s (%s)", self.path, self.storage)
        return False

    # -- messages -------------------------------------------------------------------------
    def add_scan(self, topic: str, scan: Scan, frame_id: str | None = None) -> None:
        """sensor_msgs/PointCloud2: float32 x, y, z, intensity, t (s); uint16 label, ring.

        Optional fields are written only when the scan has them (see
        :func:`mapweave.io.ros_cloud.cloud_msg`); the header stamp is ``scan.stamp``.
        """
        ns = rm.seconds_to_ns(scan.stamp)
        self._write(
            topic, "sensor_msgs/msg/PointCloud2", ns, cloud_msg(ns, scan, frame_id or scan.frame_id)
        )

    def add_imu(self, topic: str, imu: ImuBatch) -> None:
        """One sensor_msgs/Imu per sample (orientation marked unknown)."""
        for t, w, a in zip(imu.stamps, imu.gyro, imu.accel, strict=True):
            ns = rm.seconds_to_ns(float(t))
            self._write(topic, "sensor_msgs/msg/Imu", ns, rm.imu_msg(ns, w, a, imu.frame_id))

    def add_image(self, topic: str, frame: CameraFrame, encoding: str = "rgb8") -> None:
        """sensor_msgs/Image; ``frame.image`` is RGB(A) uint8, or 2-D uint8/uint16 for mono."""
        img = _encode_raw(np.asarray(frame.image), encoding, topic)
        ns = rm.seconds_to_ns(frame.stamp)
        h, w = img.shape[:2]
        msg = rm.typestore().types["sensor_msgs/msg/Image"](
            header=rm.header_msg(ns, frame.frame_id),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=img.strides[0] if img.size else 0,
            data=np.ascontiguousarray(img).view(np.uint8).reshape(-1),
        )
        self._write(topic, "sensor_msgs/msg/Image", ns, msg)

    def add_compressed_image(self, topic: str, frame: CameraFrame, fmt: str = "png") -> None:
        """sensor_msgs/CompressedImage (png or jpeg) of an RGB or mono ``frame.image``."""
        if fmt not in ("png", "jpeg"):
            raise InputError(
                f"unknown compressed format {fmt!r}; expected png or jpeg", field=topic
            )
        img = np.asarray(frame.image)
        bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
        ok, buf = cv2.imencode("." + ("jpg" if fmt == "jpeg" else "png"), bgr)
        if not ok:
            raise InputError(
                f"cv2 could not encode a {img.shape} {img.dtype} image as {fmt}", field=topic
            )
        ns = rm.seconds_to_ns(frame.stamp)
        msg = rm.typestore().types["sensor_msgs/msg/CompressedImage"](
            header=rm.header_msg(ns, frame.frame_id), format=fmt, data=buf.reshape(-1)
        )
        self._write(topic, "sensor_msgs/msg/CompressedImage", ns, msg)

    def add_camera_info(self, topic: str, stamp: float, camera: CameraModel) -> None:
        """sensor_msgs/CameraInfo (K, D plumb_bob, P = [K | 0]); frame id ``camera.frame_id``."""
        ns = rm.seconds_to_ns(stamp)
        self._write(topic, "sensor_msgs/msg/CameraInfo", ns, rm.camera_info_msg(ns, camera))

    def add_tf_static(self, transforms: list[tuple[str, str, np.ndarray]], stamp: float) -> None:
        """One tf2_msgs/TFMessage on /tf_static; each entry is (parent, child, T_parent_child)."""
        self.add_tf(transforms, stamp, topic="/tf_static")

    def add_tf(
        self, transforms: list[tuple[str, str, np.ndarray]], stamp: float, topic: str = "/tf"
    ) -> None:
        """One tf2_msgs/TFMessage (default /tf); each entry is (parent, child, T_parent_child)."""
        ns = rm.seconds_to_ns(stamp)
        msgs = [rm.transform_msg(ns, p, c, T) for p, c, T in transforms]
        msg = rm.typestore().types["tf2_msgs/msg/TFMessage"](transforms=msgs)
        self._write(topic, "tf2_msgs/msg/TFMessage", ns, msg)

    def add_message(self, topic: str, msgtype: str, ns: int, msg) -> None:
        """Any message of a type the typestore holds (Ouster PacketMsg, std_msgs/String, ...),
        stored with receive time ``ns``."""
        self._write(topic, msgtype, ns, msg)

    # -- internals ------------------------------------------------------------------------
    def _write(self, topic: str, msgtype: str, ns: int, msg) -> None:
        if self._writer is None:
            raise RuntimeError("Ros2BagWriter is used outside its 'with' block")
        conn, known = self._connections.get(topic, (None, msgtype))
        if known != msgtype:
            raise InputError(f"topic already carries {known}, cannot add {msgtype}", field=topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=rm.typestore())
            self._connections[topic] = (conn, msgtype)
        self._writer.write(conn, ns, rm.typestore().serialize_cdr(msg, msgtype))


def _encode_raw(img: np.ndarray, encoding: str, topic: str) -> np.ndarray:
    """The pixel array stored for ``encoding`` (RGB input converted to BGR order if asked)."""
    if encoding not in ENCODINGS:
        raise InputError(
            f"unsupported encoding {encoding!r}; expected one of {ENCODINGS}", field=topic
        )
    mono = encoding.startswith("mono")
    want = np.uint16 if encoding == "mono16" else np.uint8
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}.get(encoding)
    shape_ok = img.ndim == 2 if mono else (img.ndim == 3 and img.shape[2] == channels)
    if not shape_ok or img.dtype != want:
        raise InputError(
            f"image {img.shape} {img.dtype} does not fit encoding {encoding}", field=topic
        )
    if encoding.startswith("bgr"):
        img = img[..., [2, 1, 0] + ([3] if channels == 4 else [])]
    return np.ascontiguousarray(img)
