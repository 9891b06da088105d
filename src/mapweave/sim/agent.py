"""One agent's recording: sensors along its trajectory, written as a ROS 2 bag + ground truth.

Frames of one agent (all right-handed; ``T_a_b`` maps points from b into a):

- ``world``: the scenario's frame (z up, gravity -9.81 along z); unknown to the agents;
- ``origin``: the agent's own start frame, ``T_world_origin = T_world_lidar(first sweep stamp)``
  (the drone rests level on the ground then), so an odometry that starts at identity for the
  LiDAR estimates ``T_origin_lidar``;
- ``base_link`` = ``imu``: the body (x forward, y left, z up); the IMU measures in it;
- ``lidar``: ``T_base_lidar`` (5 cm forward, 8 cm up, no rotation);
- ``camera``: the optical frame (z forward, x right, y down), ``T_cam_lidar`` from
  :func:`mapweave.sim.camera.default_T_cam_lidar`.

Per-agent files beside the bag (all written atomically, each with a format version):
``gt_lidar.tum`` (T_world_lidar at the sweep stamps), ``gt_lidar_origin.tum`` (the same in the
origin frame), ``gt_state.npz`` (at the IMU rate: stamps, T_world_base, world velocity, body
angular rate, true gyro/accel biases), ``origin.json``, ``labels.npz`` (per-point class and
instance ids of every scan, in the bag's point order) and ``label_images.npz`` (one class image
per camera frame). The bag's PointCloud2 carries x, y, z, intensity, t and ring, as a real
LiDAR's would: no ``label`` field (issue 16; ``--point-seg labels`` reads ``labels.npz``
through :meth:`mapweave.io.base.Reader.point_labels`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.geometry import inv, make_pose
from mapweave.io.atomic import atomic_open, atomic_write_text
from mapweave.sim.camera import AutoExposure, pixel_rays, render
from mapweave.sim.imu import ImuModel, simulate_imu
from mapweave.sim.lidar import LidarModel, simulate_sweep
from mapweave.sim.trajectory import SplineTrajectory
from mapweave.sim.world import World
from mapweave.types import CameraFrame, CameraModel, ImuBatch, Scan, Trajectory

FORMAT_VERSION = 1
TOPICS = dict(
    lidar="/lidar/points",
    imu="/imu/data",
    image="/camera/image_raw",
    camera_info="/camera/camera_info",
)
T_BASE_LIDAR = make_pose(t=(0.05, 0.0, 0.08))


@dataclass
class Sensors:
    lidar: LidarModel
    imu: ImuModel
    camera: CameraModel  # carries T_cam_lidar
    camera_rate: float = 10.0
    camera_offset: float = 0.023  # camera stamps = sweep stamps + offset (s)
    T_base_lidar: np.ndarray = field(default_factory=T_BASE_LIDAR.copy)


def sweep_count(duration: float, rate: float) -> int:
    """Sweeps that fit entirely in [0, duration]."""
    return int(np.floor(duration * rate + 1e-9))


class AgentRecorder:
    """Simulates one agent and streams its messages to a bag writer, keeping ground truth."""

    def __init__(
        self,
        world: World,
        traj: SplineTrajectory,
        sensors: Sensors,
        *,
        seed: int,
        index: int,
        t0: float,
    ):
        self.world, self.traj, self.s = world, traj, sensors
        self.seed, self.index, self.t0 = seed, index, t0
        self.n = sweep_count(traj.duration, sensors.lidar.rate)

    def rng(self, stream: int, k: int = 0) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.index, stream, k])

    def lidar_poses(self, t) -> np.ndarray:
        return np.einsum("nij,jk->nik", self.traj.poses(t), self.s.T_base_lidar)

    def tf_static(self) -> list[tuple[str, str, np.ndarray]]:
        T_lidar_cam = inv(self.s.camera.T_cam_lidar)
        return [
            ("base_link", "imu", np.eye(4)),
            ("base_link", "lidar", self.s.T_base_lidar),
            ("lidar", "camera", T_lidar_cam),
        ]

    def record(self, bag, progress: Callable[[int, int], None] | None = None) -> dict:
        """Write every message to ``bag``; returns the ground truth collected on the way."""
        s, per = self.s, 1.0 / self.s.lidar.rate
        imu = simulate_imu(self.traj, s.imu, self.traj.duration, self.rng(0))
        imu_t = imu["stamps"]
        rays = pixel_rays(s.camera)
        T_cam_world_fix = inv(s.camera.T_cam_lidar)
        exposure = AutoExposure()
        bag.add_tf_static(self.tf_static(), stamp=self.t0)
        gt = dict(
            scan_stamps=[], counts=[], labels=[], instances=[], image_stamps=[], label_images=[]
        )
        for k in range(self.n):
            tk = k * per
            sw = simulate_sweep(self.world, s.lidar, self.lidar_poses, tk, k, self.rng(1, k))
            scan = Scan(
                stamp=self.t0 + tk,
                points=sw["points"],
                intensity=sw["intensity"],
                time_offsets=sw["time_offsets"],
                ring=sw["ring"],
                frame_id="lidar",  # ground-truth labels go to labels.npz, not into the bag
                index=k,
            )
            bag.add_scan(TOPICS["lidar"], scan, frame_id="lidar")
            tc = tk + s.camera_offset
            last = k == self.n - 1
            in_win = (imu_t >= tk - 1e-9) & ((imu_t < tk + per - 1e-9) | last)
            before = in_win & (imu_t < tc)
            self._write_imu(bag, imu, before)
            if k % max(1, round(s.lidar.rate / s.camera_rate)) == 0:
                frame = self.render_frame(tc, rays, T_cam_world_fix, exposure, self.rng(2, k))
                bag.add_image(TOPICS["image"], frame, encoding="rgb8")
                bag.add_camera_info(TOPICS["camera_info"], frame.stamp, s.camera)
                gt["image_stamps"].append(frame.stamp)
                gt["label_images"].append(frame.labels)
            self._write_imu(bag, imu, in_win & ~before)
            gt["scan_stamps"].append(scan.stamp)
            gt["counts"].append(len(scan))
            gt["labels"].append(sw["labels"])
            gt["instances"].append(sw["instances"])
            if progress:
                progress(k + 1, self.n)
        gt["imu"] = imu
        return gt

    def render_camera(
        self, tc: float, rays, T_lidar_cam, exposure, rng, primitives: bool = False
    ) -> tuple[np.ndarray, dict]:
        """The exposed 8-bit image at flight time ``tc`` and :func:`render`'s raw output (labels,
        range, and with ``primitives`` the primitive id per pixel)."""
        T_world_cam = self.lidar_poses(np.array([tc]))[0] @ T_lidar_cam
        r = render(self.world, self.s.camera, T_world_cam, rays, primitives=primitives)
        return exposure.expose(r["radiance"], rng), r

    def render_frame(self, tc: float, rays, T_lidar_cam, exposure, rng) -> CameraFrame:
        img, r = self.render_camera(tc, rays, T_lidar_cam, exposure, rng)
        return CameraFrame(
            stamp=self.t0 + tc,
            image=img,
            camera=self.s.camera,
            labels=r["labels"],
            frame_id="camera",
        )

    def _write_imu(self, bag, imu: dict, mask: np.ndarray) -> None:
        if mask.any():
            bag.add_imu(
                TOPICS["imu"],
                ImuBatch(
                    self.t0 + imu["stamps"][mask], imu["gyro"][mask], imu["accel"][mask], "imu"
                ),
            )

    # -- ground truth files ------------------------------------------------------------------
    def write_ground_truth(self, folder: Path, gt: dict) -> dict:
        """Write the per-agent ground-truth files; returns their names (for the manifest)."""
        from mapweave.io.trajectory import write_tum

        folder = Path(folder)
        stamps = np.asarray(gt["scan_stamps"])
        T_wl = self.lidar_poses(stamps - self.t0)
        T_world_origin = T_wl[0]
        write_tum(folder / "gt_lidar.tum", Trajectory(stamps, T_wl, "world", "lidar"))
        write_tum(
            folder / "gt_lidar_origin.tum",
            Trajectory(stamps, inv(T_world_origin) @ T_wl, "origin", "lidar"),
        )
        ti = gt["imu"]["stamps"]
        _save_npz(
            folder / "gt_state.npz",
            stamps=self.t0 + ti,
            T_world_base=self.traj.poses(ti),
            velocity=self.traj.velocity(ti),
            angular_velocity=self.traj.angular_velocity(ti),
            gyro_bias=gt["imu"]["gyro_bias"],
            accel_bias=gt["imu"]["accel_bias"],
        )
        origin = dict(
            format_version=FORMAT_VERSION,
            frame="world",
            child_frame="origin",
            T_world_origin=T_world_origin.tolist(),
            definition="T_world_lidar at the first sweep stamp",
            stamp=float(stamps[0]),
        )
        atomic_write_text(folder / "origin.json", json.dumps(origin, indent=2))
        _save_npz(
            folder / "labels.npz",
            stamps=stamps,
            counts=np.asarray(gt["counts"], np.int64),
            labels=_cat(gt["labels"], np.uint16),
            instances=_cat(gt["instances"], np.int32),
            labelset=np.array(self.world.labelset),
        )
        _save_npz(
            folder / "label_images.npz",
            stamps=np.asarray(gt["image_stamps"]),
            labels=np.asarray(gt["label_images"], np.uint8).reshape(
                -1, self.s.camera.height, self.s.camera.width
            ),
            labelset=np.array(self.world.labelset),
        )
        return dict(
            gt_lidar="gt_lidar.tum",
            gt_lidar_origin="gt_lidar_origin.tum",
            gt_state="gt_state.npz",
            origin="origin.json",
            labels="labels.npz",
            label_images="label_images.npz",
            T_world_origin=T_world_origin.tolist(),
            scans=int(len(stamps)),
            images=int(len(gt["image_stamps"])),
            start=float(stamps[0]),
            end=float(self.t0 + self.traj.duration),
        )


def _cat(parts: list[np.ndarray], dtype) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def _save_npz(path: Path, **arrays) -> None:
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, format_version=np.array(FORMAT_VERSION), **arrays)
