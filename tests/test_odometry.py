"""LiDAR(-inertial) odometry against independent ground truth.

Synthetic worlds (analytic ray casting + analytic IMU, mapweave.sim.analytic_odometry) give exact
poses; the real SemanticKITTI scans are checked against a known rigid transform of a real scan
and against KISS-ICP run on the same scans; the 5 cm target against an independent
reference is in test_odometry_kitti.py (the sample's poses.txt is a constant-velocity fill).
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from mapweave.eval.trajectory import ate
from mapweave.geometry import inv, make_pose, pose_distance, rotation_angle, so3_exp
from mapweave.odometry import LidarInertialOdometry
from mapweave.odometry.deskew import deskew
from mapweave.odometry.eskf import pose_jacobian
from mapweave.odometry.imu import ImuNoise, NavState, propagate
from mapweave.sim import analytic_odometry as sy
from mapweave.sync import Synchronizer
from mapweave.types import ImuBatch, Scan, Trajectory

BIASES = dict(gyro_bias=(0.01, -0.005, 0.003), accel_bias=(0.05, -0.03, 0.02))


@pytest.fixture(scope="module")
def room_seq():
    return sy.sequence(sy.room_world(), sy.loop_motion(), 25, **BIASES)


def _run(msgs, use_imu=True, **kw):
    odo = LidarInertialOdometry(use_imu=use_imu, **kw)
    return odo.run(Synchronizer(expect_imu=use_imu).run(msgs))


def _ate(gt, res):
    return ate(gt, res.trajectory).stats.rmse


# ------------------------------------------------------------------ building blocks
def test_deskew_matches_ground_truth_motion():
    motion = sy.loop_motion()
    scan = sy.sweep(sy.room_world(), motion, 3.0)
    kt = np.linspace(0, 0.1, 11)
    Tk = np.stack([inv(motion(3.0)) @ motion(3.0 + t) for t in kt])
    ref = deskew(scan.points, scan.time_offsets, kt, Tk)
    sel = slice(None, None, 97)
    world_true = np.stack(
        [
            (motion(3.0 + o) @ np.r_[p, 1.0])[:3]
            for o, p in zip(scan.time_offsets[sel], scan.points[sel], strict=True)
        ]
    )
    world_desk = ref[sel].astype(float) @ motion(3.0)[:3, :3].T + motion(3.0)[:3, 3]
    assert np.abs(world_true - world_desk).max() < 1e-3


def test_imu_propagation_follows_analytic_motion():
    motion = sy.loop_motion()
    imu = sy.imu_samples(motion, 0.0, 1.0, gyro_noise=0, accel_noise=0)
    T0, T1 = motion(0.0), motion(1.0)
    h = 1e-3
    v0 = (motion(h)[:3, 3] - motion(-h)[:3, 3]) / (2 * h)
    x = NavState(t=0.0, R=T0[:3, :3], p=T0[:3, 3], v=v0)
    P = np.eye(18) * 1e-6
    gap = propagate(x, P, imu, 1.0, ImuNoise())
    assert not gap
    dt, dr = pose_distance(x.T_world_imu, T1)
    assert dt < 0.01 and dr < 1e-3
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_pose_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    R = so3_exp(rng.normal(size=3))
    T_il = make_pose(so3_exp(rng.normal(size=3) * 0.3), [0.1, -0.2, 0.3])
    x = NavState(t=0, R=R, p=rng.normal(size=3))
    J = pose_jacobian(R, T_il, 15)
    from mapweave.geometry import so3_log

    for k in range(6):
        dx = np.zeros(15)
        dx[k] = 1e-6
        y = x.copy()
        y.R, y.p = x.R @ so3_exp(dx[:3]), x.p + dx[3:6]
        D = inv(x.T_world_imu @ T_il) @ (y.T_world_imu @ T_il)
        num = np.r_[so3_log(D[:3, :3]), D[:3, 3]] / 1e-6
        assert np.allclose(num, J[:, k], atol=1e-4)


# ------------------------------------------------------------------ synthetic sequences
def test_lio_tracks_room_loop(room_seq):
    msgs, gt = room_seq
    res = _run(msgs, use_imu=True)
    assert len(res.trajectory) == len(gt)
    assert _ate(gt, res) < 0.02
    assert all(d.mode == "lio" for d in res.diagnostics[1:])
    assert not res.degenerate_frames
    assert min(d.inliers for d in res.diagnostics[1:]) > 1000


def test_lidar_only_tracks_room_loop(room_seq):
    msgs, gt = room_seq
    res = _run(msgs, use_imu=False)
    assert all(d.mode == "lidar" for d in res.diagnostics[1:])
    assert _ate(gt, res) < 0.02


def _spin(t: float) -> np.ndarray:
    """Turning on the spot at 3 rad/s (172 deg/s) while drifting forward."""
    c, s = np.cos(3.0 * t), np.sin(3.0 * t)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_pose(R, [-5 + 0.8 * t, 0.5 * np.sin(t), 1.5])


@pytest.mark.parametrize("use_imu", [True, False])
def test_fast_rotation(use_imu):
    msgs, gt = sy.sequence(sy.room_world(), _spin, 20)
    res = _run(msgs, use_imu=use_imu)
    assert _ate(gt, res) < 0.03


def test_imu_lidar_extrinsic_is_used():
    T_il = make_pose(so3_exp(np.array([0.05, -0.1, 1.5])), [0.1, -0.05, 0.2])
    msgs, gt = sy.sequence(sy.room_world(), sy.loop_motion(), 15, T_imu_lidar=T_il, **BIASES)
    assert _ate(gt, _run(msgs, use_imu=True, T_imu_lidar=T_il)) < 0.02


def test_from_config_maps_the_section():
    from mapweave.config import load_config

    cfg = load_config(
        overrides={
            "odometry": {
                "map_voxel": 0.5,
                "use_imu": False,
                "T_imu_lidar": np.eye(4).ravel().tolist(),
            }
        }
    )
    odo = LidarInertialOdometry.from_config(cfg)
    assert odo.map.voxel == 0.5 and not odo.use_imu and np.allclose(odo.T_il, np.eye(4))


def test_world_is_first_lidar_frame_gravity_aligned():
    motion = sy.straight_motion(speed=1.5)
    tilt = make_pose(so3_exp(np.array([0.1, -0.05, 0.0])))
    tilted = lambda t: motion(t) @ tilt  # noqa: E731
    msgs, gt = sy.sequence(sy.room_world(), tilted, 8)
    res = _run(msgs, use_imu=True)
    T0 = res.trajectory.poses[0]
    assert np.allclose(T0[:3, 3], 0)
    level = np.degrees(rotation_angle(res.T_level_world[:3, :3]))
    assert level < 0.5  # a steady start: the start-up alignment is already level
    up_est = T0[:3, :3].T @ [0, 0, 1]  # world up seen in the first LiDAR frame
    up_gt = gt.poses[0][:3, :3].T @ [0, 0, 1]
    assert np.degrees(np.arccos(np.clip(up_est @ up_gt, -1, 1))) < 0.5
    assert abs(T0[1, 0]) < 1e-9  # heading of the first frame kept (no yaw added)


def test_corridor_is_reported_degenerate():
    msgs, gt = sy.sequence(sy.corridor_world(), sy.straight_motion(speed=2.0), 20)
    res = _run(msgs, use_imu=True)
    flagged = res.degenerate_frames
    assert len(flagged) >= 15
    weak = res.diagnostics[flagged[-1]].weak_direction
    assert abs(weak[0]) > 0.9  # the corridor axis
    # the observable directions stay exact; along the axis the motion is unobservable (the
    # start-up velocity is unknown), which is what the flag reports
    est = res.trajectory.positions
    true = gt.positions - gt.positions[0]
    assert np.abs(est[:, 1:] - true[:, 1:]).max() < 0.1


def test_flat_field_is_reported_degenerate(caplog):
    msgs, _ = sy.sequence(sy.field_world(), sy.straight_motion(speed=2.0), 6)
    with caplog.at_level(logging.WARNING, logger="mapweave.odometry.lio"):
        res = _run(msgs, use_imu=True)
    assert len(res.degenerate_frames) >= 4
    assert "degenerate registration" in caplog.text


def test_a_degenerate_stretch_warns_once_but_flags_every_frame(caplog):
    msgs, _ = sy.sequence(sy.corridor_world(), sy.straight_motion(speed=2.0), 20)
    with caplog.at_level(logging.WARNING, logger="mapweave.odometry.lio"):
        res = _run(msgs, use_imu=True)
    flagged = res.degenerate_frames
    stretches = 1 + sum(1 for a, b in zip(flagged, flagged[1:], strict=False) if b != a + 1)
    warnings = caplog.text.count("degenerate registration")
    assert len(flagged) >= 15 and warnings == stretches


# ------------------------------------------------------------------ bad input
def test_far_outliers_are_dropped_with_a_warning(room_seq, caplog):
    msgs, gt = room_seq
    rng = np.random.default_rng(5)
    bad = []
    for m in msgs:
        if isinstance(m, Scan) and len(bad) % 3 == 0:
            junk = rng.normal(size=(200, 3))
            junk *= rng.uniform(300, 900, (200, 1)) / np.linalg.norm(junk, axis=1, keepdims=True)
            m = Scan(
                m.stamp,
                np.vstack([m.points, junk]),
                time_offsets=np.r_[m.time_offsets, np.zeros(200)],
            )
        bad.append(m)
    with caplog.at_level(logging.WARNING, logger="mapweave.odometry.lio"):
        res = _run(bad, use_imu=True)
    assert "beyond 200 m" in caplog.text
    assert _ate(gt, res) < 0.02


@pytest.mark.slow
def test_time_gap_of_seconds_keeps_tracking(caplog):
    motion = sy.loop_motion()
    msgs, gt = sy.sequence(sy.room_world(), motion, 45, **BIASES)
    drop = {m.stamp for m in msgs if isinstance(m, Scan) and 1.0 <= m.stamp < 3.5}
    kept = [m for m in msgs if not (isinstance(m, Scan) and m.stamp in drop)]
    keep = ~np.isin(gt.stamps, list(drop))
    gt_k = Trajectory(gt.stamps[keep], gt.poses[keep])
    for use_imu in (True, False):
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            res = _run(kept, use_imu=use_imu)
        assert "time gap" in caplog.text or "since the previous scan" in caplog.text
        assert len(res.trajectory) == keep.sum()
        assert _ate(gt_k, res) < 0.05, use_imu


def test_missing_imu_stretch_is_bridged_with_a_warning(room_seq, caplog):
    msgs, gt = room_seq
    holed = []
    for m in msgs:
        if isinstance(m, ImuBatch):
            k = (m.stamps < 0.8) | (m.stamps > 1.1)
            m = ImuBatch(m.stamps[k], m.gyro[k], m.accel[k])
        holed.append(m)
    with caplog.at_level(logging.WARNING):
        res = _run(holed, use_imu=True)
    assert any(d.imu_gap for d in res.diagnostics)
    assert "IMU" in caplog.text and "gap" in caplog.text.lower()
    assert _ate(gt, res) < 0.03


# ------------------------------------------------------------------ real scans
def _kitti_scans(seq):
    return [
        np.fromfile(p, dtype=np.float32).reshape(-1, 4)[:, :3]
        for p in sorted((seq / "velodyne").glob("*.bin"))
    ]


def _ours_kitti(scans):
    odo = LidarInertialOdometry(use_imu=False)
    return np.stack(
        [odo.register_frame(Scan(0.1 * i, s)).T_world_lidar for i, s in enumerate(scans)]
    )


def test_kitti_known_rigid_motion_of_a_real_scan(semantickitti_seq):
    """A real scan, re-observed from a known pose (ground truth by construction)."""
    scan = _kitti_scans(semantickitti_seq)[0]
    T_true = make_pose(so3_exp(np.array([0.0, 0.0, 0.05])), [0.6, 0.1, 0.02])
    moved = (scan.astype(float) - T_true[:3, 3]) @ T_true[:3, :3]  # inv(T_true) @ p
    est = _ours_kitti([scan, moved.astype(np.float32)])
    dt, dr = pose_distance(est[1], T_true)
    assert dt < 0.01 and np.degrees(dr) < 0.1


def test_kitti_three_scans_agree_with_kiss_icp(semantickitti_seq):
    pytest.importorskip("kiss_icp")
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    scans = _kitti_scans(semantickitti_seq)
    cfg = KISSConfig()
    cfg.mapping.voxel_size = 1.0
    cfg.data.deskew = False
    k = KissICP(cfg)
    ref = []
    for s in scans:
        k.register_frame(s.astype(np.float64), np.zeros(len(s)))
        ref.append(k.last_pose.copy())
    est = _ours_kitti(scans)
    for a, b in zip(est, ref, strict=True):
        assert pose_distance(a, b)[0] < 0.05


# The 5 cm target on these scans is tested in test_odometry_kitti.py against a reference built
# from the scans' labelled poles, trunks and road: the sample's poses.txt is not usable there
# (KITTI seq 00 frames 0-13 are a constant-velocity fill at 0.86 m a frame; the scans move
# ~0.69 m a frame; docs/kitti_sample.md).
