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
differ slightly from PCL's (hypotheses are drawn from a per-point seeded generator, so results
do not depend on threads). Neighbours are found on a uniform grid of ``radius``-sized cubes (the
27 cubes around a point hold all points within ``radius``), and everything per point runs in one
numba kernel over all cores (compiled on first use, cached on disk); no pair list is stored.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from mapweave.errors import InputError
from mapweave.eval import check_number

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
        return {
            k: getattr(self, k)
            for k in ("mme", "mpv", "points", "solitary", "degenerate", "radius", "voxel")
        }


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroid of the points in each occupied cubic voxel of edge ``voxel`` (PCL VoxelGrid)."""
    check_number(voxel, "voxels", gt=0)
    pts = np.asarray(points, dtype=np.float64)
    keys = _cells(pts, voxel)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.stack([np.bincount(inverse, weights=pts[:, k]) for k in range(3)], axis=1)
    return out / counts[:, None]


def _xorshift(state):
    state ^= (state << np.uint64(13)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    state ^= state >> np.uint64(7)
    state ^= (state << np.uint64(17)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return state


def _plane_distance(off, r, nrm, anc):
    """Signed distance of row ``r`` of ``off`` from the plane through ``anc``, normal ``nrm``."""
    return (
        (off[r, 0] - anc[0]) * nrm[0]
        + (off[r, 1] - anc[1]) * nrm[1]
        + (off[r, 2] - anc[2]) * nrm[2]
    )


def _plane_fit(off, thr, nrm, anc, use_all):
    """Mean and covariance eigen-decomposition of the rows within ``thr`` of a plane (or all)."""
    n = off.shape[0]
    sx = sy = sz = 0.0
    cnt = 0
    for r in range(n):
        if use_all or abs(_plane_distance(off, r, nrm, anc)) <= thr:
            sx += off[r, 0]
            sy += off[r, 1]
            sz += off[r, 2]
            cnt += 1
    mu = np.array([sx / cnt, sy / cnt, sz / cnt])
    cov = np.zeros((3, 3))
    for r in range(n):
        if use_all or abs(_plane_distance(off, r, nrm, anc)) <= thr:
            dx, dy, dz = off[r, 0] - mu[0], off[r, 1] - mu[1], off[r, 2] - mu[2]
            cov[0, 0] += dx * dx
            cov[0, 1] += dx * dy
            cov[0, 2] += dx * dz
            cov[1, 1] += dy * dy
            cov[1, 2] += dy * dz
            cov[2, 2] += dz * dz
    cov[1, 0], cov[2, 0], cov[2, 1] = cov[0, 1], cov[0, 2], cov[1, 2]
    evals, evecs = np.linalg.eigh(cov / cnt)
    return mu, np.ascontiguousarray(evecs[:, 0]), evals


def _inliers(off, nrm, anc, thr):
    cnt = 0
    for r in range(off.shape[0]):
        if abs(_plane_distance(off, r, nrm, anc)) <= thr:
            cnt += 1
    return cnt


def _point_scores(off, thr, hypotheses, state, reference):
    """Entropy and plane variance of one neighbourhood (offsets from the query point)."""
    n = off.shape[0]
    zero = np.zeros(3)
    mu, normal0, evals = _plane_fit(off, 0.0, zero, zero, True)
    det = 1.0
    for e in evals:
        det *= max(e, 0.0) * TWO_PI_E
    ent = 0.5 * np.log(det) if det > 0 else -np.inf
    best, best_n, best_a = -1, normal0, mu
    for h in range(hypotheses):
        if h == 0:
            nrm, anc = normal0, mu
        else:
            state = _xorshift(state)
            i0 = np.int64(state % np.uint64(n))
            state = _xorshift(state)
            i1 = np.int64(state % np.uint64(n))
            state = _xorshift(state)
            i2 = np.int64(state % np.uint64(n))
            anc = off[i0].copy()
            nrm = np.cross(off[i1] - anc, off[i2] - anc)
            length = np.sqrt(nrm[0] ** 2 + nrm[1] ** 2 + nrm[2] ** 2)
            if length < 1e-12:
                continue
            nrm = nrm / length
        cnt = _inliers(off, nrm, anc, thr)
        if cnt > best:
            best, best_n, best_a = cnt, nrm, anc
    if best < 3:
        return ent, np.nan, state
    centre, normal, _ = _plane_fit(off, thr, best_n, best_a, False)
    dist = np.empty(n)
    for r in range(n):
        dist[r] = abs(_plane_distance(off, r, normal, centre))
    dist.sort()
    q = n // 4
    if reference:
        return ent, dist[3 * q :].sum() / max(q, 1), state
    k = n - (n + 3) // 4  # keep the ceil(n / 4) largest
    return ent, dist[k:].mean(), state


def _scores_loop(
    pts, code, cell_key, dims, ids, radius, thr, hypotheses, seed, min_neighbors, reference
):
    """Per point: neighbours from the 27 grid cells around it, then its two scores."""
    n_pts = pts.shape[0]
    r2 = radius * radius
    nbrs = np.zeros(n_pts, dtype=np.int64)
    ent = np.full(n_pts, np.nan)
    pv = np.full(n_pts, np.nan)
    for k in numba.prange(n_pts):
        lo = np.empty(27, dtype=np.int64)
        hi = np.empty(27, dtype=np.int64)
        total = 0
        c = 0
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    kx, ky, kz = cell_key[k, 0] + dx, cell_key[k, 1] + dy, cell_key[k, 2] + dz
                    if (
                        kx < 0
                        or ky < 0
                        or kz < 0
                        or kx >= dims[0]
                        or ky >= dims[1]
                        or kz >= dims[2]
                    ):
                        lo[c] = hi[c] = 0
                    else:
                        key = (kx * dims[1] + ky) * dims[2] + kz
                        lo[c] = np.searchsorted(code, key, side="left")
                        hi[c] = np.searchsorted(code, key, side="right")
                    total += hi[c] - lo[c]
                    c += 1
        off = np.empty((total, 3))
        m = 0
        for c in range(27):
            for q in range(lo[c], hi[c]):
                d0 = pts[q, 0] - pts[k, 0]
                d1 = pts[q, 1] - pts[k, 1]
                d2 = pts[q, 2] - pts[k, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= r2:
                    off[m, 0], off[m, 1], off[m, 2] = d0, d1, d2
                    m += 1
        nbrs[k] = m - 1
        if m - 1 < min_neighbors:
            continue
        state = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(ids[k] + 1)
        e, v, _ = _point_scores(off[:m], thr, hypotheses, _xorshift(state), reference)
        ent[k] = e
        pv[k] = v
    return nbrs, ent, pv


_KERNELS: dict[str, object] = {}


def _kernel():
    """Compile the per-point loop with numba once per process (cached on disk by numba)."""
    if not _KERNELS:
        jit = numba.njit(cache=True)
        g = globals()
        for name in ("_xorshift", "_plane_distance", "_plane_fit", "_inliers", "_point_scores"):
            g[name] = jit(g[name])
        _KERNELS["loop"] = numba.njit(cache=True, parallel=True)(_scores_loop)
    return _KERNELS["loop"]


def _cells(pts: np.ndarray, cell: float) -> np.ndarray:
    """(N, 3) int64 indices of the ``cell``-sized cubes of finite points; InputError when the
    indices would overflow (coordinates of 1e30 m, or a tiny cell over a wide cloud)."""
    if len(pts) and np.abs(pts).max() / cell > 2.0**52:
        raise InputError(
            f"coordinates up to {np.abs(pts).max():g} m are too large for {cell:g} m cells",
            field="points",
        )
    return np.floor(pts / cell).astype(np.int64)


def _grid(pts: np.ndarray, cell: float):
    """Points sorted by the linear index of their ``cell``-sized grid cube (stable)."""
    keys = _cells(pts, cell)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) > 2.0**62:
        raise InputError(f"cloud spans too many {cell} m cells ({dims.tolist()})", field="points")
    code = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    order = np.argsort(code, kind="stable")
    return order, np.ascontiguousarray(code[order]), np.ascontiguousarray(keys[order]), dims


def map_quality(
    points: np.ndarray,
    *,
    radius: float = 0.3,
    min_neighbors: int = 15,
    solitary: str = "skip",
    plane_threshold: float = 0.01,
    hypotheses: int = 8,
    seed: int = 0,
    keep_per_point: bool = False,
) -> MapQuality:
    """MME and MPV of an (N, 3) cloud (see the module docstring for the exact definitions)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(
            f"expected a non-empty (N, 3) point array, got shape {pts.shape}", field="points"
        )
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts).all(axis=1)).sum())
        raise InputError(f"{bad} of {len(pts)} points are NaN or infinite", field="points")
    if solitary not in ("skip", "reference"):
        raise InputError(f"solitary must be 'skip' or 'reference', got {solitary!r}")
    check_number(radius, "radius", gt=0)
    n = len(pts)
    ids, code, cell_key, dims = _grid(pts, radius)  # cell = radius: neighbours in 27 cells
    sorted_pts = np.ascontiguousarray(pts[ids])
    nb, en, pl = _kernel()(
        sorted_pts,
        code,
        cell_key,
        dims,
        ids,
        radius,
        plane_threshold,
        hypotheses,
        seed,
        min_neighbors,
        solitary == "reference",
    )
    nbrs, ent, pv = (np.empty_like(a) for a in (nb, en, pl))
    nbrs[ids], ent[ids], pv[ids] = nb, en, pl  # back to input order
    lonely = nbrs < min_neighbors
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
        log.warning(
            "%d of %d points have fewer than %d neighbours within %.2f m; consider a larger radius",
            n_lonely,
            n,
            min_neighbors,
            radius,
        )
    return MapQuality(
        mme,
        mpv,
        n,
        n_lonely,
        degenerate,
        radius,
        entropy=ent if keep_per_point else None,
        plane_variance=pv if keep_per_point else None,
    )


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
