"""What the odometry returns per frame and per run."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapweave.types import Scan, Trajectory


@dataclass
class FrameDiagnostics:
    """What happened to one frame (also collected in :class:`OdometryResult`)."""

    index: int
    stamp: float
    mode: str  # "init" | "lio" | "lidar"
    n_points: int = 0
    n_far: int = 0  # points dropped beyond max_range (or not finite)
    n_source: int = 0
    inliers: int = 0
    iterations: int = 0
    degenerate: bool = False
    trans_ratio: float = 1.0  # min/max eigenvalue of the translation block of H
    rot_ratio: float = 1.0
    weak_direction: np.ndarray | None = None  # least-constrained translation axis (world)
    imu_gap: bool = False
    lost: bool = False  # too few inliers: the pose is the prediction only
    fitness_before: float = 0.0  # fraction of points with a map correspondence, first try
    fitness: float = 0.0  # the same for the registration kept (after any recovery)
    failed: bool = False  # the first registration failed the acceptance test
    recovered: bool = False  # ... and a recovery guess passed it
    recovery_method: str = ""  # gyro | still | yaw | tilt | fpfh (the guess that won)
    recovery_tries: int = 0  # initial guesses registered in the recovery search
    jump_deg: float = 0.0  # rotation between the prediction and the registered pose
    time_s: float = 0.0
    notes: list[str] = field(default_factory=list)


@dataclass
class FrameResult:
    """The pose of one scan, its deskewed, range-filtered cloud and diagnostics."""

    stamp: float
    T_world_lidar: np.ndarray
    scan: Scan
    diagnostics: FrameDiagnostics


def flagged_frames(diagnostics, flag: str) -> list[int]:
    """Indices of the frames whose diagnostics have ``flag`` set (``degenerate``, ``failed``,
    ``recovered``); shared by :class:`OdometryResult` and the pipeline's local map."""
    return [d.index for d in diagnostics if getattr(d, flag)]


@dataclass
class OdometryResult:
    """Trajectory (T_world_lidar), per-frame diagnostics, and ``T_level_world``: the rotation
    that makes the world's z axis point against the final gravity estimate (identity without
    IMU). The world frame itself is fixed at start-up (the map lives in it); apply
    ``T_level_world`` for an exactly gravity-aligned frame."""

    trajectory: Trajectory
    diagnostics: list[FrameDiagnostics]
    T_level_world: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def degenerate_frames(self) -> list[int]:
        return flagged_frames(self.diagnostics, "degenerate")

    @property
    def failed_frames(self) -> list[int]:
        """Scans whose first registration failed the acceptance test."""
        return flagged_frames(self.diagnostics, "failed")

    @property
    def recovered_frames(self) -> list[int]:
        """Failed scans a recovery guess brought back."""
        return flagged_frames(self.diagnostics, "recovered")
