"""Failure detection and recovery of one scan's registration against the local map.

A registration that started from a wrong motion prior (a yaw-rate reversal the constant
velocity model did not follow, a scan 45 deg away at 2 Hz) converges into a wrong basin: the
scan then overlaps the map only in part. :class:`FailureDetector` measures that from what the
registration already knows -- the *fitness*, the fraction of the scan's points with a map
correspondence (small_gicp's inliers over the source size) -- and calls a scan failed when it
has too few inliers, or when its fitness drops below ``relative`` times the median of the last
accepted scans (an absolute floor ``min_fitness`` covers the first scans). The same test
accepts a recovery. A jump from the prediction alone is not a failure (fast motion at a low
rate makes large honest jumps); it is recorded in the diagnostics.

:class:`Recovery` then registers the scan again from other initial guesses, in this order:

1. with an IMU, the gyro-integrated rotation at the previous position (``gyro``: the
   accelerometer-driven velocity is the part of the prediction most likely wrong);
2. the previous pose with zero velocity (``still``);
3. a yaw search around the prediction (about world up with an IMU, the sensor's z axis
   without; ``yaw``), then pitch and roll (``tilt``, handheld and UAV sway);
4. geometry-only global registration of the scan against the local map's voxel means
   (FPFH + RANSAC, :func:`mapweave.globalreg.coarse.fpfh_ransac`; ``fpfh``).

Each guess gets a coarse VGICP registration (the coarse map); the best few are refined on the
fine map, and the best fitness that passes the acceptance test wins (within ``tie`` of the
best, the guess nearest the prediction: a symmetric room must not flip the pose). The global
registration runs only when no guess passes. The caller refines the winner in the filter
update with the prior re-centred on it and resets its velocity estimate.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import small_gicp

from mapweave.geometry import make_pose, so3_exp, so3_log
from mapweave.odometry.local_map import LocalMap


@dataclass
class Attempt:
    """One registration: method, its fine result, fitness, rotation from the prediction; a
    LiDAR-only recovery also keeps the sweep twist it deskewed with, its cloud and scan."""

    method: str
    T: np.ndarray
    fitness: float
    inliers: int
    angle_from_prediction: float  # rad
    twist: np.ndarray | None = None
    cloud: small_gicp.PointCloud | None = None
    scan: object | None = None


def fitness(result, cloud: small_gicp.PointCloud) -> float:
    """Fraction of the source points with a correspondence in the map."""
    return float(result.num_inliers) / max(cloud.size(), 1)


class FailureDetector:
    """Accepts or rejects a registration by its fitness against the recent accepted ones."""

    def __init__(
        self,
        *,
        relative: float = 0.8,
        min_fitness: float = 0.3,
        min_inliers: int = 50,
        window: int = 10,
    ) -> None:
        self.relative = relative
        self.min_fitness = min_fitness
        self.min_inliers = min_inliers
        self._recent: deque[float] = deque(maxlen=window)

    @property
    def threshold(self) -> float:
        """The fitness a scan needs now: ``relative`` x the recent median, at least the floor."""
        if not self._recent:
            return self.min_fitness
        return max(self.min_fitness, self.relative * float(np.median(self._recent)))

    def reason(self, fit: float, inliers: int) -> str | None:
        """Why a registration failed, or None when it passes."""
        if inliers < self.min_inliers:
            return f"only {inliers} registration inliers"
        if fit < self.threshold:
            return f"fitness {fit:.2f} under {self.threshold:.2f}"
        return None

    def accept(self, fit: float) -> None:
        """Record the fitness of an accepted scan."""
        self._recent.append(fit)


class Recovery:
    """Re-registration of a failed scan from other initial guesses (see the module docstring)."""

    def __init__(
        self,
        *,
        yaw_step_deg: float = 20.0,
        yaw_max_deg: float = 100.0,
        tilt_deg: tuple[float, ...] = (20.0, 40.0),
        sweep_rates_deg: tuple[float, ...] = (45.0, 90.0),
        refine_best: int = 3,
        tie: float = 0.01,
        global_voxel: float = 0.75,
        global_iterations: int = 1000,
        seed: int = 0,
    ) -> None:
        n = int(round(yaw_max_deg / yaw_step_deg))
        self.yaws = np.radians([k * yaw_step_deg for k in range(-n, n + 1) if k != 0])
        self.tilts = np.radians([s * t for t in tilt_deg for s in (-1.0, 1.0)])
        self.sweep_rates = np.radians([s * r for r in sweep_rates_deg for s in (-1.0, 1.0)])
        self.refine_best = refine_best
        self.tie = tie
        self.global_voxel = global_voxel
        self.global_iterations = global_iterations
        self.seed = seed

    def guesses(
        self,
        T_pred: np.ndarray,
        T_prev: np.ndarray,
        up: np.ndarray | None,
        R_gyro: np.ndarray | None = None,
    ) -> list[tuple[str, np.ndarray]]:
        """(method, T_world_lidar) initial guesses; ``up``: world up (None: the sensor's z)."""
        out: list[tuple[str, np.ndarray]] = []
        if R_gyro is not None:
            out.append(("gyro", make_pose(R_gyro, T_prev[:3, 3])))
        out.append(("still", T_prev.copy()))
        for a in self.yaws:
            out.append(("yaw", _rotated(T_pred, a, up)))
        R = T_pred[:3, :3]
        for axis in (R[:, 0], R[:, 1]):
            for a in self.tilts:
                out.append(("tilt", _rotated(T_pred, a, axis)))
        return out

    def search(
        self,
        local_map: LocalMap,
        cloud: small_gicp.PointCloud,
        T_pred: np.ndarray,
        guesses: list[tuple[str, np.ndarray]],
        detector: FailureDetector,
        scan_points: np.ndarray | None = None,
    ) -> tuple[Attempt | None, int]:
        """The best accepted attempt (None when none passes) and how many were tried."""
        coarse = []
        for method, T0 in guesses:
            r = local_map.register_coarse(cloud, T0)
            coarse.append((fitness(r, cloud), method, r.T_target_source))
        coarse.sort(key=lambda c: -c[0])
        attempts = [
            self._fine(local_map, cloud, T_pred, m, T) for _, m, T in coarse[: self.refine_best]
        ]
        tried = len(guesses)
        best = self._pick(attempts, detector)
        if best is None and scan_points is not None:
            T0 = self._global(local_map, scan_points)
            tried += 1
            if T0 is not None:
                attempts.append(self._fine(local_map, cloud, T_pred, "fpfh", T0, coarse=True))
                best = self._pick(attempts, detector)
        if best is None and attempts:  # none passes: the best fit, for the record
            return max(attempts, key=lambda a: a.fitness), -tried
        return best, tried

    def sweep_twists(self, implied: np.ndarray) -> list[np.ndarray]:
        """Body twists to deskew a LiDAR-only sweep with after a recovery: the one implied by
        the recovered pose, no rotation, and +-``sweep_rates_deg`` about the sensor's z (all
        with the implied translation velocity)."""
        out = [implied.copy()]
        for w in [0.0, *self.sweep_rates]:
            t = implied.copy()
            t[3:] = (0.0, 0.0, w)
            out.append(t)
        return out

    def refine(self, local_map, cloud, T_pred, method, T0) -> Attempt:
        """Fine registration of ``cloud`` from ``T0``."""
        return self._fine(local_map, cloud, T_pred, method, T0)

    def _fine(self, local_map, cloud, T_pred, method, T0, coarse: bool = False) -> Attempt:
        r = local_map.register(cloud, T0, coarse=coarse)
        T = np.asarray(r.T_target_source)
        angle = float(np.linalg.norm(so3_log(T_pred[:3, :3].T @ T[:3, :3])))
        return Attempt(method, T, fitness(r, cloud), int(r.num_inliers), angle)

    def _pick(self, attempts: list[Attempt], detector: FailureDetector) -> Attempt | None:
        ok = [a for a in attempts if detector.reason(a.fitness, a.inliers) is None]
        if not ok:
            return None
        top = max(a.fitness for a in ok)
        near = [a for a in ok if a.fitness >= top - self.tie]
        return min(near, key=lambda a: a.angle_from_prediction)

    def _global(self, local_map: LocalMap, scan_points: np.ndarray) -> np.ndarray | None:
        """FPFH + RANSAC ``T_world_lidar`` of the scan against the map's voxel means."""
        from mapweave.globalreg.coarse import fpfh_ransac

        v = self.global_voxel
        src = small_gicp.voxelgrid_sampling(scan_points.astype(np.float64), v).points()[:, :3]
        tgt = small_gicp.voxelgrid_sampling(local_map.points(), v).points()[:, :3]
        T, _ = fpfh_ransac(src, tgt, v, iterations=self.global_iterations, seed=self.seed)
        return T


def _rotated(T: np.ndarray, angle: float, axis: np.ndarray | None) -> np.ndarray:
    """``T`` turned by ``angle`` about ``axis`` (world; None = the sensor's own z) through the
    sensor's position."""
    out = T.copy()
    if axis is None:
        out[:3, :3] = T[:3, :3] @ so3_exp(np.array([0.0, 0.0, angle]))
    else:
        a = np.asarray(axis, dtype=np.float64)
        out[:3, :3] = so3_exp(a / np.linalg.norm(a) * angle) @ T[:3, :3]
    return out
