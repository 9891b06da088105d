"""Fast Point Feature Histograms (Rusu et al. 2009), vectorised with scipy's cKDTree.

Normals come from the smallest-eigenvalue direction of each point's k-neighbourhood
covariance, oriented towards the sensor origin (a LiDAR-scan assumption; clouds seen from
elsewhere only lose consistency of the sign, which the Darboux-frame choice below tolerates).
Neighbourhoods are the ``max_neighbors`` nearest points inside ``radius`` (a fixed-size kNN
with a radius mask, the approximation that makes everything a dense (N, k) array).
SPFH: for each neighbour pair the PCL rule picks the source point whose normal makes the
smaller angle with the connecting line, then (alpha, phi, theta) are binned into 3 x 11 bins.
FPFH(p) = SPFH(p) + mean_k SPFH(p_k) / ||p - p_k||; rows are scaled to sum to 100 per block.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

BINS = 11


def estimate_normals(points: np.ndarray, tree: cKDTree, k: int = 20) -> np.ndarray:
    """Unit normals (N, 3) from k-NN covariance, pointing towards the origin."""
    k = min(k, len(points))
    _, idx = tree.query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]
    flip = np.einsum("ni,ni->n", normals, -points) < 0
    normals[flip] *= -1
    return normals


def _pair_features(p_s, n_s, p_t, n_t):
    """(alpha, phi, theta) of the Darboux frame for arrays of point pairs (..., 3)."""
    d = p_t - p_s
    dist = np.linalg.norm(d, axis=-1)
    dist = np.where(dist > 0, dist, 1.0)
    d = d / dist[..., None]
    # PCL: use as source the point whose normal is more aligned with the connecting line
    swap = np.abs(np.einsum("...i,...i->...", n_s, d)) < np.abs(np.einsum("...i,...i->...", n_t, d))
    sw = swap[..., None]
    u = np.where(sw, n_t, n_s)
    nt = np.where(sw, n_s, n_t)
    d = np.where(sw, -d, d)
    v = np.cross(d, u)
    v_norm = np.linalg.norm(v, axis=-1, keepdims=True)
    v = v / np.where(v_norm > 1e-12, v_norm, 1.0)
    w = np.cross(u, v)
    alpha = np.einsum("...i,...i->...", v, nt)
    phi = np.einsum("...i,...i->...", u, d)
    theta = np.arctan2(np.einsum("...i,...i->...", w, nt), np.einsum("...i,...i->...", u, nt))
    return alpha, phi, theta


def _histogram(values: np.ndarray, lo: float, hi: float, valid: np.ndarray) -> np.ndarray:
    """Per-row histograms (N, BINS) of ``values`` (N, k) counting only ``valid`` entries."""
    b = np.clip(((values - lo) / (hi - lo) * BINS).astype(np.int64), 0, BINS - 1)
    n = len(values)
    flat = (np.arange(n)[:, None] * BINS + b)[valid]
    return np.bincount(flat, minlength=n * BINS).reshape(n, BINS).astype(np.float64)


def compute_fpfh(
    points: np.ndarray, radius: float, max_neighbors: int = 40, normal_k: int = 20
) -> np.ndarray:
    """FPFH descriptors (N, 33) of ``points`` (N, 3) with feature radius ``radius``."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 4:
        return np.zeros((n, 3 * BINS))
    tree = cKDTree(pts)
    normals = estimate_normals(pts, tree, normal_k)
    k = min(max_neighbors + 1, n)
    dist, idx = tree.query(pts, k=k, distance_upper_bound=radius)
    dist, idx = dist[:, 1:], idx[:, 1:]
    valid = np.isfinite(dist)
    idx = np.where(valid, idx, 0)
    alpha, phi, theta = _pair_features(pts[:, None], normals[:, None], pts[idx], normals[idx])
    spfh = np.concatenate(
        [
            _histogram(alpha, -1, 1, valid),
            _histogram(phi, -1, 1, valid),
            _histogram(theta, -np.pi, np.pi, valid),
        ],
        axis=1,
    )
    cnt = np.maximum(valid.sum(axis=1, keepdims=True), 1)
    spfh /= cnt
    wgt = np.where(valid, 1.0 / np.maximum(np.where(valid, dist, 1.0), 1e-6), 0.0)
    fpfh = spfh + np.einsum("nk,nkj->nj", wgt, spfh[idx]) / cnt
    for b in range(3):
        blk = fpfh[:, b * BINS : (b + 1) * BINS]
        blk *= 100.0 / np.maximum(blk.sum(axis=1, keepdims=True), 1e-12)
    return fpfh
