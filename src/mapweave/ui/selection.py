"""Screen-space selection of map points (box, lasso polygon, brush) and display filters.

The browser reports its camera (viser ``client.camera``: ``wxyz``/``position`` of
``T_world_camera`` in the OpenCV convention — z forward, x right, y down — the vertical field
of view and the canvas aspect) and pointer positions in normalised image coordinates (0..1,
origin top-left). Points are projected with the same pinhole model and tested in numpy; only
points in front of the camera can be selected. Occlusion is ignored (like point_labeler, a
selection goes through the whole depth): use the height slab / tile filters to limit it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import quat_to_matrix


@dataclass(frozen=True)
class CameraView:
    """A pinhole view: ``R_world_cam`` (3, 3), ``position`` (3,), vertical fov (rad), aspect."""

    R_world_cam: np.ndarray
    position: np.ndarray
    fov: float
    aspect: float

    @classmethod
    def from_wxyz(cls, wxyz, position, fov: float, aspect: float) -> CameraView:
        w, x, y, z = (float(v) for v in wxyz)
        return cls(
            quat_to_matrix(np.array([x, y, z, w])),
            np.asarray(position, float),
            float(fov),
            float(aspect),
        )

    def project(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image coordinates (N, 2) and an in-front mask (N,)."""
        # columns of (xyz - position) @ R, computed per axis on a transposed copy: numpy's
        # (N, 3) @ (3, 3) matmul is several times slower for millions of points
        d = (np.asarray(xyz, np.float32) - self.position.astype(np.float32)).T.copy()
        R = self.R_world_cam.astype(np.float32)
        x, y, z = (d[0] * R[0, k] + d[1] * R[1, k] + d[2] * R[2, k] for k in range(3))
        front = z > 1e-6
        t = np.float32(np.tan(self.fov / 2.0))
        inv_z = np.float32(1.0) / np.maximum(z, np.float32(1e-6))
        u = 0.5 + x * inv_z / (2.0 * t * np.float32(self.aspect))
        v = 0.5 + y * inv_z / (2.0 * t)
        return np.column_stack([u, v]), front


def box_mask(uv: np.ndarray, front: np.ndarray, lo, hi) -> np.ndarray:
    """Points whose projection falls in the screen rectangle [lo, hi] (normalised coords)."""
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    inside = np.all((uv >= lo) & (uv <= hi), axis=1)
    return inside & front


def lasso_mask(uv: np.ndarray, front: np.ndarray, polygon) -> np.ndarray:
    """Points inside the closed screen polygon (even-odd rule), (K, 2) vertices, K >= 3."""
    poly = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    if len(poly) < 3:
        raise InputError(f"a lasso needs at least 3 vertices, got {len(poly)}", field="polygon")
    x, y = uv[:, 0], uv[:, 1]
    inside = np.zeros(len(uv), dtype=bool)
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    for a, b, c, d in zip(x0, y0, x1, y1, strict=True):
        crosses = (b > y) != (d > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = a + (y - b) * (c - a) / (d - b)
        inside ^= crosses & (x < xi)
    return inside & front


def brush_mask(
    uv: np.ndarray, front: np.ndarray, center, radius: float, aspect: float = 1.0
) -> np.ndarray:
    """Points within ``radius`` (fraction of the image height) of ``center`` on screen."""
    d = uv - np.asarray(center, float)
    d[:, 0] *= aspect  # u is a fraction of the width: scale to height units
    return (np.einsum("ij,ij->i", d, d) <= radius * radius) & front


@dataclass
class Filters:
    """Display/selection filters: height slab, ground/ceiling removal, one xy tile.

    ``ground_z``/``ceiling_z`` are estimated as low/high height percentiles of the map when not
    given (approximate: a flat floor/ceiling is assumed, as in point_labeler's ground removal).
    """

    z_min: float | None = None
    z_max: float | None = None
    hide_ground: bool = False
    hide_ceiling: bool = False
    ground_margin: float = 0.25
    tile_size: float | None = None
    tile: tuple[int, int] | None = None

    def mask(
        self, xyz: np.ndarray, ground_z: float | None = None, ceiling_z: float | None = None
    ) -> np.ndarray:
        z = xyz[:, 2]
        keep = np.ones(len(xyz), dtype=bool)
        if self.z_min is not None:
            keep &= z >= self.z_min
        if self.z_max is not None:
            keep &= z <= self.z_max
        if self.hide_ground and len(z):
            g = np.percentile(z, 2.0) if ground_z is None else ground_z
            keep &= z > g + self.ground_margin
        if self.hide_ceiling and len(z):
            c = np.percentile(z, 98.0) if ceiling_z is None else ceiling_z
            keep &= z < c - self.ground_margin
        if self.tile_size and self.tile is not None:
            keep &= np.all(np.floor(xyz[:, :2] / self.tile_size) == np.array(self.tile), axis=1)
        return keep


def tile_of(xy, tile_size: float) -> tuple[int, int]:
    i, j = np.floor(np.asarray(xy, float)[:2] / tile_size).astype(int)
    return int(i), int(j)
