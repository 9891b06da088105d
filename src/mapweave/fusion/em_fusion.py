"""Collaborative semantic map fusion of paper 004 §IV-C over plain voxel arrays.

A local map is voxel centres (N, 3) in its own frame, occupancy probabilities (N,) and class
probabilities (N, C). :meth:`EMVoxelFusion.fuse` fuses one incoming map into the current
global map; :meth:`EMVoxelFusion.fuse_sequence` does it pairwise in arrival order (eq. 10).

1. Φ: incoming centres are mapped into the global frame with ``T_global_incoming``.
2. E-step (eq. 14): for each incoming voxel j, the ``k`` nearest global voxels within
   ``radius`` are candidates; the 5D descriptor cost is
   D_ij = |c_i - c_j|^2 / s_x^2 + (v_i - v_j)^2 / s_v^2 + label_penalty * [o_i != o_j]
   (the label term of eq. 14 compares integer labels, whose difference means nothing, so a
   mismatch indicator is used instead). Soft responsibilities are exp(-D/2), normalised
   together with an outlier term exp(-D_out/2), D_out = (radius / s_x)^2 (no match).
3. M-step, alignment: a weighted Umeyama step moves the incoming map towards the
   responsibility-weighted mean of its candidates (EM-ICP), repeated ``iterations`` times on a
   random subsample of at most ``sample`` voxels; this absorbs a small error of the registration.
4. M-step, probability update: each incoming voxel takes its lowest-cost candidate (the
   paper's nearest neighbour) when that beats D_out; one incoming voxel per global voxel (the
   cheapest; further ones are dropped as duplicates). Occupancy by eq. (18), class
   probabilities by eq. (19) and the label by eq. (20). Eq. (19) is applied per class as a
   binary Bayes filter with prior 1/C; the C results are renormalised to a distribution, which
   the paper leaves implicit. Unmatched incoming voxels are appended to the global map.

Cost: one k-d tree on the global map and k-NN queries, O(N log N).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from mapweave.errors import InputError
from mapweave.geometry import transform_points, umeyama

log = logging.getLogger(__name__)


@dataclass
class VoxelMapArrays:
    """Voxel centres (N, 3) float64, occupancy (N,) float32, class probabilities (N, C) float32."""

    centers: np.ndarray
    occupancy: np.ndarray
    class_probs: np.ndarray

    def __post_init__(self) -> None:
        self.centers = np.asarray(self.centers, dtype=np.float64)
        n = len(self.centers)
        if self.centers.ndim != 2 or self.centers.shape[1] != 3:
            raise InputError(f"expected (N, 3) voxel centres, got {self.centers.shape}",
                             field="centers")
        self.occupancy = np.asarray(self.occupancy, dtype=np.float32).reshape(-1)
        self.class_probs = np.asarray(self.class_probs, dtype=np.float32)
        if len(self.occupancy) != n:
            raise InputError(f"{len(self.occupancy)} occupancies for {n} voxels", field="occupancy")
        if self.class_probs.ndim != 2 or len(self.class_probs) != n:
            raise InputError(f"expected ({n}, C) class probabilities, got "
                             f"{self.class_probs.shape}", field="class_probs")
        for name in ("centers", "occupancy", "class_probs"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise InputError("contains NaN or infinite values", field=name)

    def __len__(self) -> int:
        return len(self.centers)

    @property
    def labels(self) -> np.ndarray:
        """Most likely class per voxel (eq. 20)."""
        return np.argmax(self.class_probs, axis=1)

    def transformed(self, T: np.ndarray) -> VoxelMapArrays:
        return VoxelMapArrays(transform_points(T, self.centers), self.occupancy, self.class_probs)


@dataclass
class FusionStats:
    """What one pairwise fusion did; ``pairs`` are (global index, incoming index) fused."""

    matched: int
    added: int
    duplicates: int
    T_correction: np.ndarray
    pairs: np.ndarray = field(repr=False)
    label_changed: int = 0


def _logit(p: np.ndarray, eps: float) -> np.ndarray:
    p = np.clip(p, eps, 1.0 - eps)
    return np.log(p) - np.log1p(-p)


def fuse_occupancy(p_a: np.ndarray, p_b: np.ndarray, prior: float = 0.5,
                   eps: float = 1e-3) -> np.ndarray:
    """Eq. (18): odds(fused) = odds(a) * odds(b) / odds(prior)."""
    l = _logit(p_a, eps) + _logit(p_b, eps) - _logit(np.float32(prior), eps)
    return (1.0 / (1.0 + np.exp(-l))).astype(np.float32)


def fuse_class_probs(q_a: np.ndarray, q_b: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """Eq. (19) per class with prior 1/C, then renormalised over the classes."""
    C = q_a.shape[1]
    l = _logit(q_a, eps) + _logit(q_b, eps) - _logit(np.float32(1.0 / C), eps)
    p = 1.0 / (1.0 + np.exp(-l))
    return (p / p.sum(axis=1, keepdims=True)).astype(np.float32)


class EMVoxelFusion:
    """EM voxel association and Bayesian fusion; see the module docstring."""

    def __init__(self, *, radius: float = 0.3, sigma_pos: float = 0.1, sigma_occ: float = 0.3,
                 label_penalty: float = 1.0, iterations: int = 3, k: int = 4,
                 sample: int = 50_000, workers: int = 2, seed: int = 0) -> None:
        self.radius, self.sigma_pos, self.sigma_occ = radius, sigma_pos, sigma_occ
        self.label_penalty, self.iterations, self.k = label_penalty, iterations, k
        self.sample, self.workers, self.seed = sample, workers, seed

    @classmethod
    def from_config(cls, cfg) -> EMVoxelFusion:
        """From a :class:`mapweave.config.FusionConfig`."""
        return cls(radius=cfg.em_radius_m, sigma_pos=cfg.em_sigma_m, sigma_occ=cfg.em_sigma_occ,
                   label_penalty=cfg.em_label_penalty, iterations=cfg.em_iterations,
                   seed=cfg.seed)

    def fuse_sequence(self, maps: list[tuple[VoxelMapArrays, np.ndarray]]
                      ) -> tuple[VoxelMapArrays, list[FusionStats]]:
        """Eq. (10): start from the first map and fuse the others one by one in this order."""
        if not maps:
            raise InputError("no maps to fuse", field="maps")
        first, T0 = maps[0]
        fused, stats = first.transformed(T0), []
        for m, T in maps[1:]:
            fused, s = self.fuse(fused, m, T)
            stats.append(s)
        return fused, stats

    def fuse(self, global_map: VoxelMapArrays, incoming: VoxelMapArrays,
             T_global_incoming: np.ndarray) -> tuple[VoxelMapArrays, FusionStats]:
        """Fuse ``incoming`` (in its own frame) into ``global_map``; returns the new map."""
        if global_map.class_probs.shape[1] != incoming.class_probs.shape[1]:
            raise InputError(f"class counts differ: {global_map.class_probs.shape[1]} vs "
                             f"{incoming.class_probs.shape[1]}", field="class_probs")
        tree = cKDTree(global_map.centers)
        g_labels, in_labels = global_map.labels, incoming.labels
        T = np.asarray(T_global_incoming, dtype=np.float64)
        T_corr = self._refine_alignment(tree, global_map, g_labels, incoming, in_labels, T)
        T = T_corr @ T
        centers = transform_points(T, incoming.centers)
        cost, idx = self._e_step(tree, global_map, g_labels, centers, incoming, in_labels)
        return self._m_step(global_map, incoming, centers, cost[:, 0], idx[:, 0], T_corr)

    def _e_step(self, tree, gmap, g_labels, centers, inc, in_labels, subset=None):
        """Candidate global voxels (n, k) and their descriptor cost D (inf where none)."""
        sel = slice(None) if subset is None else subset
        dist, idx = tree.query(centers, k=self.k, distance_upper_bound=self.radius,
                               workers=self.workers)
        dist, idx = dist.reshape(len(centers), -1), idx.reshape(len(centers), -1)
        valid = idx < len(gmap)
        safe = np.where(valid, idx, 0)
        dv = gmap.occupancy[safe] - inc.occupancy[sel][:, None]
        mismatch = g_labels[safe] != in_labels[sel][:, None]
        cost = ((dist / self.sigma_pos) ** 2 + (dv / self.sigma_occ) ** 2
                + self.label_penalty * mismatch)
        cost = np.where(valid, cost, np.inf)
        order = np.argsort(cost, axis=1)
        return np.take_along_axis(cost, order, 1), np.take_along_axis(safe, order, 1)

    def _refine_alignment(self, tree, gmap, g_labels, inc, in_labels, T) -> np.ndarray:
        """EM-ICP correction (4x4, global frame) from soft responsibilities on a subsample."""
        T_corr = np.eye(4)
        if self.iterations == 0:
            return T_corr
        rng = np.random.default_rng(self.seed)
        n = len(inc)
        sub = rng.choice(n, self.sample, replace=False) if n > self.sample else np.arange(n)
        d_out = (self.radius / self.sigma_pos) ** 2
        for _ in range(self.iterations):
            c = transform_points(T_corr @ T, inc.centers[sub])
            cost, idx = self._e_step(tree, gmap, g_labels, c, inc, in_labels, sub)
            r = np.exp(-0.5 * cost)
            r = r / (r.sum(axis=1, keepdims=True) + np.exp(-0.5 * d_out))
            w = r.sum(axis=1)
            ok = w > 1e-6
            if ok.sum() < 3:
                break
            target = np.einsum("nk,nki->ni", r[ok], gmap.centers[idx[ok]]) / w[ok, None]
            step, _ = umeyama(c[ok], target, w[ok])
            T_corr = step @ T_corr
            if np.linalg.norm(step[:3, 3]) < 1e-4 and np.allclose(step[:3, :3], np.eye(3), atol=1e-6):
                break
        log.debug("EM alignment correction: %s", T_corr[:3, 3])
        return T_corr

    def _m_step(self, gmap, inc, centers, best_cost, best_idx, T_corr):
        """Hard association from the E-step, eq. (18)-(20) on the pairs, append the rest."""
        d_out = (self.radius / self.sigma_pos) ** 2
        cand = np.flatnonzero(best_cost < d_out)
        # one incoming voxel per global voxel: the cheapest
        order = cand[np.argsort(best_cost[cand], kind="stable")]
        _, first = np.unique(best_idx[order], return_index=True)
        j = order[first]
        i = best_idx[j]
        duplicates = len(cand) - len(j)
        unmatched = np.setdiff1d(np.arange(len(inc)), cand, assume_unique=True)
        occ = gmap.occupancy.copy()
        probs = gmap.class_probs.copy()
        before = probs[i].argmax(axis=1)
        occ[i] = fuse_occupancy(occ[i], inc.occupancy[j])
        probs[i] = fuse_class_probs(probs[i], inc.class_probs[j])
        fused = VoxelMapArrays(np.concatenate([gmap.centers, centers[unmatched]]),
                               np.concatenate([occ, inc.occupancy[unmatched]]),
                               np.concatenate([probs, inc.class_probs[unmatched]]))
        stats = FusionStats(matched=len(j), added=len(unmatched), duplicates=duplicates,
                            T_correction=T_corr, pairs=np.column_stack([i, j]),
                            label_changed=int(np.sum(before != probs[i].argmax(axis=1))))
        return fused, stats


def label_effects(q_global: np.ndarray, q_incoming: np.ndarray, q_fused: np.ndarray,
                  true_labels: np.ndarray) -> dict[str, int]:
    """Counts over fused pairs (rows aligned) given ground-truth labels (Tables I-II of 004).

    ``corrected``: at least one input had a false label and the fused label is true;
    ``strengthened``: both inputs were true and the fused probability of the true class exceeds
    both inputs'; ``kept_false``: exactly one input was true and the fused label is false;
    ``corrupted``: both inputs were true and the fused label is false.
    """
    la, lb, lf = q_global.argmax(1), q_incoming.argmax(1), q_fused.argmax(1)
    ta, tb, tf = la == true_labels, lb == true_labels, lf == true_labels
    rows = np.arange(len(true_labels))
    p_true = [q[rows, true_labels] for q in (q_global, q_incoming, q_fused)]
    return {
        "pairs": int(len(true_labels)),
        "corrected": int(np.sum(~(ta & tb) & tf)),
        "strengthened": int(np.sum(ta & tb & (p_true[2] > np.maximum(p_true[0], p_true[1])))),
        "kept_false": int(np.sum((ta ^ tb) & ~tf)),
        "corrupted": int(np.sum(ta & tb & ~tf)),
    }
