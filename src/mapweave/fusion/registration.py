"""Semantic-weighted registration between two keyframes (paper 000 §3.4, eq. 1-2).

Steps of :meth:`SemanticRegistration.register`:

1. correspondences: every landmark pair of compatible kind/class whose descriptor cosine
   similarity (eq. 2) reaches ``min_similarity``; the similarity is the pair's weight. A text
   that repeats along a street gives several candidate pairs, hence the robust step;
2. RANSAC over the weighted pairs, closed-form weighted Umeyama refit on the inliers;
3. eq. (1) on the inliers, E(R, t) = sum_k w_k |R p_k + t - q_k|^2, by :func:`lm_refine`:
   ``solver="lm"`` (the default, ``fusion.landmark_solver``) is Levenberg-Marquardt (scipy
   ``least_squares(method="lm")``, MINPACK) on the plain weighted squares, as the paper
   writes it; ``"trf_soft_l1"`` is the trust-region solver with a robust soft-L1 loss (the
   behaviour before issue 24; scipy's LM takes no robust loss);
4. with keyframe clouds, ``landmark_pose="seed"`` (the default, ``fusion.landmark_pose``):
   small_gicp GICP refinement from the eq. (1) pose, then nearest-neighbour fitness;
   ``landmark_pose="final"``: the eq. (1) pose is kept as the result and the clouds only give
   its fitness. Accepted when enough landmark inliers agree and the cloud fitness / RMSE pass
   their thresholds (without clouds: the landmark RMSE within ``inlier_threshold``).

docs/fusion.md "Landmark registration (paper 000 eq. 1)" has the measurements behind the
defaults.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from mapweave.errors import InputError
from mapweave.fusion.cloud import (
    CloudRefiner,
    alignment_fitness,
    as_cloud,
    voxel_downsample,
)
from mapweave.geometry import make_pose, so3_exp, transform_points
from mapweave.globalreg.robust import ransac_rigid

log = logging.getLogger(__name__)


@dataclass
class RegistrationResult:
    """Outcome of a registration: ``T_tgt_src`` maps source points into the target frame."""

    T_tgt_src: np.ndarray
    fitness: float
    inlier_rmse: float
    num_inliers: int
    accepted: bool
    method: str
    info: dict = field(default_factory=dict)


@dataclass
class LandmarkSet:
    """Landmarks of one keyframe as arrays: positions (N, 3), descriptors (N, D), classes (N,).

    ``classes`` holds one string per landmark (e.g. ``"text"`` or ``"object:car"``); only equal
    classes may correspond.
    """

    positions: np.ndarray
    descriptors: np.ndarray
    classes: np.ndarray

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        n = len(self.positions)
        d = np.asarray(self.descriptors, dtype=np.float64)
        if d.ndim != 2 or len(d) != n:
            raise InputError(
                f"descriptors must be (N, D) with N={n}, got {d.shape}", field="descriptors"
            )
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        self.descriptors = d / np.maximum(norm, 1e-12)
        self.classes = np.asarray(self.classes, dtype=str).reshape(-1)
        if len(self.classes) != n:
            raise InputError(f"{len(self.classes)} classes for {n} landmarks", field="classes")

    def __len__(self) -> int:
        return len(self.positions)

    @classmethod
    def from_landmarks(cls, landmarks: list) -> LandmarkSet:
        """From :class:`mapweave.types.Landmark` objects (class = ``kind:label``, text = kind)."""
        if not landmarks:
            return cls(np.zeros((0, 3)), np.zeros((0, 1)), np.zeros(0, dtype=str))
        classes = [lm.kind if lm.kind == "text" else f"{lm.kind}:{lm.label}" for lm in landmarks]
        return cls(
            np.stack([lm.position for lm in landmarks]),
            np.stack([lm.descriptor for lm in landmarks]),
            np.array(classes),
        )


def semantic_correspondences(
    src: LandmarkSet, tgt: LandmarkSet, min_similarity: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(src index, tgt index, weight = cosine similarity) of all compatible pairs (eq. 2)."""
    if len(src) == 0 or len(tgt) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    if src.descriptors.shape[1] != tgt.descriptors.shape[1]:
        raise InputError(
            f"descriptor sizes differ: {src.descriptors.shape[1]} vs {tgt.descriptors.shape[1]}",
            field="descriptors",
        )
    sim = src.descriptors @ tgt.descriptors.T
    ok = (sim >= min_similarity) & (src.classes[:, None] == tgt.classes[None, :])
    i, j = np.nonzero(ok)
    return i, j, sim[i, j]


