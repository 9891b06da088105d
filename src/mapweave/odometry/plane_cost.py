"""Point-to-plane registration cost on small_gicp's voxel map (``registration_cost="plane"``).

small_gicp regularises every point covariance to ``V diag(eps, 1, 1) V^T`` (``eps = 1e-3``,
normal first) and weights a residual by ``(C_voxel + R C_point R^T)^-1``: a point on a plane
"knows" its position within the plane to about 1.4 m, and a point whose normal is tilted from
its voxel's by noise loses most of its weight along the normal. FAST-LIO2's point-to-plane
residual has neither effect.

:func:`linearize` evaluates point-to-plane on the same map (each source point against the voxel
it falls in, within ``max_correspondence`` of the voxel mean, as small_gicp's VGICP associates):
residual ``r = mean_voxel - T p`` weighted by ``M = n n^T / (n^T C_voxel n + eps) + (I - n n^T)
/ (2 tangent_variance)``, ``n`` the voxel's normal (dominant direction of the mean of its points'
normal projectors, which small_gicp's averaged covariance ``I - (1 - eps) mean(n_i n_i^T)``
holds); the normal weight is ``1 / (2 eps)`` for a clean plane and falls for edge and corner
voxels. Approximations: the source point's covariance is not used (as in FAST-LIO2); an edge
voxel gets its dominant plane's normal.

Measured (one shared 2-core machine, ``registration_cost`` gicp -> plane): simulated urban
canyon, 40 s per agent, LIO ATE uav0 (8-10 m, no ground in range) 0.052 -> 0.020 m, uav1
0.011 -> 0.006 m, uav2 0.015 -> 0.008 m; but 4 s runs 1-2 mm -> 2-8 mm, the analytic hall
1.4 -> 2.7 mm, and the three SemanticKITTI scans 8/21 mm -> 23/36 mm frame-to-frame: GICP's
in-plane terms are low-noise and nearly unbiased frame to frame and only drift over long
stretches. Hence GICP stays the default. Neither cost makes height observable where no surface
normal has a vertical component: at 8-10 m in the canyon the registration's converged z
depends on where it starts (tens of centimetres, either cost), and the IMU alone drifts ~1 m
in 30 s there; :mod:`mapweave.odometry.degeneracy` flags those frames. (Also tried, not kept:
GICP with only its degenerate translation directions taken from this cost -- uav0 ATE 0.061 m;
GICP with the in-plane variance raised affinely to 1000 m^2 -- better on uav0, worse on uav1
and uav2; dropping the LiDAR's information along the degenerate direction (LOAM-style
solution remapping) -- uav0 0.32 m, the IMU cannot hold z alone.)
"""

from __future__ import annotations

import numba
import numpy as np

EPS = 1e-3  # small_gicp's normal-direction eigenvalue (PLANE regularisation)
_OFF = 1 << 20  # voxel coordinates offset to pack three 21-bit fields


def voxel_keys(coords: np.ndarray) -> np.ndarray:
    """Packed int64 keys of integer voxel coordinates (N, 3)."""
    c = coords.astype(np.int64) + _OFF
    return (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]


class MapSnapshot:
    """A GaussianVoxelMap's voxel means and covariances, sorted by voxel key; voxel normals
    are computed on first use."""

    def __init__(self, voxel_map, leaf: float) -> None:
        means = np.asarray(voxel_map.voxel_points(), dtype=np.float64)[:, :3]
        covs = np.asarray(voxel_map.voxel_covs(), dtype=np.float64).reshape(-1, 4, 4)[:, :3, :3]
        keys = voxel_keys(np.floor(means / leaf))
        order = np.argsort(keys, kind="stable")
        self.leaf = leaf
        self.keys = keys[order]
        self.means = np.ascontiguousarray(means[order])
        self.covs = np.ascontiguousarray(covs[order])
        self.normals = np.zeros_like(self.means)
        self.done = np.zeros(len(keys), dtype=np.bool_)


def cloud_points(cloud) -> np.ndarray:
    """Points (N, 3) of a small_gicp PointCloud."""
    return np.ascontiguousarray(np.asarray(cloud.points(), dtype=np.float64)[:, :3])


