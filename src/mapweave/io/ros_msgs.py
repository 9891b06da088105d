"""Conversions between ROS messages (as ``rosbags`` deserialises them) and mapweave types.

Shared by the bag reader (:mod:`mapweave.io.rosbag`) and writer (:mod:`mapweave.io.ros2_writer`):
stamp conversion, the PointField datatype table, and the builders/decoders of Imu, Image,
CompressedImage, CameraInfo and TF messages. PointCloud2 decoding lives in
:mod:`mapweave.io.ros_cloud`.

Messages from ROS 1 bags use the same attribute names as ROS 2 ones except CameraInfo's
``D, K, R, P`` (upper case in ROS 1); :func:`camera_model_from_info` accepts both.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from mapweave.errors import InputError
from mapweave.types import CameraModel, ImuBatch

#: sensor_msgs/PointField datatype constants → numpy base types (byte order set per cloud).
POINTFIELD_DTYPES: dict[int, str] = {
    1: "i1",  # INT8
    2: "u1",  # UINT8
    3: "i2",  # INT16
    4: "u2",  # UINT16
    5: "i4",  # INT32
    6: "u4",  # UINT32
    7: "f4",  # FLOAT32
    8: "f8",  # FLOAT64
}
POINTFIELD_CODES: dict[str, int] = {v: k for k, v in POINTFIELD_DTYPES.items()}


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Humble typestore used for writing (standard message definitions)."""
    from rosbags.typesys import Stores, get_typestore

    from mapweave.io.ouster import register_types

    store = get_typestore(Stores.ROS2_HUMBLE)
    register_types(store)  # Ouster PacketMsg (ROS 2 bags carry no usable definitions)
    return store


# -- stamps ---------------------------------------------------------------------------------
def seconds_to_ns(t: float) -> int:
    """Float seconds → integer nanoseconds, rounded to the nearest nanosecond.

    The integer part is split off first so that epoch stamps (~1.7e9 s, float64 resolution
    ~0.24 us) convert without the rounding error of ``t * 1e9``.
    """
    if not math.isfinite(t):
        raise InputError(f"stamp must be finite, got {t}", field="stamp")
    sec = math.floor(t)
    return int(sec) * 1_000_000_000 + int(round((t - sec) * 1e9))


def ns_to_seconds(ns: int) -> float:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return sec + nsec / 1e9  # division is correctly rounded; nsec * 1e-9 is not


def time_msg(ns: int):
    """builtin_interfaces/Time for ``ns`` nanoseconds."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return typestore().types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def stamp_ns(header) -> int:
    """Nanoseconds of a message header's stamp (ROS 1 and ROS 2 headers alike)."""
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def header_msg(ns: int, frame_id: str):
    return typestore().types["std_msgs/msg/Header"](stamp=time_msg(ns), frame_id=frame_id)


# -- IMU ------------------------------------------------------------------------------------
def imu_msg(ns: int, gyro: np.ndarray, accel: np.ndarray, frame_id: str):
    """sensor_msgs/Imu with unknown orientation (covariance[0] = -1, as REP 145 asks)."""
    t = typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    ocov = np.zeros(9)
    ocov[0] = -1.0
    return t["sensor_msgs/msg/Imu"](
        header=header_msg(ns, frame_id),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=ocov,
        angular_velocity=vec(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
        linear_acceleration_covariance=np.zeros(9),
    )


def imu_sample(msg) -> tuple[int, np.ndarray, np.ndarray]:
    """(stamp ns, gyro (3,), accel (3,)) of a sensor_msgs/Imu."""
    w, a = msg.angular_velocity, msg.linear_acceleration
    return stamp_ns(msg.header), np.array([w.x, w.y, w.z]), np.array([a.x, a.y, a.z])


def imu_batch(samples: list[tuple[float, np.ndarray, np.ndarray]], frame_id: str) -> ImuBatch:
    """ImuBatch of (stamp s, gyro, accel) samples."""
    return ImuBatch(
        stamps=np.array([s[0] for s in samples]),
        gyro=np.array([s[1] for s in samples]).reshape(-1, 3),
        accel=np.array([s[2] for s in samples]).reshape(-1, 3),
        frame_id=frame_id,
    )


# -- transforms -----------------------------------------------------------------------------
def transform_msg(ns: int, parent: str, child: str, T: np.ndarray):
    """geometry_msgs/TransformStamped for the 4x4 ``T_parent_child``."""
    from mapweave.geometry import matrix_to_quat

    t = typestore().types
    T = np.asarray(T, dtype=np.float64).reshape(4, 4)
    q = matrix_to_quat(T[:3, :3])  # (x, y, z, w)
    return t["geometry_msgs/msg/TransformStamped"](
        header=header_msg(ns, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](
                x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])
            ),
            rotation=t["geometry_msgs/msg/Quaternion"](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        ),
    )


