"""Failure detection and recovery of the odometry (issue 23) against simulator ground truth."""

from __future__ import annotations

import numpy as np
import pytest
import small_gicp

from mapweave.eval.trajectory import ate
from mapweave.geometry import make_pose, pose_distance, so3_exp
from mapweave.odometry import LidarInertialOdometry
from mapweave.odometry.local_map import LocalMap
from mapweave.odometry.recovery import FailureDetector, Recovery
from mapweave.sim import analytic_odometry as A
from mapweave.sim.aggressive import yaw_rate_profile
from mapweave.types import Trajectory


def test_failure_detector_thresholds_by_hand():
    det = FailureDetector(relative=0.8, min_fitness=0.3, min_inliers=50)
    assert det.threshold == 0.3  # no history: the floor
    assert det.reason(0.25, 1000) is not None and det.reason(0.35, 1000) is None
    for f in (0.9, 0.8, 0.95, 0.7, 0.85):
        det.accept(f)
    assert det.threshold == pytest.approx(0.8 * 0.85)  # median of the five
    assert det.reason(0.67, 1000) is not None and det.reason(0.69, 1000) is None
    assert "inliers" in det.reason(0.99, 49)


def test_guesses_turn_about_the_sensor_or_world_up():
    rec = Recovery(yaw_step_deg=30.0, yaw_max_deg=60.0, tilt_deg=(20.0,))
    R = so3_exp([0.3, -0.2, 1.0])
    T_pred = make_pose(R, [1.0, 2.0, 3.0])
    T_prev = make_pose(np.eye(3), [0.5, 2.0, 3.0])
    g = rec.guesses(T_pred, T_prev, None)
    methods = [m for m, _ in g]
    assert methods == ["still"] + ["yaw"] * 4 + ["tilt"] * 4
    yaws = [T for m, T in g if m == "yaw"]
    for T, a in zip(yaws, (-60, -30, 30, 60), strict=True):
        assert np.allclose(T[:3, 3], T_pred[:3, 3])  # turned through the sensor's position
        assert np.allclose(T[:3, :3], R @ so3_exp([0, 0, np.radians(a)]))  # about its own z
    up = np.array([0.0, 0.0, 1.0])
    gi = rec.guesses(T_pred, T_prev, up, R_gyro=R)
    assert gi[0][0] == "gyro" and np.allclose(gi[0][1][:3, 3], T_prev[:3, 3])
    yaw_w = [T for m, T in gi if m == "yaw"][0]
    assert np.allclose(yaw_w[:3, :3], so3_exp(up * np.radians(-60)) @ R)  # about world up


def _cloud(points: np.ndarray) -> small_gicp.PointCloud:
    return small_gicp.preprocess_points(points.astype(np.float64), 0.5, num_neighbors=10)[0]


def test_fpfh_finds_a_turn_beyond_the_search():
    """A scan turned 160 deg from the prediction, no yaw/tilt guesses: only the FPFH + RANSAC
    global registration against the local map can find it."""
    world = A.room_world()
    truth = make_pose(so3_exp([0.0, 0.0, np.radians(160.0)]), [0.3, -0.2, 1.5])
    ref = A.sweep(world, lambda t: make_pose(np.eye(3), [0.0, 0.0, 1.5]), 0.0, period=0.0)
    scan = A.sweep(world, lambda t: truth, 0.0, period=0.0)
    lmap = LocalMap(0.5, 3.0, 30, 1.0)
    lmap.insert(_cloud(ref.points), make_pose(np.eye(3), [0.0, 0.0, 1.5]))
    cloud = _cloud(scan.points)
    det = FailureDetector()
    at_truth = lmap.register(cloud, truth)  # what an accepted scan of this place scores
    det.accept(at_truth.num_inliers / cloud.size())
    rec = Recovery(yaw_max_deg=0.0, tilt_deg=())
    T_pred = make_pose(np.eye(3), [0.3, -0.2, 1.5])
    guesses = rec.guesses(T_pred, T_pred, None)
    pts = np.asarray(cloud.points())[:, :3]
    found, tried = rec.search(lmap, cloud, T_pred, guesses, det, scan_points=pts)
    assert found is not None and tried > 0 and found.method == "fpfh"
    dt, dr = pose_distance(found.T, truth)
    assert dt < 0.05 and np.degrees(dr) < 0.5