def linearize(
    snap: MapSnapshot,
    points: np.ndarray,
    T: np.ndarray,
    max_correspondence: float,
    tangent_variance: float = float("inf"),
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """(H (6x6), b (6), error, inliers) of ``0.5 sum r^T M r`` at ``T`` (target <- source),
    in small_gicp's convention: right perturbation ``[phi, rho]`` of ``T``, ``H = J^T M J``,
    ``b = J^T M r``, ``J = dr/d[phi, rho] = [R [p]x, -R]``."""
    return _linearize(
        snap.keys,
        snap.means,
        snap.covs,
        snap.normals,
        snap.done,
        points,
        np.ascontiguousarray(T[:3, :3], dtype=np.float64),
        np.ascontiguousarray(T[:3, 3], dtype=np.float64),
        1.0 / snap.leaf,
        max_correspondence**2,
        EPS,
        1.0 / (2.0 * tangent_variance),
    )


@numba.njit(cache=True)
def _voxel_normal(C, n):
    """Dominant eigenvector of ``I - C`` (power iteration from its largest column)."""
    N = np.eye(3) - C
    best = 0
    for u in range(1, 3):
        if N[u, u] > N[best, best]:
            best = u
    for u in range(3):
        n[u] = N[u, best]
    for _ in range(30):
        m0 = N[0, 0] * n[0] + N[0, 1] * n[1] + N[0, 2] * n[2]
        m1 = N[1, 0] * n[0] + N[1, 1] * n[1] + N[1, 2] * n[2]
        m2 = N[2, 0] * n[0] + N[2, 1] * n[1] + N[2, 2] * n[2]
        s = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if s == 0.0:
            break
        n[0], n[1], n[2] = m0 / s, m1 / s, m2 / s


@numba.njit(cache=True)
def _linearize(keys, means, vcovs, normals, done, pts, R, t, inv_leaf, max_sq, eps, w_t):
    H = np.zeros((6, 6))
    b = np.zeros(6)
    err = 0.0
    inliers = 0
    n_keys = len(keys)
    q, r, Mr = np.empty(3), np.empty(3), np.empty(3)
    M = np.empty((3, 3))
    J, MJ = np.empty((3, 6)), np.empty((3, 6))
    for k in range(len(pts)):
        p = pts[k]
        for u in range(3):
            q[u] = R[u, 0] * p[0] + R[u, 1] * p[1] + R[u, 2] * p[2] + t[u]
        c0 = np.int64(np.floor(q[0] * inv_leaf)) + _OFF
        c1 = np.int64(np.floor(q[1] * inv_leaf)) + _OFF
        c2 = np.int64(np.floor(q[2] * inv_leaf)) + _OFF
        key = (c0 << 42) | (c1 << 21) | c2
        j = np.searchsorted(keys, key)
        if j >= n_keys or keys[j] != key:
            continue
        d2 = 0.0
        for u in range(3):
            r[u] = means[j, u] - q[u]
            d2 += r[u] * r[u]
        if d2 > max_sq:
            continue
        if not done[j]:
            _voxel_normal(vcovs[j], normals[j])
            done[j] = True
        n = normals[j]
        # M = n n^T / (n^T C_voxel n + eps) + (I - n n^T) / (2 tau)
        var_n = eps
        for u in range(3):
            for v in range(3):
                var_n += n[u] * vcovs[j, u, v] * n[v]
        w_n = 1.0 / var_n
        for u in range(3):
            for v in range(3):
                M[u, v] = (w_n - w_t) * n[u] * n[v] + (w_t if u == v else 0.0)
        # J = d r / d [phi, rho] = [R [p]x, -R]
        for u in range(3):
            J[u, 0] = R[u, 1] * p[2] - R[u, 2] * p[1]
            J[u, 1] = R[u, 2] * p[0] - R[u, 0] * p[2]
            J[u, 2] = R[u, 0] * p[1] - R[u, 1] * p[0]
            J[u, 3], J[u, 4], J[u, 5] = -R[u, 0], -R[u, 1], -R[u, 2]
        for u in range(3):
            Mr[u] = M[u, 0] * r[0] + M[u, 1] * r[1] + M[u, 2] * r[2]
            for v in range(6):
                MJ[u, v] = M[u, 0] * J[0, v] + M[u, 1] * J[1, v] + M[u, 2] * J[2, v]
        for u in range(6):
            b[u] += J[0, u] * Mr[0] + J[1, u] * Mr[1] + J[2, u] * Mr[2]
            for v in range(u, 6):
                H[u, v] += J[0, u] * MJ[0, v] + J[1, u] * MJ[1, v] + J[2, u] * MJ[2, v]
        err += 0.5 * (r[0] * Mr[0] + r[1] * Mr[1] + r[2] * Mr[2])
        inliers += 1
    for u in range(6):
        for v in range(u):
            H[u, v] = H[v, u]
    return H, b, err, inliers