def transform_matrix(tf) -> np.ndarray:
    """4x4 ``T_parent_child`` of a geometry_msgs/Transform."""
    from mapweave.geometry import quat_to_matrix

    tr, r = tf.translation, tf.rotation
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.array([r.x, r.y, r.z, r.w]))
    T[:3, 3] = (tr.x, tr.y, tr.z)
    return T


# -- camera info ----------------------------------------------------------------------------
def camera_info_msg(ns: int, camera: CameraModel):
    """sensor_msgs/CameraInfo: K, D (plumb_bob for 5 coefficients), R = I, P = [K | 0]."""
    dist = np.asarray(camera.dist, dtype=np.float64)
    model = {0: "", 5: "plumb_bob", 8: "rational_polynomial"}.get(len(dist))
    if model is None:
        raise InputError(
            f"{len(dist)} distortion coefficients; expected 0, 5 or 8", field="CameraModel.dist"
        )
    P = np.zeros((3, 4))
    P[:, :3] = camera.K
    t = typestore().types
    return t["sensor_msgs/msg/CameraInfo"](
        header=header_msg(ns, camera.frame_id),
        height=int(camera.height),
        width=int(camera.width),
        distortion_model=model,
        d=dist,
        k=np.asarray(camera.K, dtype=np.float64).reshape(9),
        r=np.eye(3).reshape(9),
        p=P.reshape(12),
        binning_x=0,
        binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def camera_model_from_info(msg, topic: str = "") -> CameraModel:
    """CameraModel of a sensor_msgs/CameraInfo (ROS 1 or ROS 2 field names)."""
    K = np.asarray(_first_attr(msg, "k", "K"), dtype=np.float64)
    D = np.asarray(_first_attr(msg, "d", "D"), dtype=np.float64)
    if K.size != 9 or not np.any(K):
        raise InputError("CameraInfo has no intrinsic matrix K", field=topic or "CameraInfo")
    model = msg.distortion_model
    if len(D) and model not in ("plumb_bob", "rational_polynomial"):
        raise InputError(
            f"unsupported distortion model {model!r} (expected plumb_bob or rational_polynomial)",
            field=topic or "CameraInfo",
        )
    return CameraModel(
        width=int(msg.width),
        height=int(msg.height),
        K=K.reshape(3, 3),
        dist=D,
        frame_id=msg.header.frame_id or "camera",
    )


def _first_attr(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise InputError(f"message has none of the fields {names}")


# -- images ---------------------------------------------------------------------------------
_RAW_LAYOUT = {  # encoding → (numpy type, channels, channel order to RGB or None)
    "rgb8": ("u1", 3, None),
    "bgr8": ("u1", 3, [2, 1, 0]),
    "rgba8": ("u1", 4, [0, 1, 2]),
    "bgra8": ("u1", 4, [2, 1, 0]),
    "mono8": ("u1", 1, None),
    "8UC1": ("u1", 1, None),
    "mono16": ("u2", 1, None),
    "16UC1": ("u2", 1, None),
    "8UC3": ("u1", 3, None),
}


def image_from_msg(msg, topic: str) -> np.ndarray:
    """HxWx3 uint8 RGB (alpha dropped) or HxW mono (uint8/uint16) from a sensor_msgs/Image."""
    layout = _RAW_LAYOUT.get(msg.encoding)
    if layout is None:
        raise InputError(
            f"unsupported image encoding {msg.encoding!r} (supported: {', '.join(_RAW_LAYOUT)})",
            field=topic,
        )
    typ, ch, order = layout
    dt = np.dtype(("<" if not msg.is_bigendian else ">") + typ)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    row = w * ch * dt.itemsize
    if step < row or data.size < step * h:
        raise InputError(
            f"image data of {data.size} bytes does not hold {h} rows of step "
            f"{step} ({w}x{ch} {msg.encoding})",
            field=topic,
        )
    rows = data[: step * h].reshape(h, step)[:, :row]
    img = np.ascontiguousarray(rows).view(dt).astype(dt.newbyteorder("="))
    img = img.reshape(h, w, ch) if ch > 1 else img.reshape(h, w)
    return np.ascontiguousarray(img[..., order]) if order is not None else img


def image_from_compressed(msg, topic: str) -> np.ndarray | None:
    """RGB (or mono) image of a sensor_msgs/CompressedImage via cv2.imdecode; None if corrupt."""
    import cv2

    buf = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        return None
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img
