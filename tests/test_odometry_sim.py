"""Odometry on a short run of the mission simulator (ground truth from mapweave.sim)."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.eval.trajectory import ate
from mapweave.geometry import inv, pose_distance
from mapweave.odometry import LidarInertialOdometry
from mapweave.sync import Synchronizer

pytest.importorskip("mapweave.sim.mission")


@pytest.fixture(scope="module")
def canyon_run():
    from mapweave.sim.analytic_odometry import simulated_run

    return simulated_run("urban-canyon", agent=0, duration=3.0)


@pytest.mark.slow
@pytest.mark.parametrize("use_imu", [True, False])
def test_simulated_canyon_run(canyon_run, use_imu):
    msgs, gt, T_il = canyon_run
    odo = LidarInertialOdometry(use_imu=use_imu, T_imu_lidar=T_il)
    res = odo.run(Synchronizer(expect_imu=use_imu).run(msgs))
    assert len(res.trajectory) == len(gt) == 30
    assert ate(gt, res.trajectory).stats.rmse < 0.02
    # the end pose relative to the start, without any alignment
    rel_est = inv(res.trajectory.poses[0]) @ res.trajectory.poses[-1]
    rel_gt = inv(gt.poses[0]) @ gt.poses[-1]
    dt, dr = pose_distance(rel_est, rel_gt)
    if use_imu:  # world z is up (once levelled by the gravity estimate)
        up = (res.T_level_world @ res.trajectory.poses[-1])[:3, :3].T @ [0, 0, 1]
        up_gt = gt.poses[-1][:3, :3].T @ [0, 0, 1]
        assert np.degrees(np.arccos(np.clip(up @ up_gt, -1, 1))) < 0.5
    assert dt < 0.03 and np.degrees(dr) < 0.5