def lm_refine(
    src: np.ndarray,
    tgt: np.ndarray,
    w: np.ndarray,
    T0: np.ndarray,
    scale: float = 1.0,
    solver: str = "lm",
) -> np.ndarray:
    """``T_tgt_src`` minimising eq. (1), sum_k w_k |R p_k + t - q_k|^2, started at ``T0``.

    ``solver="lm"``: Levenberg-Marquardt (scipy ``least_squares(method="lm")``) on the
    residuals sqrt(w_k) (R p_k + t - q_k), no robust loss: its minimum is the weighted
    Umeyama solution. ``solver="trf_soft_l1"``: scipy's trust-region ``trf`` with a soft-L1
    loss of scale ``scale`` (m), which down-weights residuals beyond it. The rotation is
    parametrised about ``T0`` (R = exp(x) R0), so a start near 180 degrees is no singularity.
    Needs at least 2 non-collinear pairs (lm: 3 pairs, 9 residuals for 6 unknowns).
    """
    if solver not in ("lm", "trf_soft_l1"):
        raise InputError(f"unknown landmark solver {solver!r}", field="landmark_solver")
    src = np.asarray(src, dtype=np.float64)
    tgt = np.asarray(tgt, dtype=np.float64)
    sw = np.sqrt(np.asarray(w, dtype=np.float64))[:, None]
    R0 = np.asarray(T0, dtype=np.float64)[:3, :3]

    def residuals(x):
        R = so3_exp(x[:3]) @ R0
        return (sw * (src @ R.T + x[3:] - tgt)).ravel()

    x0 = np.concatenate([np.zeros(3), np.asarray(T0, dtype=np.float64)[:3, 3]])
    if solver == "lm":
        sol = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    else:
        sol = least_squares(residuals, x0, loss="soft_l1", f_scale=scale, method="trf")
    return make_pose(so3_exp(sol.x[:3]) @ R0, sol.x[3:])


