"""Geometry-only global registration for keyframes without landmarks.

Steps of :meth:`GlobalRegistration.register`:

1. voxel-downsample both clouds (``voxel``) and compute FPFH features (radius 5 voxels);
2. putative correspondences by mutual nearest neighbours in feature space;
3. TEASER-style pruning: keep the greedy maximum clique of pairwise-distance-consistent
   correspondences (rigid motions preserve distances, whatever the rotation, so revisits from
   the opposite direction are handled like any other);
4. RANSAC + weighted Umeyama on the survivors, then small_gicp GICP refinement on the clouds;
5. nearest-neighbour fitness / RMSE and the number of feature inliers decide acceptance.

Steps 1-4 are :func:`mapweave.globalreg.coarse.fpfh_ransac`, shared with the odometry's
recovery (issue 23).
"""

from __future__ import annotations

import logging

import numpy as np

from mapweave.fusion.cloud import (
    CloudRefiner,
    as_cloud,
    voxel_downsample,
)
from mapweave.fusion.registration import RegistrationResult
from mapweave.globalreg.coarse import fpfh_ransac

log = logging.getLogger(__name__)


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
        return fpfh_ransac(
            ps,
            pt,
            self.voxel,
            iterations=self.ransac_iterations,
            max_correspondences=self.max_correspondences,
            seed=self.seed,
        )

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
