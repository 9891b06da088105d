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


def feature_inliers(res: RegistrationResult) -> int:
    """The registration's own consensus: FPFH RANSAC inliers, or the landmark inliers of a
    semantic registration (0 when neither ran)."""
    info = res.info
    return int(info.get("ransac_inliers", info.get("landmark_inliers", 0)) or 0)


def verify_edges(
    edges: list[dict],
    poses_a: np.ndarray,
    poses_b: np.ndarray,
    *,
    agree_m: float = 0.1,
    agree_rad: float = np.deg2rad(1.0),
    min_fitness: float = 0.8,
    min_inliers: int = 30,
    conflict_m: float = 1.0,
    conflict_rad: float = np.deg2rad(3.0),
) -> int:
    """Marks each accepted inter-agent edge of one agent pair as verified (sets
    ``edge["verified"]``) and returns how many are; an edge is verified by

    * ``"agreement"``: another edge of the pair places agent b's origin in agent a's frame
      within ``agree_m`` / ``agree_rad`` of where it does, through the agents' odometry
      (``poses_a`` / ``poses_b``: their keyframe poses ``T_origin_kf``); two independent
      registrations of different keyframe pairs seldom agree by chance;
    * ``"evidence"``: on its own, fitness >= ``min_fitness`` and feature inliers >=
      ``min_inliers`` (the thresholds measured on real and simulated true and false pairs,
      docs/fusion.md "Verified edges");

    else ``None``, or ``"conflict"`` when it is unverified and places b's origin more than
    ``conflict_m`` / ``conflict_rad`` (the pose graph's consensus) from every verified edge:
    the mission leaves such edges out of the graph (measured on the real BALM loop: a
    corridor slip of 4.5 m with a good fit bent the other agent's trajectory by 16 degrees).
    Edges are dicts with ``a`` = [agent, i], ``b`` = [agent, j], ``T_a_b`` (keyframe j of b in
    keyframe i of a), ``fitness`` and ``inliers``."""
    props = [
        poses_a[e["a"][1]] @ np.asarray(e["T_a_b"]) @ np.linalg.inv(poses_b[e["b"][1]])
        for e in edges
    ]

    def close(k: int, q: int, tol_m: float, tol_rad: float) -> bool:
        dt, dr = pose_distance(props[k], props[q])
        return dt <= tol_m and dr <= tol_rad

    for k, e in enumerate(edges):
        if any(close(k, q, agree_m, agree_rad) for q in range(len(edges)) if q != k):
            e["verified"] = "agreement"
        elif e["fitness"] >= min_fitness and e["inliers"] >= min_inliers:
            e["verified"] = "evidence"
        else:
            e["verified"] = None
    good = [q for q, e in enumerate(edges) if e["verified"]]
    for k, e in enumerate(edges):
        if good and e["verified"] is None:
            if not any(close(k, q, conflict_m, conflict_rad) for q in good):
                e["verified"] = "conflict"
    return len(good)
