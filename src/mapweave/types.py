"""Plain data passed between stages.

Conventions (see DESIGN.md): metres, seconds (float64, ROS epoch), radians; a pose is a 4x4
float64 ``T_a_b`` mapping points from frame b into frame a; points are float32 (N, 3) in the
sensor frame, per-point extras are parallel arrays; class probabilities are (N, C) float32 rows
summing to one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError


def _as_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"expected an (N, 3) array, got shape {pts.shape}", field=name)
    return pts


def _check_parallel(n: int, arr: np.ndarray | None, name: str) -> None:
    if arr is not None and len(arr) != n:
        raise InputError(f"has {len(arr)} entries, expected one per point ({n})", field=name)


@dataclass
class Scan:
    """One LiDAR sweep in the sensor frame.

    ``stamp`` is the sweep's reference time (its start); ``time_offsets`` are per-point offsets
    from ``stamp`` in seconds (zero when the sensor gives none). ``labels`` are ground-truth or
    annotated class ids when the source has them (never read by the mapping pipeline).
    """

    stamp: float
    points: np.ndarray
    intensity: np.ndarray | None = None
    time_offsets: np.ndarray | None = None
    ring: np.ndarray | None = None
    labels: np.ndarray | None = None
    instances: np.ndarray | None = None
    frame_id: str = "lidar"
    index: int = -1

    def __post_init__(self) -> None:
        self.points = _as_points(self.points)
        n = len(self.points)
        for name in ("intensity", "time_offsets", "ring", "labels", "instances"):
            _check_parallel(n, getattr(self, name), name)
        if self.intensity is not None:
            self.intensity = np.asarray(self.intensity, dtype=np.float32)
        if self.time_offsets is not None:
            self.time_offsets = np.asarray(self.time_offsets, dtype=np.float64)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def duration(self) -> float:
        if self.time_offsets is None or len(self.time_offsets) == 0:
            return 0.0
        return float(self.time_offsets.max() - min(0.0, self.time_offsets.min()))

    def select(self, mask: np.ndarray) -> Scan:
        """A new scan holding only the points where ``mask`` is true (or the given indices)."""

        def pick(a):
            return None if a is None else a[mask]

        return Scan(
            stamp=self.stamp,
            points=self.points[mask],
            intensity=pick(self.intensity),
            time_offsets=pick(self.time_offsets),
            ring=pick(self.ring),
            labels=pick(self.labels),
            instances=pick(self.instances),
            frame_id=self.frame_id,
            index=self.index,
        )


@dataclass
class ImuBatch:
    """IMU samples in the IMU frame: angular rate (rad/s) and specific force (m/s^2)."""

    stamps: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    frame_id: str = "imu"

    def __post_init__(self) -> None:
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        self.gyro = np.asarray(self.gyro, dtype=np.float64).reshape(-1, 3)
        self.accel = np.asarray(self.accel, dtype=np.float64).reshape(-1, 3)
        n = len(self.stamps)
        _check_parallel(n, self.gyro, "gyro")
        _check_parallel(n, self.accel, "accel")

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def stamp(self) -> float:
        return float(self.stamps[0]) if len(self.stamps) else float("nan")

    def between(self, t0: float, t1: float) -> ImuBatch:
        m = (self.stamps >= t0) & (self.stamps <= t1)
        return ImuBatch(self.stamps[m], self.gyro[m], self.accel[m], self.frame_id)

    @staticmethod
    def concat(batches: list[ImuBatch]) -> ImuBatch:
        if not batches:
            return ImuBatch(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
        return ImuBatch(
            np.concatenate([b.stamps for b in batches]),
            np.concatenate([b.gyro for b in batches]),
            np.concatenate([b.accel for b in batches]),
            batches[0].frame_id,
        )


@dataclass
class CameraModel:
    """Pinhole camera with optional radial-tangential (OpenCV plumb_bob) distortion.

    ``K`` is the 3x3 intrinsic matrix; ``dist`` holds (k1, k2, p1, p2, k3) or is empty.
    ``T_cam_lidar`` maps LiDAR points into the camera's optical frame (z forward, x right, y down).
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    T_cam_lidar: np.ndarray | None = None
    frame_id: str = "camera"

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if self.T_cam_lidar is not None:
            self.T_cam_lidar = np.asarray(self.T_cam_lidar, dtype=np.float64).reshape(4, 4)
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"image size must be positive, got {self.width}x{self.height}")


@dataclass
class CameraFrame:
    """One image: ``image`` HxWx3 uint8 RGB (or HxW mono); ``labels`` a ground-truth label image."""

    stamp: float
    image: np.ndarray
    camera: CameraModel | None = None
    labels: np.ndarray | None = None
    frame_id: str = "camera"
    index: int = -1


@dataclass
class Trajectory:
    """Time-stamped poses ``T_world_sensor`` (N, 4, 4) float64, sorted by time."""

    stamps: np.ndarray
    poses: np.ndarray
    frame_id: str = "world"
    child_frame_id: str = "lidar"

    def __post_init__(self) -> None:
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(self.stamps) != len(self.poses):
            raise InputError(
                f"{len(self.stamps)} stamps but {len(self.poses)} poses", field="trajectory"
            )

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def path_length(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def interpolate(self, t: float | np.ndarray) -> np.ndarray:
        """Poses at times ``t`` (linear in translation, slerp in rotation); clamps at the ends."""
        from mapweave.geometry import interpolate_poses

        return interpolate_poses(self.stamps, self.poses, t)

    def transformed(self, T_new_world: np.ndarray) -> Trajectory:
        return Trajectory(
            self.stamps.copy(), T_new_world @ self.poses, self.frame_id, self.child_frame_id
        )


@dataclass
class Landmark:
    """A semantic landmark: a detected object or a piece of text with a 3D position.

    ``position`` is in the frame named by ``frame_id`` (a keyframe's sensor frame or the map).
    ``descriptor`` is an L2-normalised float32 vector (class + text n-gram hashing).
    ``source`` says how the position was found: ``"lidar"`` (LiDAR points in the box),
    ``"facade"`` (the wall-plane fallback) or ``"triangulated"`` (camera rays of several
    keyframes, no LiDAR support; :mod:`mapweave.perception.triangulation`).
    """

    kind: str  # "text" | "object" | "fiducial"
    label: str  # class name, or the text read
    position: np.ndarray
    descriptor: np.ndarray
    confidence: float
    stamp: float
    keyframe: int = -1
    frame_id: str = "map"
    observations: int = 1
    text: str = ""
    box: tuple[float, float, float, float] | None = None
    source: str = "lidar"


@dataclass
class Keyframe:
    """A scan chosen as an anchor: its pose, cloud and what perception found in it."""

    index: int
    stamp: float
    T_world_lidar: np.ndarray
    scan: Scan | None = None
    image: CameraFrame | None = None
    landmarks: list[Landmark] = field(default_factory=list)
