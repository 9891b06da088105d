"""``mapweave localize``'s run: a recorded scan sequence localized in a prior map file.

:func:`localize_files` reads the prior map (a labelled PLY/PCD, or a session folder of
``mapweave map``), labels the query scans (semantic modes: the LiDAR segmenter, or the scans'
own labels on request, :mod:`mapweave.localization.semantics`), builds the Monte-Carlo
localizer from the configuration, takes the odometry between scans from a trajectory file or
from mapweave's LiDAR odometry on the same scans, and runs
:func:`~mapweave.localization.sequence.localize_sequence`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.localization.mcl import MonteCarloLocalizer, PoseEstimate
from mapweave.localization.range_image import RangeImage, project_scan
from mapweave.localization.semantics import AUTO, GROUND_TRUTH, ScanLabeller
from mapweave.localization.sequence import LocalizationRun, localize_sequence
from mapweave.perception.range_projection import ProjectionSpec
from mapweave.types import Scan, Trajectory


def localize_files(
    map_path: Path,
    input_path: Path,
    cfg,
    *,
    segmenter: str = AUTO,
    odometry: Path | None = None,
    max_scans: int | None = None,
    on_frame: Callable[[int, PoseEstimate], None] | None = None,
) -> LocalizationRun:
    """Localize the scans of ``input_path`` (any reader input) in the prior map ``map_path``
    (labelled PLY/PCD or session folder) with ``cfg.localization`` (global localization, then
    tracking). ``segmenter`` labels the query scans in the semantic modes (``auto``, a shipped
    name, an ``.onnx`` path, or ``labels``: their own labels, ground truth; ignored in range
    mode); ``odometry``: a TUM/KITTI trajectory file of the scans (default: LiDAR odometry with
    ``cfg.odometry``, IMU off); at most ``max_scans`` scans; ``on_frame(k, estimate)`` after
    each scan. The run's ``semantics`` says where the query labels came from."""
    from mapweave.io import open_input
    from mapweave.io.trajectory import read_trajectory
    from mapweave.localization.prior import prior_grid, read_prior_map
    from mapweave.localization.semantics import scan_labeller

    c = cfg.localization
    semantic = c.mode != "range"
    prior = read_prior_map(map_path, need_labels=semantic)
    grid = prior_grid(prior.points, prior.labels, c)
    odo = read_trajectory(odometry) if odometry is not None else None
    with open_input(input_path) as reader:
        scans = reader.scans()
        first = next(scans, None)
        if first is None:
            raise InputError("the input holds no LiDAR scans", path=input_path)
        labelset = c.labelset or prior.labelset or reader.point_labelset
        labeller = None
        if semantic:
            labeller = scan_labeller(
                segmenter,
                first,
                map_path=Path(map_path),
                map_labels=prior.labels,
                map_labelset=labelset,
                threads=cfg.point_segmentation.threads,
                truth=reader.point_labels() if segmenter == GROUND_TRUTH else None,
            )
            labelset = labelset or labeller.labelset
        # ignored labels: the configured set's noise classes, else the map's / input's set's
        mcl = MonteCarloLocalizer.from_config(grid, c, labelset=labelset)
        frames = scan_frames(
            reader, mcl.spec, odo, labeller, cfg, scans=itertools.chain([first], scans)
        )
        if max_scans:
            frames = itertools.islice(frames, max_scans)
        run = localize_sequence(mcl, frames, on_frame=on_frame)
    run.semantics = "range only (no labels)" if labeller is None else labeller.describe()
    run.oracle = labeller is not None and labeller.oracle
    return run


def scan_frames(
    reader,
    spec: ProjectionSpec,
    odometry: Trajectory | None,
    labeller: ScanLabeller | None,
    odo_cfg,
    *,
    scans: Iterable[Scan] | None = None,
) -> Iterator[tuple[float, np.ndarray, RangeImage]]:
    """(stamp, T_odom_lidar, RangeImage) per scan of ``reader`` (or of ``scans``): the
    odometry pose interpolated in ``odometry``, or else registered by LiDAR odometry
    (``odo_cfg.odometry``, IMU off), whose deskewed cloud (at the pose's stamp) is then the
    one projected; the image's labels from ``labeller`` (None: range mode, all label 0)."""
    lio = None
    if odometry is None:
        from mapweave.odometry import LidarInertialOdometry

        lio = LidarInertialOdometry.from_config(
            odo_cfg.odometry.model_copy(update={"use_imu": False})
        )
    for scan in reader.scans() if scans is None else scans:
        if labeller is not None:  # ground truth beside the input rides through odometry
            scan = labeller.with_truth(scan)
        if odometry is not None:
            T = odometry.interpolate(scan.stamp)
        else:  # the odometry's cloud: deskewed to the stamp the pose is at
            frame = lio.register_frame(scan)
            T, scan = frame.T_world_lidar, frame.scan
        labels = None if labeller is None else labeller(scan, path=reader.path)
        yield scan.stamp, T, project_scan(scan.points, labels, spec)
