"""``mapweave localize``'s run: a recorded scan sequence localized in a prior map file.

:func:`localize_files` reads the labelled prior map, builds the Monte-Carlo localizer from the
configuration, takes the odometry between scans from a trajectory file or from mapweave's
LiDAR odometry on the same scans, and runs
:func:`~mapweave.localization.sequence.localize_sequence`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.localization.mcl import MonteCarloLocalizer, PoseEstimate
from mapweave.localization.range_image import RangeImage, project_scan
from mapweave.localization.sequence import LocalizationRun, localize_sequence
from mapweave.perception.range_projection import ProjectionSpec
from mapweave.types import Trajectory


def localize_files(
    map_path: Path,
    input_path: Path,
    cfg,
    *,
    odometry: Path | None = None,
    max_scans: int | None = None,
    on_frame: Callable[[int, PoseEstimate], None] | None = None,
) -> LocalizationRun:
    """Localize the scans of ``input_path`` (any reader input) in the labelled cloud
    ``map_path`` with ``cfg.localization`` (global localization, then tracking); ``odometry``:
    a TUM/KITTI trajectory file of the scans (default: LiDAR odometry with ``cfg.odometry``,
    IMU off); at most ``max_scans`` scans; ``on_frame(k, estimate)`` after each scan."""
    from mapweave.io import open_input
    from mapweave.io.trajectory import read_trajectory
    from mapweave.localization.prior import prior_grid, read_labelled_cloud

    c = cfg.localization
    semantic = c.mode != "range"
    pts, labels = read_labelled_cloud(map_path, need_labels=semantic)
    grid = prior_grid(pts, labels, c)
    odo = read_trajectory(odometry) if odometry is not None else None
    with open_input(input_path) as reader:
        # ignored labels: the configured set's noise classes, else the input's set's
        mcl = MonteCarloLocalizer.from_config(grid, c, labelset=reader.point_labelset)
        frames = scan_frames(reader, mcl.spec, odo, semantic, cfg)
        if max_scans:
            frames = itertools.islice(frames, max_scans)
        return localize_sequence(mcl, frames, on_frame=on_frame)


def scan_frames(
    reader, spec: ProjectionSpec, odometry: Trajectory | None, need_labels: bool, odo_cfg
) -> Iterator[tuple[float, np.ndarray, RangeImage]]:
    """(stamp, T_odom_lidar, RangeImage) per scan of ``reader``: the odometry pose interpolated
    in ``odometry``, or else registered by LiDAR odometry (``odo_cfg.odometry``, IMU off)."""
    lio = None
    if odometry is None:
        from mapweave.odometry import LidarInertialOdometry

        lio = LidarInertialOdometry.from_config(
            odo_cfg.odometry.model_copy(update={"use_imu": False})
        )
    for scan in reader.scans():
        if need_labels and scan.labels is None:
            raise InputError(
                f"scan {scan.index} has no per-point labels (semantic mode needs "
                "them; use --mode range)",
                path=reader.path,
                field="labels",
            )
        T = (
            odometry.interpolate(scan.stamp)
            if odometry is not None
            else lio.register_frame(scan).T_world_lidar
        )
        yield scan.stamp, T, project_scan(scan.points, scan.labels, spec)
