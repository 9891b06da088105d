"""LiDAR point classes drawn into a camera image: project, drop occluded points, paint.

The reverse direction of :mod:`mapweave.perception.projection` (which labels points from an
image): each LiDAR point with a class (from :class:`~mapweave.perception.point_segmenter.
PointSegmenter`) is moved into the camera's optical frame with ``T_cam_lidar``, projected with
the intrinsics (:func:`~mapweave.perception.projection.project_to_image`) and kept when it lies
in front of the camera, inside the image and is not hidden behind a nearer point (the same
z-buffer rule, :func:`~mapweave.perception.projection.visible_mask`: the LiDAR sees parts of
the scene the camera does not). Kept points are painted as squares of ``2 * radius + 1``
pixels in their class colour, blended with the image by ``alpha``; nearer points are painted
last, so they stay on top where squares overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.perception.projection import project_to_image, visible_mask
from mapweave.types import CameraModel


@dataclass
class ImageOverlay:
    """The painted image (H, W, 3) uint8 and, per drawn point, its pixel, depth and class."""

    image: np.ndarray
    uv: np.ndarray  # (M, 2) float64 pixel positions (x right, y down)
    depth: np.ndarray  # (M,) metres along the optical axis
    ids: np.ndarray  # (M,) class ids
    index: np.ndarray  # (M,) the drawn points' indices in the scan
    in_view: int  # points in front of the camera and inside the image (before occlusion)


def visible_points(
    points: np.ndarray,
    camera: CameraModel,
    *,
    min_depth: float = 0.5,
    occlusion: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(indices, pixels (M, 2), depths (M,), in-view count) of the points the camera sees."""
    uv, depth, ok = project_to_image(points, camera, min_depth=min_depth)
    in_view = int(ok.sum())
    keep = visible_mask(uv, depth, ok, (camera.height, camera.width)) if occlusion else ok
    idx = np.flatnonzero(keep)
    return idx, uv[idx], depth[idx], in_view


def paint_points(
    image: np.ndarray,
    uv: np.ndarray,
    colors: np.ndarray,
    *,
    radius: int = 1,
    alpha: float = 1.0,
) -> np.ndarray:
    """A copy of ``image`` with a square of ``colors[i]`` at each ``uv[i]`` (drawn in order:
    later points cover earlier ones)."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"expected an (H, W, 3) image, got shape {img.shape}", field="image")
    if not 0 <= alpha <= 1 or radius < 0:
        raise InputError(f"alpha in [0, 1] and radius >= 0 (got {alpha}, {radius})")
    H, W = img.shape[:2]
    u = np.floor(np.asarray(uv)[:, 0] + 0.5).astype(np.int64)
    v = np.floor(np.asarray(uv)[:, 1] + 0.5).astype(np.int64)
    col = np.asarray(colors, np.float32).reshape(-1, 3)
    owner = np.full(H * W, -1, np.int64)  # per pixel: the last point whose square covers it
    order = np.arange(len(u))
    for dv in range(-radius, radius + 1):
        for du in range(-radius, radius + 1):
            uu, vv = u + du, v + dv
            ok = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
            np.maximum.at(owner, vv[ok] * W + uu[ok], order[ok])
    out = img.reshape(-1, 3).astype(np.float32)
    px = np.flatnonzero(owner >= 0)
    out[px] = (1 - alpha) * out[px] + alpha * col[owner[px]]
    out = out.reshape(img.shape)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def overlay_classes(
    image: np.ndarray,
    camera: CameraModel,
    points: np.ndarray,
    ids: np.ndarray,
    color_lut: np.ndarray,
    *,
    radius: int = 1,
    alpha: float = 0.8,
    min_depth: float = 0.5,
    occlusion: bool = True,
) -> ImageOverlay:
    """Classes ``ids`` (N,) of LiDAR-frame ``points`` (N, 3) painted into ``image`` with the
    colours of ``color_lut`` (id -> RGB; ids beyond it are black)."""
    ids = np.asarray(ids, np.int64).reshape(-1)
    if len(ids) != len(points):
        raise InputError(f"{len(ids)} classes for {len(points)} points", field="ids")
    if camera.T_cam_lidar is None:
        raise InputError("the camera has no T_cam_lidar (LiDAR -> camera)", field="T_cam_lidar")
    img = np.asarray(image)
    if img.shape[:2] != (camera.height, camera.width):
        raise InputError(
            f"image is {img.shape[1]}x{img.shape[0]}, the calibration says "
            f"{camera.width}x{camera.height}",
            field="image",
        )
    idx, uv, depth, in_view = visible_points(
        points, camera, min_depth=min_depth, occlusion=occlusion
    )
    order = np.argsort(-depth, kind="stable")  # far first: near points end on top
    idx, uv, depth = idx[order], uv[order], depth[order]
    lut = np.asarray(color_lut, np.uint8).reshape(-1, 3)
    k = ids[idx]
    colors = np.where(((k >= 0) & (k < len(lut)))[:, None], lut[np.clip(k, 0, len(lut) - 1)], 0)
    painted = paint_points(img, uv, colors, radius=radius, alpha=alpha)
    return ImageOverlay(painted, uv, depth, k, idx, in_view)