def _reversal_motion(seed: int = 3):
    """An elliptic drift in the box hall, yawing at +-90 deg/s with abrupt rate reversals."""
    ts = np.arange(0.0, 40.0, 0.005)
    w = yaw_rate_profile(ts, np.radians(90.0), (1.0, 3.0), np.random.default_rng(seed))
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * 0.005)])

    def motion(t: float) -> np.ndarray:
        p = [4 * np.cos(0.1 * t) - 4, 2.5 * np.sin(0.1 * t), 1.5]
        return make_pose(A._rot(2, float(np.interp(t, ts, yaw))), p)

    return motion


@pytest.fixture(scope="module")
def thinned_run():
    """2 Hz scans of a 0.1 s spinning sweep (a thinned recording), up to 45 deg apart."""
    world, motion = A.room_world(), _reversal_motion()
    stamps = np.arange(60) / 2.0
    scans = [
        A.sweep(world, motion, float(t), period=0.1, rng=np.random.default_rng(i))
        for i, t in enumerate(stamps)
    ]
    return scans, Trajectory(stamps, np.stack([motion(float(t)) for t in stamps]))


def _odometry(scans, **kw):
    odo = LidarInertialOdometry(use_imu=False, **kw)
    for s in scans:
        odo.register_frame(s)
    return odo.result()


@pytest.mark.slow
def test_thinned_reversals_fail_and_recover(thinned_run):
    scans, gt = thinned_run
    steps = [
        np.degrees(pose_distance(a, b)[1]) for a, b in zip(gt.poses[:-1], gt.poses[1:], strict=True)
    ]
    assert 40.0 < max(steps) <= 46.0
    res = _odometry(scans)
    failed, recovered = res.failed_frames, res.recovered_frames
    assert len(failed) >= 5  # the reversals are detected ...
    assert recovered == failed  # ... and every one recovered
    assert not any(d.lost for d in res.diagnostics)
    assert all(
        d.recovery_method in ("gyro", "still", "yaw", "tilt", "fpfh")
        for d in res.diagnostics
        if d.recovered
    )
    assert all(d.fitness > d.fitness_before for d in res.diagnostics if d.recovered)
    assert ate(gt, res.trajectory).stats.rmse < 0.15  # 0.054 m measured
    # the same run without recovery loses track: the failures matter
    off = _odometry(scans, recovery=False)
    assert len(off.failed_frames) >= len(failed) and not off.recovered_frames
    assert ate(gt, off.trajectory).stats.rmse > 1.0


@pytest.mark.slow
def test_aggressive_handheld_mission_at_2hz_without_imu():
    """The mission simulator's garage, a Mid-360-like LiDAR (real motion distortion), a
    handheld rig yawing at 90 deg/s with reversals, thinned to 2 Hz, no IMU."""
    pytest.importorskip("mapweave.sim.mission")
    from mapweave.sim.aggressive import AggressiveSpec, aggressive_run, rotation_steps_deg
    from mapweave.sync import Synchronizer

    spec = AggressiveSpec("handheld", 2.0, "livox", False, 30.0, scenario="garage")
    msgs, gt, T_il = aggressive_run(spec)
    assert 40.0 < rotation_steps_deg(gt).max() <= 47.0
    odo = LidarInertialOdometry(use_imu=False, T_imu_lidar=T_il)
    res = odo.run(Synchronizer(expect_imu=False).run(msgs))
    assert len(res.trajectory) == len(gt)
    assert len(res.failed_frames) >= 4 and res.recovered_frames == res.failed_frames
    assert not any(d.lost for d in res.diagnostics)
    assert ate(gt, res.trajectory).stats.rmse < 0.1  # 0.035 m measured
