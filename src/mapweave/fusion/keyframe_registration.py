"""One entry point for registering two keyframes: semantic first, geometry as the fallback.

With landmarks on both sides the semantic-weighted registration runs (paper 000 eq. 1-2,
refined on the clouds); when either keyframe has no landmarks, or the semantic result is
rejected (too few consistent landmarks, poor cloud fitness), the geometry-only FPFH global
registration runs on the clouds. The result's ``method`` says which one produced it and
``info["tried"]`` lists what was attempted. :class:`SubmapRefinement` then refines an accepted
result on the local submaps around the two keyframes (the mission does this for every
inter-agent edge).
"""

from __future__ import annotations

import numpy as np

from mapweave.fusion.cloud import (
    CloudRefiner,
    alignment_fitness,
    as_cloud,
    multiscale_gicp,
    voxel_downsample,
)
from mapweave.fusion.global_registration import GlobalRegistration
from mapweave.fusion.registration import LandmarkSet, RegistrationResult, SemanticRegistration
from mapweave.geometry import pose_distance


class KeyframeRegistration:
    """Semantic registration with a geometry-only fallback; see the module docstring."""

    def __init__(
        self,
        semantic: SemanticRegistration | None = None,
        geometric: GlobalRegistration | None = None,
    ) -> None:
        self.semantic = semantic or SemanticRegistration()
        self.geometric = geometric or GlobalRegistration()

    @classmethod
    def from_config(cls, cfg, accept=None) -> KeyframeRegistration:
        """From a :class:`mapweave.config.FusionConfig`; ``accept``: the section whose
        ``min_fitness`` / ``min_feature_inliers`` accept a result (default ``cfg``; a mission
        passes its :class:`mapweave.config.MissionConfig`)."""
        return cls(
            SemanticRegistration.from_config(cfg, accept),
            GlobalRegistration.from_config(cfg, accept),
        )

    def register(
        self,
        src_cloud: np.ndarray,
        tgt_cloud: np.ndarray,
        src_landmarks: LandmarkSet | None = None,
        tgt_landmarks: LandmarkSet | None = None,
    ) -> RegistrationResult:
        """``T_tgt_src`` of two keyframe clouds (and their landmarks when known)."""
        tried = []
        if (
            src_landmarks is not None
            and tgt_landmarks is not None
            and len(src_landmarks)
            and len(tgt_landmarks)
        ):
            res = self.semantic.register(src_landmarks, tgt_landmarks, src_cloud, tgt_cloud)
            tried.append(res.method)
            if res.accepted:
                res.info["tried"] = tried
                return res
        res = self.geometric.register(src_cloud, tgt_cloud)
        res.info["tried"] = tried + [res.method]
        return res


class SubmapRefinement:
    """Second pass for an accepted keyframe-pair registration: coarse-to-fine GICP
    (:func:`mapweave.fusion.cloud.multiscale_gicp`) on the *local submaps* around the two
    keyframes (each keyframe's cloud merged with its neighbours' clouds, placed by the agent's
    own odometry, which is accurate over a few metres), then the fitness on the submaps.

    A single Livox-style scan in a street constrains the along-street and vertical axes
    weakly, so GICP on two single scans stops a few centimetres off (measured on the
    simulator: 6-7 cm); the merged neighbours add the missing surfaces (1-5 mm). The
    refined pose replaces the first one only when it passes the fitness test and moved by at
    most ``max_shift_m`` / ``max_turn_rad`` (a refinement, not a new registration)."""

    def __init__(
        self,
        refiner: CloudRefiner,
        scales: tuple[tuple[float, float], ...] = ((0.5, 2.0), (0.25, 1.0), (0.1, 0.5)),
        max_shift_m: float = 2.0,
        max_turn_rad: float = np.deg2rad(2.0),
    ) -> None:
        self.refiner = refiner
        self.scales = scales
        self.max_shift = (max_shift_m, max_turn_rad)

    def refine(
        self, src_submap: np.ndarray, tgt_submap: np.ndarray, first: RegistrationResult
    ) -> RegistrationResult:
        """The refined result, or ``first`` (with ``info["refined"] = False``) if rejected or
        if ``first`` is a landmark pose kept as final (``fusion.landmark_pose: final``)."""
        if first.info.get("landmark_pose") == "final" and first.method == "landmarks":
            first.info["refined"] = False
            return first
        src = as_cloud(src_submap, "src_submap")
        tgt = as_cloud(tgt_submap, "tgt_submap")
        T, converged = multiscale_gicp(tgt, src, first.T_tgt_src, self.scales)
        ds = self.scales[-1][0]
        fit = alignment_fitness(
            voxel_downsample(tgt, ds),
            voxel_downsample(src, ds),
            T,
            self.refiner.fitness_distance,
        )
        dt, dr = pose_distance(T, first.T_tgt_src)
        ok = self.refiner.accepts(fit) and dt <= self.max_shift[0] and dr <= self.max_shift[1]
        if not ok:
            first.info["refined"] = False
            return first
        info = {**first.info, "refined": True, "gicp_converged": converged, "shift_m": dt}
        return RegistrationResult(
            T, fit.fitness, fit.inlier_rmse, fit.num_inliers, True, first.method + "+submap", info
        )
