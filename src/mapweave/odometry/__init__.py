"""LiDAR(-inertial) odometry: IMU propagation, deskew, VGICP local map, iterated ESKF."""

from mapweave.odometry.lio import (
    FrameDiagnostics,
    FrameResult,
    LidarInertialOdometry,
    OdometryResult,
)

__all__ = ["FrameDiagnostics", "FrameResult", "LidarInertialOdometry", "OdometryResult"]
