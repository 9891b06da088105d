"""Odometry accuracy and speed vs KISS-ICP on the same synthetic sequence.

Data: until the mission simulator writes bags, the analytic box hall of
:mod:`mapweave.odometry.synthetic` (16-ring spinning LiDAR at 10 Hz with per-point timestamps,
200 Hz IMU with noise and biases, an elliptic loop with yaw wiggles and roll/pitch sway).
ATE is SE(3)-aligned translation RMSE (mapweave.eval.trajectory.ate); time is the mean
per-frame wall time. KISS-ICP (the `peers` extra) runs on the same scans with its own deskew
(normalised point times), evaluated at mid-sweep, where its deskew puts its poses.
"""

from __future__ import annotations

import platform
import time

import numpy as np


def _kiss(scans, voxel: float):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.mapping.voxel_size = voxel
    cfg.data.deskew = True
    cfg.data.max_range = 100.0
    cfg.data.min_range = 1.0
    k = KissICP(cfg)
    poses, times = [], []
    for s in scans:
        t0 = time.perf_counter()
        ts = s.time_offsets / max(s.duration, 1e-6) if s.time_offsets is not None else \
            np.zeros(len(s))
        k.register_frame(s.points.astype(np.float64), ts)
        times.append(time.perf_counter() - t0)
        poses.append(k.last_pose.copy())
    return np.array(poses), float(np.mean(times[1:]))


def _ours(msgs, use_imu: bool):
    from mapweave.odometry import LidarInertialOdometry
    from mapweave.sync import Synchronizer

    odo = LidarInertialOdometry(use_imu=use_imu)
    res = odo.run(Synchronizer(expect_imu=use_imu).run(msgs))
    return res.trajectory, float(np.mean([d.time_s for d in res.diagnostics[1:]]))


def run(quick: bool) -> list[dict]:
    from mapweave.eval.trajectory import ate
    from mapweave.odometry import synthetic
    from mapweave.types import Scan, Trajectory

    n = 40 if quick else 150
    msgs, gt = synthetic.sequence(synthetic.room_world(), synthetic.loop_motion(), n,
                                  gyro_bias=(0.01, -0.005, 0.003),
                                  accel_bias=(0.05, -0.03, 0.02))
    scans = [m for m in msgs if isinstance(m, Scan)]
    kp, kt = _kiss(scans, voxel=1.0)
    # KISS-ICP deskews to the middle of the sweep (its poses are mid-sweep poses): compare it
    # with the ground truth there, ours with the ground truth at the sweep starts
    motion = synthetic.loop_motion()
    mid = gt.stamps + 0.5 * np.array([s.duration for s in scans])
    gt_mid = Trajectory(mid, np.stack([motion(float(t)) for t in mid]))
    k_ate = ate(gt_mid, Trajectory(mid, kp)).stats.rmse
    machine = f"{platform.machine()} {platform.processor() or ''}".strip()
    out = []
    for use_imu, label in ((True, "lio"), (False, "lidar_only")):
        traj, t = _ours(msgs, use_imu)
        a = ate(gt, traj).stats.rmse
        out.append(dict(name=f"odometry_{label}_ate", value=a, unit="m", reference="kiss-icp",
                        reference_value=k_ate, ratio=a / k_ate, machine=machine))
        out.append(dict(name=f"odometry_{label}_frame_time", value=t, unit="s",
                        reference="kiss-icp", reference_value=kt, ratio=t / kt,
                        machine=machine))
    return out


if __name__ == "__main__":
    for row in run(quick=True):
        print(row)
