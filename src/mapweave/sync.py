"""Temporal alignment of LiDAR, IMU and camera streams, and keyframe selection.

:class:`Synchronizer` consumes the time-ordered messages a reader yields (``Scan``, ``ImuBatch``,
``CameraFrame``) and yields one :class:`SyncedScan` per scan once everything it needs has
arrived:

- ``imu``: the IMU samples after the previous scan's end up to this scan's end, plus the first
  sample after the end (so an integrator can reach the end exactly). The first scan also gets
  every sample before it (for gravity alignment at start-up). Empty when the IMU is missing.
- ``image``: the camera frame whose stamp is nearest the scan's mid-time, if within
  ``camera_tolerance`` seconds; ``None`` otherwise. (The pose at the camera time is interpolated
  downstream, from the odometry trajectory, with :meth:`mapweave.types.Trajectory.interpolate`.)

Time gaps between scans and stretches without IMU samples are reported with a logged warning
and a flag on the SyncedScan, never silently. :class:`KeyframeSelector` picks keyframes by
travelled distance, rotation and elapsed time.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from mapweave.geometry import pose_distance
from mapweave.types import CameraFrame, ImuBatch, Scan

log = logging.getLogger(__name__)


@dataclass
class SyncedScan:
    """A scan with the IMU samples that cover it and the nearest camera frame."""

    scan: Scan
    imu: ImuBatch | None = None
    image: CameraFrame | None = None
    time_gap: float = 0.0  # seconds since the previous scan's end (0 for the first)
    imu_gap: bool = False  # the IMU stream has a hole inside this scan's interval
    notes: list[str] = field(default_factory=list)

    @property
    def start(self) -> float:
        return self.scan.stamp

    @property
    def end(self) -> float:
        return self.scan.stamp + self.scan.duration

    @property
    def mid(self) -> float:
        return 0.5 * (self.start + self.end)


def scan_end(scan: Scan) -> float:
    return scan.stamp + scan.duration


class Synchronizer:
    """Streaming alignment of scans with IMU samples and camera frames.

    ``camera_tolerance``: largest |camera stamp - scan mid-time| accepted (s).
    ``imu_wait``: how long past a scan's end to wait for IMU before giving up (s).
    ``max_imu_gap``: a hole between consecutive IMU samples longer than this is a gap (s).
    ``max_scan_gap``: a pause between scans longer than this, and than 2.5x the median of the
    recent gaps, is reported (s): a 2 Hz recording does not pause at every scan.
    ``expect_imu``: warn when a scan has no IMU (set false for LiDAR-only inputs).
    """

    def __init__(
        self,
        *,
        camera_tolerance: float = 0.05,
        imu_wait: float = 0.05,
        max_imu_gap: float = 0.05,
        max_scan_gap: float = 0.5,
        expect_imu: bool = True,
    ) -> None:
        self.camera_tolerance = camera_tolerance
        self.imu_wait = imu_wait
        self.max_imu_gap = max_imu_gap
        self.max_scan_gap = max_scan_gap
        self.expect_imu = expect_imu
        self._scans: deque[Scan] = deque()
        self._imu: list[ImuBatch] = []
        self._cams: deque[CameraFrame] = deque()
        self._latest = -np.inf
        self._last_end: float | None = None
        self._gaps: deque[float] = deque(maxlen=10)  # recent scan-to-scan gaps (s)
        self._seen_imu = False

    @classmethod
    def from_config(cls, cfg) -> Synchronizer:
        """From a ``SyncConfig`` section (or a whole ``MapweaveConfig``)."""
        s = getattr(cfg, "sync", cfg)
        return cls(
            camera_tolerance=s.camera_tolerance,
            imu_wait=s.imu_wait,
            max_imu_gap=s.max_imu_gap,
            max_scan_gap=s.max_scan_gap,
            expect_imu=s.expect_imu,
        )

    def run(self, messages: Iterable[object]) -> Iterator[SyncedScan]:
        """Every SyncedScan of a time-ordered message stream, flushing at its end."""
        for msg in messages:
            yield from self.push(msg)
        yield from self.flush()

    def push(self, msg: object) -> Iterator[SyncedScan]:
        """Add one message; yield the scans that became complete."""
        if isinstance(msg, Scan):
            self._scans.append(msg)
            self._latest = max(self._latest, msg.stamp)
        elif isinstance(msg, ImuBatch):
            if len(msg):
                self._imu.append(msg)
                self._seen_imu = True
                self._latest = max(self._latest, float(msg.stamps[-1]))
        elif isinstance(msg, CameraFrame):
            self._cams.append(msg)
            self._latest = max(self._latest, msg.stamp)
        else:
            log.debug("sync: ignoring message of type %s", type(msg).__name__)
            return
        while self._scans and self._ready(self._scans[0]):
            yield self._emit(self._scans.popleft())

    def flush(self) -> Iterator[SyncedScan]:
        """Emit the scans still waiting (end of stream)."""
        while self._scans:
            yield self._emit(self._scans.popleft())

    def _ready(self, scan: Scan) -> bool:
        end = scan_end(scan)
        wait = max(self.camera_tolerance + 0.5 * scan.duration, self.imu_wait)
        return self._latest >= end + wait

    def _emit(self, scan: Scan) -> SyncedScan:
        start, end = scan.stamp, scan_end(scan)
        gap = 0.0 if self._last_end is None else start - self._last_end
        out = SyncedScan(scan=scan, time_gap=max(gap, 0.0))
        typical = float(np.median(self._gaps)) if self._gaps else 0.0
        if self._last_end is not None and gap > max(self.max_scan_gap, 2.5 * typical):
            msg = f"time gap of {gap:.2f} s before the scan at t={start:.3f}"
            log.warning("sync: %s", msg)
            out.notes.append(msg)
        if self._last_end is not None:
            self._gaps.append(gap)
        out.imu = self._take_imu(end)
        out.imu_gap = self._check_imu(out, start, end)
        out.image = self._take_camera(0.5 * (start + end))
        self._last_end = end
        return out

    def _take_imu(self, end: float) -> ImuBatch:
        imu = ImuBatch.concat(self._imu)
        lo = -np.inf if self._last_end is None else self._last_end
        keep = (imu.stamps > lo) & (imu.stamps <= end)
        after = np.flatnonzero(imu.stamps > end)
        if len(after):
            keep[after[0]] = True
        sel = ImuBatch(imu.stamps[keep], imu.gyro[keep], imu.accel[keep], imu.frame_id)
        rest = imu.stamps > end
        self._imu = [ImuBatch(imu.stamps[rest], imu.gyro[rest], imu.accel[rest], imu.frame_id)]
        return sel

    def _check_imu(self, out: SyncedScan, start: float, end: float) -> bool:
        imu = out.imu
        if not self._seen_imu:
            if self.expect_imu and self._last_end is None:
                log.warning("sync: no IMU samples seen yet; odometry will run LiDAR-only")
            return self.expect_imu
        lo = start if self._last_end is None else self._last_end
        times = (
            np.concatenate([[lo], imu.stamps[imu.stamps >= lo], [end]])
            if len(imu)
            else np.array([lo, end])
        )
        holes = np.diff(np.sort(times))
        if len(imu) == 0 or holes.max(initial=0.0) > self.max_imu_gap:
            msg = (
                f"IMU gap of {holes.max(initial=0.0):.3f} s in [{lo:.3f}, {end:.3f}] "
                f"({len(imu)} samples)"
            )
            log.warning("sync: %s", msg)
            out.notes.append(msg)
            return True
        return False

    def _take_camera(self, mid: float) -> CameraFrame | None:
        while self._cams and self._cams[0].stamp < mid - self.camera_tolerance:
            self._cams.popleft()
        best = None
        for cam in self._cams:
            if abs(cam.stamp - mid) <= self.camera_tolerance and (
                best is None or abs(cam.stamp - mid) < abs(best.stamp - mid)
            ):
                best = cam
        return best


class KeyframeSelector:
    """Keyframe when the pose moved ``distance`` m, turned ``rotation`` rad or ``interval`` s
    passed since the last keyframe (any threshold <= 0 is disabled). The first pose is one."""

    def __init__(
        self, *, distance: float = 5.0, rotation: float = np.deg2rad(30.0), interval: float = 0.0
    ) -> None:
        self.distance = distance
        self.rotation = rotation
        self.interval = interval
        self._last_pose: np.ndarray | None = None
        self._last_stamp = -np.inf

    @classmethod
    def from_config(cls, cfg) -> KeyframeSelector:
        s = getattr(cfg, "sync", cfg)
        return cls(
            distance=s.keyframe_distance,
            rotation=np.deg2rad(s.keyframe_rotation_deg),
            interval=s.keyframe_interval,
        )

    def is_keyframe(self, stamp: float, T_world_lidar: np.ndarray) -> bool:
        """Decide for one pose; when true, it becomes the new reference."""
        if self._last_pose is None or self._exceeds(stamp, T_world_lidar):
            self._last_pose = np.array(T_world_lidar, dtype=np.float64)
            self._last_stamp = stamp
            return True
        return False

    def _exceeds(self, stamp: float, T: np.ndarray) -> bool:
        dt, dr = pose_distance(self._last_pose, T)
        return (
            (self.distance > 0 and dt >= self.distance)
            or (self.rotation > 0 and dr >= self.rotation)
            or (self.interval > 0 and stamp - self._last_stamp >= self.interval)
        )

    def select(self, stamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Indices of the keyframes of a whole trajectory."""
        return np.array(
            [
                i
                for i, (t, T) in enumerate(zip(stamps, poses, strict=True))
                if self.is_keyframe(float(t), T)
            ],
            dtype=int,
        )
