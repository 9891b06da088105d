"""Geometry-only global registration for keyframes without landmarks.

Steps of :meth:`GlobalRegistration.register`:

1. voxel-downsample both clouds (``voxel``) and compute FPFH features (radius 5 voxels);
2. putative correspondences by mutual nearest neighbours in feature space;
3. TEASER-style pruning: keep the greedy maximum clique of pairwise-distance-consistent
   correspondences (rigid motions preserve distances, whatever the rotation, so revisits from
   the opposite direction are handled like any other);
4. RANSAC + weighted Umeyama on the survivors, then small_gicp GICP refinement on the clouds;
5. nearest-neighbour fitness / RMSE and the number of feature inliers decide acceptance.
"""

from __future__ import annotations

import logging

import numpy as np

from mapweave.fusion.cloud import (
    CloudRefiner,
    as_cloud,
    voxel_downsample,
)
from mapweave.fusion.fpfh import compute_fpfh
from mapweave.fusion.registration import RegistrationResult
from mapweave.fusion.robust import consistent_subset, ransac_rigid

log = logging.getLogger(__name__)


def mutual_matches(
    f_src: np.ndarray, f_tgt: np.ndarray, chunk: int = 2048
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) where f_src[i] and f_tgt[j] are each other's nearest feature.

    Brute force in chunks (|a|^2 + |b|^2 - 2 a.b with BLAS): k-d trees are slow in 33-D.
    """
    if len(f_src) == 0 or len(f_tgt) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    a, b = f_src.astype(np.float32), f_tgt.astype(np.float32)
    nb = np.einsum("ij,ij->i", b, b)
    fwd = np.empty(len(a), dtype=np.int64)
    col_best = np.full(len(b), np.inf, dtype=np.float32)
    col_arg = np.zeros(len(b), dtype=np.int64)
    for s in range(0, len(a), chunk):
        blk = a[s : s + chunk]
        d = np.einsum("ij,ij->i", blk, blk)[:, None] + nb[None] - 2.0 * blk @ b.T
        fwd[s : s + chunk] = np.argmin(d, axis=1)
        r = np.argmin(d, axis=0)
        m = d[r, np.arange(len(b))]
        better = m < col_best
        col_best[better], col_arg[better] = m[better], r[better] + s
    i = np.arange(len(a))
    ok = col_arg[fwd] == i
    return i[ok], fwd[ok]


class GlobalRegistration:
    """FPFH + mutual matching + consistency pruning + RANSAC + GICP; see the module docstring."""

    def __init__(
        self,
        *,
        voxel: float = 0.75,
        ransac_iterations: int = 500,
        gicp_downsample: float = 0.25,
        gicp_max_correspondence: float = 1.0,
        fitness_distance: float = 0.5,
        min_fitness: float = 0.3,
        max_rmse: float = 0.3,
        min_feature_inliers: int = 30,
        seed: int = 0,
        max_correspondences: int = 2500,
    ) -> None:
        self.voxel = voxel
        self.ransac_iterations = ransac_iterations
        self.refiner = CloudRefiner(
            gicp_downsample, gicp_max_correspondence, fitness_distance, min_fitness, max_rmse
        )
        self.min_feature_inliers = min_feature_inliers
        self.seed = seed
        self.max_correspondences = max_correspondences

    @classmethod
    def from_config(cls, cfg, accept=None) -> GlobalRegistration:
        """From a :class:`mapweave.config.FusionConfig`; ``accept``: the section whose
        ``min_fitness`` / ``min_feature_inliers`` accept a result (default ``cfg``; a mission
        passes its :class:`mapweave.config.MissionConfig`)."""
        accept = cfg if accept is None else accept
        return cls(
            voxel=cfg.fpfh_voxel_m,
            ransac_iterations=cfg.ransac_iterations,
            gicp_downsample=cfg.gicp_downsample_m,
            gicp_max_correspondence=cfg.gicp_max_corr_m,
            fitness_distance=cfg.fitness_distance_m,
            min_fitness=accept.min_fitness,
            max_rmse=cfg.max_rmse_m,
            min_feature_inliers=accept.min_feature_inliers,
            seed=cfg.seed,
        )

    def coarse(self, src: np.ndarray, tgt: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """Coarse ``T_tgt_src`` from features alone (None when no consistent set is found)."""
        ps, pt = voxel_downsample(src, self.voxel), voxel_downsample(tgt, self.voxel)
        radius = 5.0 * self.voxel
        fs, ft = compute_fpfh(ps, radius), compute_fpfh(pt, radius)
        i, j = mutual_matches(fs, ft)
        info = {"src_keypoints": len(ps), "tgt_keypoints": len(pt), "matches": len(i)}
        if len(i) > self.max_correspondences:
            keep = np.random.default_rng(self.seed).choice(
                len(i), self.max_correspondences, replace=False
            )
            i, j = i[keep], j[keep]
        P, Q = ps[i], pt[j]
        sel = consistent_subset(P, Q, epsilon=1.5 * self.voxel)
        info["consistent"] = len(sel)
        rng = np.random.default_rng(self.seed)
        T, inl = ransac_rigid(
            P[sel], Q[sel], np.ones(len(sel)), 1.5 * self.voxel, self.ransac_iterations, rng
        )
        info["ransac_inliers"] = int(inl.sum())
        return T, info

    def register(self, src_cloud: np.ndarray, tgt_cloud: np.ndarray) -> RegistrationResult:
        """``T_tgt_src`` between two clouds with no initial guess."""
        src, tgt = as_cloud(src_cloud, "src_cloud"), as_cloud(tgt_cloud, "tgt_cloud")
        T0, info = self.coarse(src, tgt)
        if T0 is None:
            log.debug("global registration found no consistent correspondences: %s", info)
            return RegistrationResult(np.eye(4), 0.0, float("inf"), 0, False, "fpfh", info)
        T, fit, info["gicp_converged"] = self.refiner.refine(tgt, src, T0)
        # a corridor or a flat ground fits well after GICP even when the places differ, so
        # the feature consensus must also be large
        ok = self.refiner.accepts(fit) and info["ransac_inliers"] >= self.min_feature_inliers
        return RegistrationResult(
            T, fit.fitness, fit.inlier_rmse, fit.num_inliers, ok, "fpfh+gicp", info
        )
