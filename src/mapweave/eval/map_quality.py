"""Map quality without ground truth: Mean Map Entropy and Mean Plane Variance.

Razlaw, Droeschel, Holz, Behnke, "Evaluation of registration methods for sparse 3D laser
scans", ECMR 2015. For every point q_k of a map, take its neighbours within ``radius`` (the point
itself included, as a radius search returns it):

* entropy ``h(q_k) = 1/2 ln |2 pi e Sigma(q_k)|`` with Sigma the neighbours' covariance
  (normalised by n, as PCL's ``computeCovarianceMatrixNormalized``); MME is the mean of h.
* plane variance ``v(q_k)``: a robust plane fit of the neighbourhood (RANSAC with inlier
  threshold ``plane_threshold``, then a least-squares refit on the inliers), and the mean of the
  largest quarter (the ceil(n/4) largest) of the point-to-plane distances; MPV is the mean of v.

Solitary points (fewer than ``min_neighbors`` = 15 neighbours besides themselves, the reference
tool's ``numberOfNeighbors > minNeighbors`` test) are handled by ``solitary``:

* ``"skip"`` (default): left out of both means (and counted in ``MapQuality.solitary``).
* ``"reference"``: what the reference tool (Droeschel & Razlaw's ``mean_map_entropy`` with
  ``punishSolitaryPoints``) computes: both sums are divided by *all* points, a solitary point
  adds nothing to the entropy sum and ``radius`` to the plane-variance sum, and the top-quarter
  sum is divided by floor(n/4) rather than by its element count.

A neighbourhood whose covariance is singular (an exactly flat or collinear patch) has entropy
-inf; such points are left out of MME (counted in ``degenerate``), as the reference does.
Approximation: RANSAC here draws ``hypotheses`` samples per point (the least-squares plane being
one of them) instead of PCL's adaptive number, so on very noisy patches the chosen plane can
differ slightly from PCL's. The computation is vectorised over neighbour pairs (cKDTree, then
``np.bincount`` sums), in chunks of points to bound memory.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mapweave.errors import InputError

log = logging.getLogger(__name__)

TWO_PI_E = 2.0 * np.pi * np.e


@dataclass
class MapQuality:
    """MME / MPV of one cloud, with how many points each mean used."""

    mme: float
    mpv: float
    points: int
    solitary: int
    degenerate: int
    radius: float
    voxel: float | None = None
    entropy: np.ndarray | None = None  # per point (NaN where not computed)
    plane_variance: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("mme", "mpv", "points", "solitary", "degenerate",
                                               "radius", "voxel")}


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroid of the points in each occupied cubic voxel of edge ``voxel`` (PCL VoxelGrid)."""
    if voxel <= 0:
        raise InputError(f"voxel size must be positive, got {voxel}", field="voxel")
    pts = np.asarray(points, dtype=np.float64)
    keys = np.floor(pts / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.stack([np.bincount(inverse, weights=pts[:, k]) for k in range(3)], axis=1)
    return out / counts[:, None]


def _moments(i, off, m, w=None):
    """Per-point count, mean and covariance of neighbour offsets (weights w optional)."""
    n = np.bincount(i, weights=w, minlength=m)
    s1 = np.stack([np.bincount(i, weights=off[:, a] if w is None else off[:, a] * w, minlength=m)
                   for a in range(3)], axis=1)
    s2 = np.empty((m, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            prod = off[:, a] * off[:, b]
            s2[:, a, b] = s2[:, b, a] = np.bincount(i, weights=prod if w is None else prod * w,
                                                    minlength=m)
    safe = np.maximum(n, 1e-300)[:, None]
    mu = s1 / safe
    cov = s2 / safe[:, :, None] - mu[:, :, None] * mu[:, None, :]
    return n, mu, cov


def _plane_distance(i, offs, normal, anchor):
    """|distance| of every pair's offset to its point's plane (1-D gathers: faster than 2-D)."""
    c = np.einsum("ij,ij->i", anchor, normal)
    d = offs[0] * normal[:, 0][i]
    d += offs[1] * normal[:, 1][i]
    d += offs[2] * normal[:, 2][i]
    d -= c[i]
    return np.abs(d, out=d)


def _ransac_plane(i, off, start, count, mu, normal0, thr, hypotheses, rng):
    """Best-of-H plane per point (hypothesis 0: the least-squares plane) by inlier count."""
    m = len(count)
    normals = np.empty((hypotheses, m, 3))
    anchors = np.empty((hypotheses, m, 3))
    normals[0], anchors[0] = normal0, mu
    for h in range(1, hypotheses):
        pick = start[:, None] + (rng.random((m, 3)) * count[:, None]).astype(np.int64)
        a, b, c = off[pick[:, 0]], off[pick[:, 1]], off[pick[:, 2]]
        nrm = np.cross(b - a, c - a)
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        normals[h] = np.where(length > 1e-12, nrm / np.maximum(length, 1e-300), normal0)
        anchors[h] = np.where(length > 1e-12, a, mu)
    best_n = np.zeros(m, dtype=np.int64) - 1
    best_h = np.zeros(m, dtype=np.int64)
    offs = [np.ascontiguousarray(off[:, a]) for a in range(3)]
    for h in range(hypotheses):
        d = _plane_distance(i, offs, normals[h], anchors[h])
        n_in = np.bincount(i, weights=(d <= thr).astype(np.float64), minlength=m).astype(np.int64)
        better = n_in > best_n
        best_n[better], best_h[better] = n_in[better], h
    rows = np.arange(m)
    return normals[best_h, rows], anchors[best_h, rows], best_n


def _top_quarter_mean(i, dist, start, count, reference: bool):
    """Mean of the largest quarter of ``dist`` within each point's group of pairs."""
    scale = dist.max(initial=0.0) * (1 + 1e-9) + 1e-12
    order = np.argsort(i + dist / scale, kind="stable")
    ds = dist[order]
    rank = np.arange(len(ds)) - start[i[order]]  # ascending rank inside the group
    n = count[i[order]]
    if reference:
        q = count // 4
        keep = rank >= 3 * (n // 4)
        sums = np.bincount(i[order], weights=np.where(keep, ds, 0.0), minlength=len(count))
        return sums / np.maximum(q, 1)
    k = -(-count // 4)  # ceil(n / 4)
    keep = rank >= n - k[i[order]]
    sums = np.bincount(i[order], weights=np.where(keep, ds, 0.0), minlength=len(count))
    return sums / np.maximum(k, 1)


def _chunk_scores(tree, pts, lo, hi, radius, thr, hypotheses, rng, reference):
    pairs = cKDTree(pts[lo:hi]).sparse_distance_matrix(tree, radius, output_type="ndarray")
    order = np.argsort(pairs["i"], kind="stable")
    i, j = pairs["i"][order], pairs["j"][order]
    m = hi - lo
    off = pts[j] - pts[lo + i]
    count = np.bincount(i, minlength=m)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    _, mu, cov = _moments(i, off, m)
    evals, evecs = np.linalg.eigh(cov)
    with np.errstate(divide="ignore", invalid="ignore"):
        det = np.prod(np.clip(evals, 0.0, None) * TWO_PI_E, axis=1)
        entropy = np.where(det > 0, 0.5 * np.log(det), -np.inf)
    normal, anchor, n_in = _ransac_plane(i, off, start, count, mu, evecs[:, :, 0], thr,
                                         hypotheses, rng)
    offs = [np.ascontiguousarray(off[:, a]) for a in range(3)]
    inlier = _plane_distance(i, offs, normal, anchor) <= thr
    n_w, mu_w, cov_w = _moments(i, off, m, inlier.astype(np.float64))
    ok = n_w >= 3
    refit = np.linalg.eigh(np.where(ok[:, None, None], cov_w, cov))[1][:, :, 0]
    centre = np.where(ok[:, None], mu_w, mu)
    dist = _plane_distance(i, offs, refit, centre)
    pv = _top_quarter_mean(i, dist, start, count, reference)
    pv[n_in < 3] = np.nan  # no plane with 3 inliers: the reference's "could not fit"
    return count - 1, entropy, pv


def map_quality(
    points: np.ndarray,
    *,
    radius: float = 0.3,
    min_neighbors: int = 15,
    solitary: str = "skip",
    plane_threshold: float = 0.01,
    hypotheses: int = 8,
    chunk: int = 20000,
    seed: int = 0,
    keep_per_point: bool = False,
) -> MapQuality:
    """MME and MPV of an (N, 3) cloud (see the module docstring for the exact definitions)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f"expected a non-empty (N, 3) point array, got shape {pts.shape}",
                         field="points")
    if solitary not in ("skip", "reference"):
        raise InputError(f"solitary must be 'skip' or 'reference', got {solitary!r}")
    if radius <= 0:
        raise InputError(f"radius must be positive, got {radius}", field="radius")
    rng = np.random.default_rng(seed)
    tree = cKDTree(pts)
    n = len(pts)
    nbrs = np.empty(n, dtype=np.int64)
    ent = np.empty(n)
    pv = np.empty(n)
    for lo in range(0, n, chunk):
        hi = min(lo + chunk, n)
        nbrs[lo:hi], ent[lo:hi], pv[lo:hi] = _chunk_scores(
            tree, pts, lo, hi, radius, plane_threshold, hypotheses, rng, solitary == "reference")
    lonely = nbrs < min_neighbors
    ent[lonely], pv[lonely] = np.nan, np.nan
    finite = np.isfinite(ent)
    degenerate = int(np.count_nonzero(~lonely & ~finite))
    if solitary == "reference":
        mme = float(ent[finite].sum() / n)
        mpv = float((np.nansum(pv) + radius * np.count_nonzero(np.isnan(pv))) / n)
    else:
        mme = float(ent[finite].mean()) if finite.any() else float("nan")
        mpv = float(np.nanmean(pv)) if np.isfinite(pv).any() else float("nan")
    n_lonely = int(lonely.sum())
    if n_lonely > n // 2:
        log.warning("%d of %d points have fewer than %d neighbours within %.2f m; consider a "
                    "larger radius", n_lonely, n, min_neighbors, radius)
    return MapQuality(mme, mpv, n, n_lonely, degenerate, radius,
                      entropy=ent if keep_per_point else None,
                      plane_variance=pv if keep_per_point else None)


def map_quality_table(
    points: np.ndarray,
    voxels: Sequence[float] = (0.2, 0.4, 0.6),
    *,
    radius: float | None = None,
    radius_factor: float = 2.5,
    **kwargs,
) -> list[MapQuality]:
    """MME/MPV after voxelising at each size (paper 003, Table 3).

    Paper 003 does not give its search radius. A fixed 0.3 m leaves each point of a 0.2 m voxel
    grid at most 8 planar neighbours (all solitary), so unless ``radius`` is given the radius
    grows with the voxel: ``max(0.3, radius_factor * voxel)``.
    """
    out = []
    for v in voxels:
        r = radius if radius is not None else max(0.3, radius_factor * v)
        q = map_quality(voxel_downsample(points, v), radius=r, **kwargs)
        q.voxel = float(v)
        out.append(q)
    return out
