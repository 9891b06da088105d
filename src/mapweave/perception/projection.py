"""The semantic point cloud of paper 004 eq. (4): LiDAR points labelled from a camera image.

Each point is moved into the camera's optical frame (``T_cam_lidar``), projected with the
intrinsics and distortion (:func:`mapweave.geometry.project_points`), and kept if it lies in
front of the camera (depth >= ``min_depth``) and inside the image. It then takes the class
probabilities of the pixel it falls on (nearest pixel; a probability map at another resolution
than the camera is sampled at the scaled position).

Occlusion: the camera and the LiDAR do not sit at the same place, so a point the LiDAR sees
may be hidden from the camera behind a nearer surface; it must not take that surface's label.
Rule: a z-buffer on a grid of ``cell`` x ``cell`` pixels keeps the nearest depth of the points
falling in each cell; a point is visible if its depth is at most
``d_near * (1 + depth_tolerance) + depth_tolerance_abs``, where ``d_near`` is the minimum of
the z-buffer over the (2 * neighbourhood + 1)^2 cells around the point's cell. Reduced
resolution makes the buffer dense enough for sparse LiDAR returns to cover a foreground
surface; the neighbourhood also drops points just beside a depth edge, where segmentation
labels bleed across the edge anyway. Approximate: a surface seen at a grazing angle spans more
depth per cell than the tolerance, so its far part may be rejected (the relative tolerance
grows with range for this reason).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from mapweave.errors import CalibrationError, InputError
from mapweave.types import CameraModel

log = logging.getLogger(__name__)


@dataclass
class SemanticCloud:
    """Per-point result of :meth:`SemanticProjector.label`.

    ``mask`` (N,) marks labelled points and ``labelled_probabilities`` (M, C) float32 holds
    their rows (M = mask.sum(), in point order; rows sum to one); :attr:`probabilities` is the
    full (N, C) array (uniform rows where unlabelled). ``pixels`` (N, 2) are image coordinates
    (NaN where not projected); ``depth`` (N,) is the depth in the camera frame.
    """

    labelled_probabilities: np.ndarray
    mask: np.ndarray
    pixels: np.ndarray
    depth: np.ndarray

    @property
    def num_classes(self) -> int:
        return self.labelled_probabilities.shape[1]

    @property
    def probabilities(self) -> np.ndarray:
        C = self.num_classes
        out = np.full((len(self.mask), C), 1.0 / C, dtype=np.float32)
        out[self.mask] = self.labelled_probabilities
        return out

    @property
    def labels(self) -> np.ndarray:
        """argmax class per point, -1 where unlabelled."""
        out = np.full(len(self.mask), -1, dtype=np.int32)
        out[self.mask] = self.labelled_probabilities.argmax(axis=1)
        return out


def _check_camera(camera: CameraModel | None) -> CameraModel:
    if camera is None:
        raise CalibrationError("camera frame has no camera model (intrinsics)", field="camera")
    if camera.T_cam_lidar is None:
        raise CalibrationError("camera model has no LiDAR extrinsics", field="T_cam_lidar")
    return camera


def _in_view_bounds(camera: CameraModel, margin: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of normalised coordinates x/z, y/z a little beyond the image (undistorted model).

    Used before distortion: the polynomial of a strongly distorted lens folds far off-axis
    points back into the image, which this guard prevents.
    """
    K = camera.K
    lo = np.array([-K[0, 2] / K[0, 0], -K[1, 2] / K[1, 1]])
    hi = np.array([(camera.width - K[0, 2]) / K[0, 0], (camera.height - K[1, 2]) / K[1, 1]])
    pad = (hi - lo) * margin
    return lo - pad, hi + pad


@numba.njit(cache=True)
def _project_kernel(pts, R, t, K, dist, lo, hi, width, height, min_depth):
    N = len(pts)
    uv = np.full((N, 2), np.nan)
    depth = np.empty(N)
    ok = np.zeros(N, dtype=np.bool_)
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    for i in range(N):
        x0, y0, z0 = np.float64(pts[i, 0]), np.float64(pts[i, 1]), np.float64(pts[i, 2])
        xc = R[0, 0] * x0 + R[0, 1] * y0 + R[0, 2] * z0 + t[0]
        yc = R[1, 0] * x0 + R[1, 1] * y0 + R[1, 2] * z0 + t[1]
        z = R[2, 0] * x0 + R[2, 1] * y0 + R[2, 2] * z0 + t[2]
        depth[i] = z
        if not (z >= min_depth):  # also rejects NaN
            continue
        x, y = xc / z, yc / z
        if not (lo[0] < x < hi[0] and lo[1] < y < hi[1]):
            continue
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        uv[i, 0], uv[i, 1] = u, v
        ok[i] = -0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5
    return uv, depth, ok


