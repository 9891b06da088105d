"""Global localization then tracking over a scan sequence (what ``mapweave localize`` runs).

The localizer starts with particles over the whole free space; every scan is predicted with the
odometry increment since the previous scan and weighted by its semantic range image. From the
scan where the filter converges on, the estimate of each scan is part of the output trajectory
(planar pose at the sensor height); scans before convergence are reported but not output.

As AMCL does (its ``update_min_d`` / ``update_min_a``), the filter weights a scan only once the
odometry has moved ``MIN_TRAVEL`` m or turned ``MIN_TURN_DEG`` since the last weighted scan; the
scans in between get the last estimate moved by the odometry. A robot standing still (the start
of a recording) would otherwise weight the same view again and again as if each were new
evidence, and the filter declares convergence on the first views' bias: measured on a simulated
garage bag that starts from rest (seed 23, the session map of ``mapweave map`` with learned
semantics), it converged 0.74 m off after 8 nearly identical scans without the gate.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from mapweave.localization.mcl import MonteCarloLocalizer, PoseEstimate, compose, relative
from mapweave.localization.range_image import RangeImage
from mapweave.localization.relocalization import planar, planar_matrix
from mapweave.types import Trajectory

#: odometry travel (m) and turn (deg) since the last weighted scan before the next is weighted
MIN_TRAVEL = 0.2
MIN_TURN_DEG = 10.0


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
    min_travel: float = MIN_TRAVEL,
    min_turn_deg: float = MIN_TURN_DEG,
) -> LocalizationRun:
    """Run global localization then tracking.

    ``frames`` yields (stamp, odometry pose T_odom_lidar (4x4) or None, range image); without
    odometry the particles only get the motion model's noise floor and every scan is weighted.
    With odometry a scan is weighted once it has moved ``min_travel`` m or turned
    ``min_turn_deg`` since the last weighted one (0, 0: every scan).
    """
    run = LocalizationRun()
    localizer.init_global()
    prev = moved = last = None  # last: the estimate of the last weighted scan
    for k, (stamp, T_odom, image) in enumerate(frames):
        odo = None if T_odom is None else planar(np.asarray(T_odom))
        if prev is not None and odo is not None:
            step = relative(prev, odo)
            moved = step if moved is None else compose(moved, step)
        prev = odo
        t0 = time.perf_counter()
        if last is None or odo is None or _enough(moved, min_travel, min_turn_deg):
            delta = moved if moved is not None else (np.zeros(3) if k else None)
            est = last = localizer.step(delta, image)
            moved = None
        else:  # not moved enough: the last weighted estimate, carried by the odometry
            est = replace(last, pose=compose(last.pose, moved))
        run.compute_time += time.perf_counter() - t0
        run.stamps.append(float(stamp))
        run.estimates.append(est)
        if est.converged and run.converged_at is None:
            run.converged_at, run.scans_to_converge = k, k + 1
            run.time_to_converge = run.compute_time
        if on_frame is not None:
            on_frame(k, est)
    return run


def _enough(moved: np.ndarray | None, min_travel: float, min_turn_deg: float) -> bool:
    """Whether the odometry since the last weighted scan calls for weighting this one."""
    if moved is None:
        return False
    return bool(
        np.hypot(moved[0], moved[1]) >= min_travel or abs(moved[2]) >= np.radians(min_turn_deg)
    )
