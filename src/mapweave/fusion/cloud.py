"""Point-cloud helpers shared by the registration modules: downsampling, GICP refinement, fitness.

The fitness of an alignment is measured as in Open3D/PCL: the fraction of source points whose
nearest target point lies within a distance threshold, and the RMSE of those distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mapweave.errors import InputError
from mapweave.geometry import transform_points


def as_cloud(points: np.ndarray, name: str) -> np.ndarray:
    """(N, 3) finite float64 copy of ``points``; raises InputError naming ``name``."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise InputError(f"expected an (N, 3) point array, got shape {pts.shape}", field=name)
    pts = pts[:, :3]
    return pts[np.all(np.isfinite(pts), axis=1)]


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroid of the points in each occupied voxel of edge ``voxel`` (vectorised)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return pts.reshape(0, 3)
    from mapweave.fusion.lattice import cell_index, encode

    _, inverse, counts = np.unique(
        encode(cell_index(pts, voxel)), return_inverse=True, return_counts=True
    )
    inverse = inverse.reshape(-1)
    sums = np.stack(
        [np.bincount(inverse, weights=pts[:, k], minlength=len(counts)) for k in range(3)], axis=1
    )
    return sums / counts[:, None]


@dataclass
class Fitness:
    """Overlap measure of an alignment: inlier ratio, inlier RMSE (m), inlier count."""

    fitness: float
    inlier_rmse: float
    num_inliers: int


def alignment_fitness(
    target: np.ndarray,
    source: np.ndarray,
    T_tgt_src: np.ndarray,
    threshold: float,
    tree: cKDTree | None = None,
) -> Fitness:
    """Nearest-neighbour fitness of ``source`` mapped by ``T_tgt_src`` against ``target``."""
    if len(source) == 0 or len(target) == 0:
        return Fitness(0.0, float("inf"), 0)
    tree = cKDTree(target) if tree is None else tree
    d, _ = tree.query(transform_points(T_tgt_src, source), distance_upper_bound=threshold)
    ok = np.isfinite(d)
    n = int(ok.sum())
    rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if n else float("inf")
    return Fitness(n / len(source), rmse, n)


def gicp_refine(
    target: np.ndarray,
    source: np.ndarray,
    T_init: np.ndarray,
    *,
    downsample: float,
    max_correspondence: float,
    registration_type: str = "GICP",
    max_iterations: int = 30,
    num_threads: int = 2,
) -> tuple[np.ndarray, bool]:
    """small_gicp refinement of ``T_tgt_src`` starting from ``T_init``; returns (T, converged)."""
    import small_gicp

    if len(target) < 10 or len(source) < 10:
        return np.asarray(T_init, dtype=np.float64), False
    res = small_gicp.align(
        np.ascontiguousarray(target, dtype=np.float64),
        np.ascontiguousarray(source, dtype=np.float64),
        init_T_target_source=np.asarray(T_init, dtype=np.float64),
        registration_type=registration_type,
        downsampling_resolution=downsample,
        max_correspondence_distance=max_correspondence,
        max_iterations=max_iterations,
        num_threads=num_threads,
    )
    return np.array(res.T_target_source, dtype=np.float64), bool(res.converged)


def multiscale_gicp(
    target: np.ndarray,
    source: np.ndarray,
    T_init: np.ndarray,
    scales: tuple[tuple[float, float], ...] = ((0.25, 1.0), (0.1, 0.5)),
    max_iterations: int = 40,
) -> tuple[np.ndarray, bool]:
    """Coarse-to-fine small_gicp: one GICP run per (downsample, max correspondence) scale,
    each starting where the previous one stopped; returns (T_tgt_src, last run converged).

    The coarse scale pulls in an initial guess that is off by decimetres, the fine scale (more
    points, tighter correspondences) removes the few-centimetre bias a coarse downsampling of
    a degenerate scene (long street, weak axis) leaves behind."""
    T, ok = np.asarray(T_init, dtype=np.float64), False
    for downsample, max_corr in scales:
        T, ok = gicp_refine(
            target,
            source,
            T,
            downsample=downsample,
            max_correspondence=max_corr,
            max_iterations=max_iterations,
        )
    return T, ok


@dataclass(frozen=True)
class CloudRefiner:
    """The last step of every registration: small_gicp refinement from an initial guess, then
    the nearest-neighbour fitness on the downsampled clouds (same measure for every method,
    bounded cost for dense scans) and the accept test on fitness and inlier RMSE."""

    downsample: float = 0.25
    max_correspondence: float = 1.0
    fitness_distance: float = 0.5
    min_fitness: float = 0.3
    max_rmse: float = 0.3

    def refine(
        self, tgt: np.ndarray, src: np.ndarray, T0: np.ndarray
    ) -> tuple[np.ndarray, Fitness, bool]:
        """(refined T_tgt_src, its fitness, whether GICP converged)."""
        T, converged = gicp_refine(
            tgt, src, T0, downsample=self.downsample, max_correspondence=self.max_correspondence
        )
        fit = alignment_fitness(
            voxel_downsample(tgt, self.downsample),
            voxel_downsample(src, self.downsample),
            T,
            self.fitness_distance,
        )
        return T, fit, converged

    def accepts(self, fit: Fitness) -> bool:
        return fit.fitness >= self.min_fitness and fit.inlier_rmse <= self.max_rmse