class SemanticRegistration:
    """Landmark-weighted registration with cloud refinement; see the module docstring."""

    def __init__(
        self,
        *,
        min_similarity: float = 0.5,
        inlier_threshold: float = 1.0,
        ransac_iterations: int = 500,
        min_inliers: int = 3,
        gicp_downsample: float = 0.25,
        gicp_max_correspondence: float = 1.0,
        fitness_distance: float = 0.5,
        min_fitness: float = 0.3,
        max_rmse: float = 0.3,
        seed: int = 0,
        solver: str = "lm",
        landmark_pose: str = "seed",
    ) -> None:
        if solver not in ("lm", "trf_soft_l1"):
            raise InputError(f"unknown landmark solver {solver!r}", field="landmark_solver")
        if landmark_pose not in ("seed", "final"):
            raise InputError(f"unknown landmark pose {landmark_pose!r}", field="landmark_pose")
        self.min_similarity = min_similarity
        self.inlier_threshold = inlier_threshold
        self.ransac_iterations = ransac_iterations
        self.min_inliers = max(3, min_inliers)
        self.refiner = CloudRefiner(
            gicp_downsample, gicp_max_correspondence, fitness_distance, min_fitness, max_rmse
        )
        self.seed = seed
        self.solver = solver
        self.landmark_pose = landmark_pose

    @classmethod
    def from_config(cls, cfg, accept=None) -> SemanticRegistration:
        """From a :class:`mapweave.config.FusionConfig`; ``accept``: the section whose
        ``min_fitness`` accepts a result (default ``cfg``; a mission passes its
        :class:`mapweave.config.MissionConfig`)."""
        accept = cfg if accept is None else accept
        return cls(
            min_similarity=cfg.min_similarity,
            inlier_threshold=cfg.landmark_inlier_m,
            ransac_iterations=cfg.ransac_iterations,
            min_inliers=cfg.min_landmark_inliers,
            gicp_downsample=cfg.gicp_downsample_m,
            gicp_max_correspondence=cfg.gicp_max_corr_m,
            fitness_distance=cfg.fitness_distance_m,
            min_fitness=accept.min_fitness,
            max_rmse=cfg.max_rmse_m,
            seed=cfg.seed,
            solver=cfg.landmark_solver,
            landmark_pose=cfg.landmark_pose,
        )

    def register(
        self,
        src: LandmarkSet,
        tgt: LandmarkSet,
        src_cloud: np.ndarray | None = None,
        tgt_cloud: np.ndarray | None = None,
    ) -> RegistrationResult:
        """``T_tgt_src`` from landmarks (and clouds when both are given)."""
        i, j, w = semantic_correspondences(src, tgt, self.min_similarity)
        info = {"correspondences": len(i)}
        T, inl = self._landmark_pose(src.positions[i], tgt.positions[j], w)
        if T is None:
            log.debug("registration rejected: %d correspondences, no consistent triple", len(i))
            return RegistrationResult(np.eye(4), 0.0, float("inf"), 0, False, "landmarks", info)
        n_lm = int(len(np.unique(i[inl])))
        info["landmark_inliers"] = n_lm
        res = transform_points(T, src.positions[i[inl]]) - tgt.positions[j[inl]]
        info["landmark_rmse"] = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
        if src_cloud is None or tgt_cloud is None:
            ok = n_lm >= self.min_inliers and info["landmark_rmse"] <= self.inlier_threshold
            return RegistrationResult(
                T, n_lm / max(len(src), 1), info["landmark_rmse"], n_lm, ok, "landmarks", info
            )
        return self._refine_on_clouds(
            T, as_cloud(src_cloud, "src_cloud"), as_cloud(tgt_cloud, "tgt_cloud"), n_lm, info
        )

    def _landmark_pose(self, p: np.ndarray, q: np.ndarray, w: np.ndarray):
        rng = np.random.default_rng(self.seed)
        w = np.clip(w, 1e-3, None)  # a cosine <= 0 (allowed by a low threshold) is no weight
        T, inl = ransac_rigid(p, q, w, self.inlier_threshold, self.ransac_iterations, rng)
        if T is None or inl.sum() < 3:
            return None, inl
        T = lm_refine(
            p[inl], q[inl], w[inl], T, scale=self.inlier_threshold / 3, solver=self.solver
        )
        return T, inl

    def _refine_on_clouds(self, T0, src_cloud, tgt_cloud, n_lm, info) -> RegistrationResult:
        info["landmark_pose"] = self.landmark_pose
        if self.landmark_pose == "final":  # eq. (1) is the result; the clouds only accept it
            ds = self.refiner.downsample
            fit = alignment_fitness(
                voxel_downsample(tgt_cloud, ds),
                voxel_downsample(src_cloud, ds),
                T0,
                self.refiner.fitness_distance,
            )
            T, method = T0, "landmarks"
        else:
            T, fit, info["gicp_converged"] = self.refiner.refine(tgt_cloud, src_cloud, T0)
            method = "landmarks+gicp"
        ok = n_lm >= self.min_inliers and self.refiner.accepts(fit)
        return RegistrationResult(
            T, fit.fitness, fit.inlier_rmse, fit.num_inliers, ok, method, info
        )
