"""``mapweave calibrate``'s run: an input's camera frames paired with LiDAR points at the image
time, then :class:`mapweave.perception.calibration.EdgeCalibrator`.

Two kinds of input:

- a recording with a camera stream (a bag: :meth:`Reader.has_camera`): scans go through sync
  and the LiDAR(-inertial) odometry, as in ``mapweave map``; each synced image gets its scan
  deskewed by the odometry and moved to the image's stamp along the estimated trajectory
  (interpolated), and the LiDAR's twist there, so the camera's time offset can be estimated
  too;
- independent snapshots (KITTI object frames: a scan and its image each, no stream): the scan
  is used as it is, and no time offset is estimated.

Frames whose input calibration differs (KITTI frames of different drives) cannot share one
extrinsic: the run refuses them together (choose frames with ``frames``). The ground truth of
a simulator input is never read here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.config import MapweaveConfig
from mapweave.errors import CalibrationError, InputError
from mapweave.geometry import interpolate_poses, inv, se3_log, transform_points
from mapweave.perception.calibration import CalibFrame, CalibrationResult, EdgeCalibrator
from mapweave.types import CameraFrame, CameraModel, Scan

log = logging.getLogger(__name__)


@dataclass
class CalibrationRun:
    """The result, the camera, and one frame (image, points) for the before/after picture."""

    result: CalibrationResult
    camera: CameraModel
    overlay_image: np.ndarray
    overlay_points: np.ndarray
    frame_indices: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def calibrate_input(
    input_path: str | Path,
    *,
    T_init: np.ndarray | None = None,
    time_offset: float = 0.0,
    estimate_time: bool = False,
    estimate_translation: bool = False,
    frames: list[int] | None = None,
    max_frames: int | None = None,
    every: int = 1,
    cfg: MapweaveConfig | None = None,
    calibrator_options: dict | None = None,
) -> CalibrationRun:
    """Refine the camera-LiDAR extrinsic of ``input_path`` from ``T_init`` (default: the
    input's own). ``frames``: indices of the camera frames to use (default all, every
    ``every``-th, up to ``max_frames`` scans read). The translation is held at the initial
    guess unless ``estimate_translation`` (docs/calibration.md: why)."""
    from mapweave.io import open_input

    cfg = cfg or MapweaveConfig()
    with open_input(input_path) as reader:
        reader.require_lidar()
        if reader.has_camera():
            cam = reader.camera_model()
            if T_init is None and (cam is None or cam.T_cam_lidar is None):  # before odometry
                raise CalibrationError(
                    "the input has no camera-LiDAR extrinsic (tf_static): give a first guess "
                    "with --init",
                    path=input_path,
                    field="T_cam_lidar",
                )
            pairs, camera = _stream_frames(reader, cfg, max_frames, every, time_offset)
        else:
            pairs, camera = _snapshot_frames(reader, max_frames)
    if not pairs:
        raise InputError(
            "no camera images (expected an image stream with CameraInfo, or image_2/ frames)",
            path=input_path,
            field="camera",
        )
    if frames is not None:
        chosen = [p for p in pairs if p[0] in set(frames)]
        missing = sorted(set(frames) - {p[0] for p in pairs})
        if missing:
            raise InputError(
                f"no camera frame {missing} (the input has {len(pairs)}: 0..{len(pairs) - 1})",
                path=input_path,
                field="--frames",
            )
        pairs = chosen
    camera = _common_camera([p[2] for p in pairs], camera, [p[0] for p in pairs], input_path)
    T0 = camera.T_cam_lidar if T_init is None else np.asarray(T_init, float)
    if T0 is None:
        raise CalibrationError(
            "the input has no camera-LiDAR extrinsic: give a first guess with --init",
            path=input_path,
            field="T_cam_lidar",
        )
    cal = EdgeCalibrator(camera.K, **(calibrator_options or {}))
    cal.add_frames([p[1] for p in pairs], T0)
    result = cal.refine(
        T0, time_offset, estimate_time=estimate_time, estimate_translation=estimate_translation
    )
    middle = pairs[len(pairs) // 2][1]
    return CalibrationRun(result, camera, middle.image, middle.points, [p[0] for p in pairs])


def _snapshot_frames(reader, max_frames):
    """(index, CalibFrame, camera) of each scan followed by its own image (same stamp)."""
    out, scan, camera = [], None, None
    for msg in reader.messages(("lidar", "camera")):
        if isinstance(msg, Scan):
            if max_frames and scan is not None and msg.index >= max_frames:
                break
            scan = msg
        elif isinstance(msg, CameraFrame) and scan is not None and msg.camera is not None:
            if abs(msg.stamp - scan.stamp) < 1e-6:
                f = CalibFrame(msg.image, scan.points, scan.intensity, scan.ring, None, msg.stamp)
                out.append((len(out), f, msg.camera))
                camera = camera or msg.camera
    return out, camera


def _stream_frames(reader, cfg, max_frames, every, time_offset):
    """(index, CalibFrame, camera) of each synced image with its deskewed scan moved to the
    image's stamp (+ ``time_offset``) along the odometry's trajectory."""
    from mapweave.odometry import LidarInertialOdometry
    from mapweave.sync import Synchronizer

    camera = reader.camera_model()
    sync = Synchronizer.from_config(cfg)
    sync.expect_imu = cfg.odometry.use_imu and sync.expect_imu
    odom = LidarInertialOdometry.from_config(cfg, T_imu_lidar=_T_imu_lidar(reader))
    kept = []
    for k, synced in enumerate(sync.run(reader.messages(("lidar", "imu", "camera")))):
        if max_frames and k >= max_frames:
            break
        frame = odom.process(synced)
        if synced.image is None or frame.diagnostics.lost or k % max(1, every):
            continue
        kept.append((frame.scan, frame.T_world_lidar, synced.image))
    stamps, poses = np.asarray(odom.stamps), np.asarray(odom.poses)
    if len(stamps) < 2:
        return [], camera
    out = []
    for scan, T_world_scan, image in kept:
        t = image.stamp + time_offset
        T_world_cam_time = interpolate_poses(stamps, poses, t)
        pts = transform_points(inv(T_world_cam_time) @ T_world_scan, scan.points)
        h = 0.05
        a, b = interpolate_poses(stamps, poses, np.array([t - h, t + h]))
        twist = se3_log(inv(a) @ b) / (2 * h)
        f = CalibFrame(image.image, pts, scan.intensity, scan.ring, twist, image.stamp)
        out.append((len(out), f, image.camera or camera))
    return out, camera


def _T_imu_lidar(reader):
    try:
        return reader.static_transform("imu", "lidar")
    except InputError:  # absent frames: the config's extrinsic applies
        return None


def _common_camera(cams, fallback, indices, path) -> CameraModel:
    """The one camera model of the chosen frames; refuses frames calibrated differently."""
    cams = [c for c in cams if c is not None] or [fallback]
    if cams[0] is None:
        raise InputError("no camera intrinsics (CameraInfo)", path=path, field="camera_info")
    first = cams[0]
    for i, c in zip(indices, cams, strict=False):
        same_K = np.allclose(c.K, first.K, rtol=1e-6)
        same_T = (c.T_cam_lidar is None) == (first.T_cam_lidar is None) and (
            c.T_cam_lidar is None or np.allclose(c.T_cam_lidar, first.T_cam_lidar, atol=1e-9)
        )
        if not (same_K and same_T):
            raise CalibrationError(
                f"camera frames {indices[0]} and {i} carry different calibrations (frames of "
                "different drives?): calibrate them apart (--frames)",
                path=path,
                field="--frames",
            )
    return first
