"""The odometry's local map: small_gicp Gaussian voxel maps (VGICP) in the world frame.

A fine map (``voxel`` m) is used for the filter update; a coarse one (``voxel * coarse_factor``)
widens the basin of convergence when the prediction is uncertain (start-up, LiDAR-only after a
pause). Voxels not seen for ``horizon`` insertions are dropped (small_gicp's LRU), which keeps
the map local and its size bounded.

The filter's linearisation (:meth:`LocalMap.linearize`) is small_gicp's VGICP cost
(``cost="gicp"``) or the point-to-plane cost of :mod:`mapweave.odometry.plane_cost` on the same
fine map (``cost="plane"``; a snapshot of the map is taken once per insertion).
"""

from __future__ import annotations

import numpy as np
import small_gicp

import mapweave.odometry.plane_cost as plane_cost
from mapweave.odometry.eskf import Linearization

COSTS = ("gicp", "plane")


class LocalMap:
    """Fine + coarse VGICP voxel maps with registration helpers."""

    def __init__(
        self,
        voxel: float = 1.0,
        coarse_factor: float = 3.0,
        horizon: int = 100,
        max_correspondence: float = 1.0,
        threads: int = 1,
        cost: str = "gicp",
    ) -> None:
        if cost not in COSTS:
            raise ValueError(f"cost must be one of {COSTS}, not {cost!r}")
        self.voxel = voxel
        self.cost = cost
        self._snap: tuple | None = None  # (insertions, MapSnapshot)
        self._cloud: tuple | None = None  # (cloud, points)
        self.max_correspondence = max_correspondence
        self.threads = threads
        self.fine = small_gicp.GaussianVoxelMap(voxel)
        self.coarse = small_gicp.GaussianVoxelMap(voxel * coarse_factor)
        for m in (self.fine, self.coarse):
            m.set_lru(horizon=horizon, clear_cycle=10)
        self.insertions = 0

    def __len__(self) -> int:
        return self.fine.size()

    @property
    def empty(self) -> bool:
        return self.insertions == 0

    def insert(self, cloud: small_gicp.PointCloud, T_world_lidar: np.ndarray) -> None:
        """Add a preprocessed scan (points + covariances, LiDAR frame) at its pose."""
        self.fine.insert(cloud, T_world_lidar)
        self.coarse.insert(cloud, T_world_lidar)
        self.insertions += 1

    def register(
        self,
        cloud: small_gicp.PointCloud,
        T_init: np.ndarray,
        *,
        coarse: bool = False,
        max_iterations: int = 20,
    ) -> small_gicp.RegistrationResult:
        """Full VGICP registration of a scan to the map from ``T_init`` (coarse-to-fine)."""
        T = np.asarray(T_init, dtype=np.float64)
        if coarse:
            r = small_gicp.align(
                self.coarse,
                cloud,
                T,
                max_correspondence_distance=3 * self.max_correspondence,
                num_threads=self.threads,
                max_iterations=max_iterations,
            )
            T = r.T_target_source
        return small_gicp.align(
            self.fine,
            cloud,
            T,
            max_correspondence_distance=self.max_correspondence,
            num_threads=self.threads,
            max_iterations=max_iterations,
        )

    def register_coarse(
        self, cloud: small_gicp.PointCloud, T_init: np.ndarray, *, max_iterations: int = 10
    ) -> small_gicp.RegistrationResult:
        """VGICP registration on the coarse map only (``3 * max_correspondence``): cheap
        scoring of many initial guesses (failure recovery)."""
        return small_gicp.align(
            self.coarse,
            cloud,
            np.asarray(T_init, dtype=np.float64),
            max_correspondence_distance=3 * self.max_correspondence,
            num_threads=self.threads,
            max_iterations=max_iterations,
        )

    def linearize(self, cloud: small_gicp.PointCloud, T: np.ndarray) -> Linearization:
        """The registration cost's Hessian and gradient at ``T``: one small_gicp VGICP
        iteration, or :func:`mapweave.odometry.plane_cost.linearize` (``cost="plane"``)."""
        if self.cost == "plane":
            return self._linearize_plane(cloud, np.asarray(T, dtype=np.float64))
        return self._linearize_gicp(cloud, T)

    def _linearize_gicp(self, cloud: small_gicp.PointCloud, T: np.ndarray) -> Linearization:
        r = small_gicp.align(
            self.fine,
            cloud,
            np.asarray(T, dtype=np.float64),
            max_correspondence_distance=self.max_correspondence,
            num_threads=self.threads,
            max_iterations=1,
        )
        return Linearization(np.array(r.H), np.array(r.b), float(r.error), int(r.num_inliers))

    def _linearize_plane(self, cloud: small_gicp.PointCloud, T: np.ndarray) -> Linearization:
        if self._snap is None or self._snap[0] != self.insertions:
            self._snap = (self.insertions, plane_cost.MapSnapshot(self.fine, self.voxel))
        if self._cloud is None or self._cloud[0] is not cloud:
            self._cloud = (cloud, plane_cost.cloud_points(cloud))
        H, b, err, n = plane_cost.linearize(
            self._snap[1], self._cloud[1], T, self.max_correspondence
        )
        return Linearization(H, b, float(err), int(n))

    def points(self) -> np.ndarray:
        """Voxel means (M, 3) of the fine map, world frame."""
        return np.asarray(self.fine.voxel_points())[:, :3]
