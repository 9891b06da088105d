"""LiDAR(-inertial) odometry: IMU propagation, deskew, VGICP local map, iterated ESKF.

Drive it with an iterable of :class:`mapweave.sync.SyncedScan`::

    odo = LidarInertialOdometry.from_config(cfg, T_imu_lidar=calib)
    result = odo.run(Synchronizer.from_config(cfg).run(reader.messages()))
    result.trajectory  # T_world_lidar at the scan stamps; result.diagnostics per frame
"""

from mapweave.odometry.lio import LidarInertialOdometry
from mapweave.odometry.result import FrameDiagnostics, FrameResult, OdometryResult

__all__ = ["FrameDiagnostics", "FrameResult", "LidarInertialOdometry", "OdometryResult"]
