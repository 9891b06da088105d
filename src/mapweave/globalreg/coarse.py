"""Coarse rigid alignment of two clouds from features alone (no initial guess).

:func:`fpfh_ransac` on two clouds already downsampled to ``voxel``:

1. FPFH features (radius 5 voxels, :func:`mapweave.globalreg.fpfh.compute_fpfh`);
2. putative correspondences by mutual nearest neighbours in feature space;
3. TEASER-style pruning: the greedy maximum clique of pairwise-distance-consistent
   correspondences (rigid motions preserve distances, whatever the rotation);
4. RANSAC + weighted Umeyama on the survivors (inlier distance 1.5 voxels).

The result is coarse (about a voxel); callers refine it (GICP in fusion, VGICP against the
local map in the odometry's recovery) and decide acceptance with their own fitness test.
"""

from __future__ import annotations

import numpy as np

from mapweave.globalreg.fpfh import compute_fpfh
from mapweave.globalreg.robust import consistent_subset, ransac_rigid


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


def fpfh_ransac(
    src: np.ndarray,
    tgt: np.ndarray,
    voxel: float,
    *,
    iterations: int = 500,
    max_correspondences: int = 2500,
    seed: int = 0,
) -> tuple[np.ndarray | None, dict]:
    """Coarse ``T_tgt_src`` of two downsampled clouds (None when no consistent set is found)
    and what each step kept (keypoints, matches, consistent, ransac_inliers)."""
    radius = 5.0 * voxel
    fs, ft = compute_fpfh(src, radius), compute_fpfh(tgt, radius)
    i, j = mutual_matches(fs, ft)
    info = {"src_keypoints": len(src), "tgt_keypoints": len(tgt), "matches": len(i)}
    if len(i) > max_correspondences:
        keep = np.random.default_rng(seed).choice(len(i), max_correspondences, replace=False)
        i, j = i[keep], j[keep]
    P, Q = src[i], tgt[j]
    sel = consistent_subset(P, Q, epsilon=1.5 * voxel)
    info["consistent"] = len(sel)
    rng = np.random.default_rng(seed)
    T, inl = ransac_rigid(P[sel], Q[sel], np.ones(len(sel)), 1.5 * voxel, iterations, rng)
    info["ransac_inliers"] = int(inl.sum())
    return T, info