def project_to_image(
    points: np.ndarray, camera: CameraModel, min_depth: float = 0.1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (N, 2), depth (N,) and in-view mask (N,) of LiDAR-frame points (N, 3).

    The OpenCV plumb_bob model (k1, k2, p1, p2, k3), as :func:`mapweave.geometry.project_points`,
    fused into one pass.
    """
    camera = _check_camera(camera)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"expected an (N, 3) array, got shape {pts.shape}", field="points")
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float64)
    T = camera.T_cam_lidar
    dist = np.zeros(5)
    dist[: min(5, len(camera.dist))] = camera.dist[:5]
    lo, hi = _in_view_bounds(camera)
    return _project_kernel(
        np.ascontiguousarray(pts),
        T[:3, :3].copy(),
        T[:3, 3].copy(),
        camera.K,
        dist,
        lo,
        hi,
        camera.width,
        camera.height,
        min_depth,
    )


@numba.njit(cache=True)
def _visible_kernel(uv, depth, idx, gh, gw, cell, nb, rel_tol, abs_tol):
    zbuf = np.full(gh * gw, np.inf)
    flat = np.empty(len(idx), dtype=np.int64)
    for j in range(len(idx)):
        i = idx[j]
        cu = int(np.floor(uv[i, 0] + 0.5)) // cell + nb
        cv = int(np.floor(uv[i, 1] + 0.5)) // cell + nb
        flat[j] = cv * gw + cu
        zbuf[flat[j]] = min(zbuf[flat[j]], depth[i])
    vis = np.zeros(len(idx), dtype=np.bool_)
    for j in range(len(idx)):
        near = np.inf
        for dv in range(-nb, nb + 1):
            for du in range(-nb, nb + 1):
                near = min(near, zbuf[flat[j] + dv * gw + du])
        vis[j] = depth[idx[j]] <= near * (1.0 + rel_tol) + abs_tol
    return vis


def visible_mask(
    uv: np.ndarray,
    depth: np.ndarray,
    candidates: np.ndarray,
    shape: tuple[int, int],
    *,
    cell: int = 4,
    neighbourhood: int = 1,
    rel_tol: float = 0.05,
    abs_tol: float = 0.2,
) -> np.ndarray:
    """Points of ``candidates`` not occluded by a nearer point (the z-buffer rule above)."""
    idx = np.flatnonzero(candidates)
    out = np.zeros(len(depth), dtype=bool)
    if len(idx):
        nb = int(neighbourhood)
        gh, gw = -(-shape[0] // cell) + 2 * nb, -(-shape[1] // cell) + 2 * nb
        out[idx] = _visible_kernel(uv, depth, idx, gh, gw, int(cell), nb, rel_tol, abs_tol)
    return out


class SemanticProjector:
    """Labels LiDAR points from a segmentation probability map (eq. (4), occlusion-aware)."""

    def __init__(
        self,
        *,
        zbuffer_cell: int = 4,
        zbuffer_neighbourhood: int = 1,
        depth_tolerance: float = 0.05,
        depth_tolerance_abs: float = 0.2,
        min_depth: float = 0.1,
    ):
        if zbuffer_cell < 1 or zbuffer_neighbourhood < 0 or min_depth <= 0:
            raise InputError(
                "zbuffer_cell >= 1, zbuffer_neighbourhood >= 0 and min_depth > 0 required",
                field="projection",
            )
        self.cell, self.neighbourhood = int(zbuffer_cell), int(zbuffer_neighbourhood)
        self.rel_tol, self.abs_tol = float(depth_tolerance), float(depth_tolerance_abs)
        self.min_depth = float(min_depth)

    @classmethod
    def from_config(cls, cfg) -> SemanticProjector:
        """From a ProjectionConfig, a MappingConfig or a MapweaveConfig."""
        section = getattr(getattr(cfg, "mapping", cfg), "projection", cfg)
        return cls(**section.model_dump())

    def label(self, points: np.ndarray, camera: CameraModel, prob_map: np.ndarray) -> SemanticCloud:
        """The semantic point cloud of LiDAR points (N, 3) given an (H, W, C) probability map."""
        pm = np.asarray(prob_map)
        if pm.ndim != 3 or pm.shape[2] < 1:
            raise InputError(
                f"expected an (H, W, C) probability map, got shape {pm.shape}", field="prob_map"
            )
        uv, depth, in_view = project_to_image(points, camera, self.min_depth)
        vis = visible_mask(
            uv,
            depth,
            in_view,
            (camera.height, camera.width),
            cell=self.cell,
            neighbourhood=self.neighbourhood,
            rel_tol=self.rel_tol,
            abs_tol=self.abs_tol,
        )
        H, W, C = pm.shape
        idx = np.flatnonzero(vis)
        col = np.clip(np.floor((uv[idx, 0] + 0.5) * (W / camera.width)).astype(np.int64), 0, W - 1)
        row = np.clip(np.floor((uv[idx, 1] + 0.5) * (H / camera.height)).astype(np.int64), 0, H - 1)
        p = pm[row, col].astype(np.float32)
        s = p.sum(axis=1, keepdims=True)
        good = np.isfinite(s[:, 0]) & (s[:, 0] > 0) & np.all(p >= 0, axis=1)
        if not good.all():
            log.warning(
                "%d projected points fell on pixels with invalid probabilities; left unlabelled",
                int((~good).sum()),
            )
        mask = np.zeros(len(depth), dtype=bool)
        mask[idx[good]] = True
        return SemanticCloud((p[good] / s[good]).astype(np.float32), mask, uv, depth)
