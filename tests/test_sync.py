"""Synchronizer and KeyframeSelector on hand-built streams with known timing."""

from __future__ import annotations

import logging

import numpy as np

from mapweave.geometry import make_pose, so3_exp
from mapweave.sync import KeyframeSelector, Synchronizer
from mapweave.types import CameraFrame, ImuBatch, Scan


def _stream(n=10, imu_hole=None, scan_gap_after=None, cam_offset=0.02):
    """Scans every 0.1 s (0.1 s sweeps), IMU at 200 Hz in 10 ms batches, camera at mid+offset."""
    msgs, t_scan = [], []
    t = 0.0
    for i in range(n):
        if scan_gap_after is not None and i == scan_gap_after:
            t += 3.0
        t_scan.append(t)
        t += 0.1
    imu_t = np.arange(-0.2, t + 0.2, 0.005)
    if imu_hole is not None:
        imu_t = imu_t[(imu_t < imu_hole[0]) | (imu_t > imu_hole[1])]
    for ts in t_scan:
        offs = np.linspace(0, 0.0999, 50)
        msgs.append(Scan(stamp=ts, points=np.ones((50, 3)), time_offsets=offs))
        msgs.append(CameraFrame(stamp=ts + 0.05 + cam_offset, image=np.zeros((2, 2, 3), np.uint8)))
    for k in range(0, len(imu_t), 2):
        s = imu_t[k : k + 2]
        msgs.append(ImuBatch(s, np.zeros((len(s), 3)), np.tile([0, 0, 9.81], (len(s), 1))))
    stamp = [m.stamp if not isinstance(m, ImuBatch) else m.stamps[0] for m in msgs]
    return [msgs[i] for i in np.argsort(stamp, kind="stable")], t_scan


def test_each_scan_gets_covering_imu_and_nearest_camera():
    msgs, t_scan = _stream()
    out = list(Synchronizer().run(msgs))
    assert [s.scan.stamp for s in out] == t_scan
    for s in out:
        assert s.imu.stamps.min() <= s.start + 0.005 and s.imu.stamps.max() >= s.end
        assert not s.imu_gap
        assert s.image is not None and abs(s.image.stamp - (s.start + 0.07)) < 1e-9
    # consecutive scans share at most the one boundary sample
    for a, b in zip(out, out[1:], strict=False):
        assert len(np.intersect1d(a.imu.stamps, b.imu.stamps)) <= 1
    assert out[0].imu.stamps.min() < 0  # start-up samples before the first scan


def test_camera_outside_tolerance_is_not_attached():
    msgs, _ = _stream(cam_offset=-0.05)  # cameras at the sweep starts, 0.05 s from every mid
    out = list(Synchronizer(camera_tolerance=0.03).run(msgs))
    assert all(s.image is None for s in out)


def test_missing_imu_stretch_is_flagged(caplog):
    msgs, _ = _stream(imu_hole=(0.32, 0.58))
    with caplog.at_level(logging.WARNING, logger="mapweave.sync"):
        out = list(Synchronizer().run(msgs))
    flagged = [i for i, s in enumerate(out) if s.imu_gap]
    assert flagged == [3, 4, 5]
    assert "IMU gap" in caplog.text


def test_time_gap_is_reported(caplog):
    msgs, _ = _stream(scan_gap_after=5)
    with caplog.at_level(logging.WARNING, logger="mapweave.sync"):
        out = list(Synchronizer().run(msgs))
    assert len(out) == 10
    assert abs(out[5].time_gap - 3.0) < 1e-3 and out[4].time_gap < 0.01
    assert "time gap of 3.00 s" in caplog.text


def test_keyframes_by_distance_rotation_and_time():
    poses = np.stack([make_pose(t=[float(i), 0, 0]) for i in range(12)])
    assert KeyframeSelector(distance=5.0, rotation=0).select(np.arange(12.0), poses).tolist() == [
        0,
        5,
        10,
    ]
    turn = np.stack([make_pose(so3_exp(np.array([0, 0, np.deg2rad(10 * i)]))) for i in range(8)])
    assert KeyframeSelector(distance=5.0, rotation=np.deg2rad(25)).select(
        np.arange(8.0), turn
    ).tolist() == [0, 3, 6]
    still = np.repeat(np.eye(4)[None], 6, axis=0)
    assert KeyframeSelector(distance=5.0, rotation=0, interval=2.0).select(
        np.arange(6.0), still
    ).tolist() == [0, 2, 4]
