"""Global localization then tracking over a scan sequence (what ``mapweave localize`` runs).

The localizer starts with particles over the whole free space; every scan is predicted with the
odometry increment since the previous scan and weighted by its semantic range image. From the
scan where the filter converges on, the estimate of each scan is part of the output trajectory
(planar pose at the sensor height); scans before convergence are reported but not output.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from mapweave.localization.mcl import MonteCarloLocalizer, PoseEstimate, relative
from mapweave.localization.range_image import RangeImage
from mapweave.localization.relocalization import planar, planar_matrix
from mapweave.types import Trajectory


@dataclass
class LocalizationRun:
    stamps: list[float] = field(default_factory=list)
    estimates: list[PoseEstimate] = field(default_factory=list)
    converged_at: int | None = None  # scan index of convergence
    time_to_converge: float | None = None  # filter compute time until then (s)
    scans_to_converge: int | None = None
    compute_time: float = 0.0
    #: where the query scans' labels came from (set by ``localize_files``)
    semantics: str = ""
    #: True when they were the ground truth (``--segmenter labels``)
    oracle: bool = False

    def trajectory(self, z: float) -> Trajectory:
        """Poses from convergence on (empty before)."""
        k0 = len(self.stamps) if self.converged_at is None else self.converged_at
        poses = [planar_matrix(e.pose, z) for e in self.estimates[k0:]]
        return Trajectory(
            np.array(self.stamps[k0:]),
            np.array(poses) if poses else np.zeros((0, 4, 4)),
            "map",
            "lidar",
        )


def localize_sequence(
    localizer: MonteCarloLocalizer,
    frames: Iterable[tuple[float, np.ndarray | None, RangeImage]],
    *,
    on_frame: Callable[[int, PoseEstimate], None] | None = None,
) -> LocalizationRun:
    """Run global localization then tracking.

    ``frames`` yields (stamp, odometry pose T_odom_lidar (4x4) or None, range image); without
    odometry the particles only get the motion model's noise floor.
    """
    run = LocalizationRun()
    localizer.init_global()
    prev = None
    for k, (stamp, T_odom, image) in enumerate(frames):
        odo = None if T_odom is None else planar(np.asarray(T_odom))
        delta = (
            relative(prev, odo)
            if prev is not None and odo is not None
            else (np.zeros(3) if k else None)
        )
        prev = odo
        t0 = time.perf_counter()
        est = localizer.step(delta, image)
        run.compute_time += time.perf_counter() - t0
        run.stamps.append(float(stamp))
        run.estimates.append(est)
        if est.converged and run.converged_at is None:
            run.converged_at, run.scans_to_converge = k, k + 1
            run.time_to_converge = run.compute_time
        if on_frame is not None:
            on_frame(k, est)
    return run
