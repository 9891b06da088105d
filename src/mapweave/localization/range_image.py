"""Semantic range images by the spherical projection of paper 003 eq. (1).

A range image has ``rows`` x ``cols`` pixels (16 x 1800 for a VLP-16). A point ``(x, y, z)`` at
range ``R`` goes to

    col = 1/2 [1 - atan2(y, x) / pi] W_r            (eq. 1, first row)
    row = [1 - (asin(z / R) + F_down) / F_v] (H_r - 1)   (eq. 1, second row)

Two readings of eq. (1) are made explicit here: the paper's first row divides the azimuth by
``F_v``, which is a misprint for ``pi`` (the column must span the full turn), and the paper's
``H_r = F_v / H_scale + 1`` rows put the beams *on* the row centres, so the row is rounded on
``H_r - 1`` intervals (beam +15 deg -> row 0, beam -15 deg -> row 15), not floored on ``H_r``.
Column 0 looks backwards (azimuth +pi) and columns grow clockwise, as in the paper.

Each pixel keeps the nearest point that falls into it (a z-buffer); empty pixels hold range
``0`` and label ``-1``. Rendering expected images from a prior map lives in
:mod:`mapweave.localization.render`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError

EMPTY_LABEL = -1


@dataclass(frozen=True)
class RangeImageSpec:
    """Image size and vertical field of view (degrees, ``fov_down_deg`` negative)."""

    rows: int = 16
    cols: int = 1800
    fov_up_deg: float = 15.0
    fov_down_deg: float = -15.0
    max_range: float = 100.0
    min_range: float = 0.3

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise InputError(
                f"image size must be positive, got {self.rows}x{self.cols}", field="rows/cols"
            )
        if self.fov_up_deg <= self.fov_down_deg:
            raise InputError(
                f"fov_up ({self.fov_up_deg}) must exceed fov_down ({self.fov_down_deg})",
                field="fov",
            )

    @property
    def fov(self) -> float:
        return np.radians(self.fov_up_deg - self.fov_down_deg)

    def row_elevations(self) -> np.ndarray:
        """Elevation (rad) of each row centre, row 0 = top."""
        if self.rows == 1:
            return np.array([np.radians(0.5 * (self.fov_up_deg + self.fov_down_deg))])
        return np.radians(np.linspace(self.fov_up_deg, self.fov_down_deg, self.rows))

    def col_azimuths(self) -> np.ndarray:
        """Azimuth (rad) of each column centre (inverse of eq. 1's first row)."""
        u = (np.arange(self.cols) + 0.5) / self.cols
        return np.pi * (1.0 - 2.0 * u)

    def pixel_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, range) of sensor-frame points; row is -1 outside the vertical FOV."""
        p = np.asarray(points, dtype=np.float64)
        r = np.linalg.norm(p, axis=1)
        safe = np.maximum(r, 1e-9)
        az = np.arctan2(p[:, 1], p[:, 0])
        el = np.arcsin(np.clip(p[:, 2] / safe, -1.0, 1.0))
        col = np.floor(0.5 * (1.0 - az / np.pi) * self.cols).astype(np.int64) % self.cols
        if self.rows == 1:
            frac = np.full(len(p), 0.5)
        else:
            frac = 1.0 - (el - np.radians(self.fov_down_deg)) / self.fov
        row = np.rint(frac * (self.rows - 1)).astype(np.int64)
        half = 0.5 / max(self.rows - 1, 1)
        outside = (
            (frac < -half)
            | (frac > 1.0 + half)
            | (r < self.min_range)
            | (r > self.max_range)
            | ~np.isfinite(r)
        )
        row[outside] = -1
        return row, col, r


@dataclass
class RangeImage:
    """``range`` (rows, cols) float32 metres (0 = empty); ``labels`` int16 (-1 = empty)."""

    range: np.ndarray
    labels: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.range > 0


def project_scan(points: np.ndarray, labels: np.ndarray | None, spec: RangeImageSpec) -> RangeImage:
    """The semantic range image of a scan (eq. 1), nearest point per pixel.

    ``labels`` (N,) are class ids (None gives an all-empty label channel where points exist
    as label 0).
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"expected (N, 3) points, got shape {pts.shape}", field="points")
    if labels is None:
        labels = np.zeros(len(pts), dtype=np.int64)
    labels = np.asarray(labels).reshape(-1)
    if len(labels) != len(pts):
        raise InputError(f"{len(labels)} labels for {len(pts)} points", field="labels")
    row, col, r = spec.pixel_of(pts)
    ok = row >= 0
    row, col, r, lab = row[ok], col[ok], r[ok], labels[ok]
    order = np.argsort(-r, kind="stable")  # far first: the nearest is written last and wins
    rng_img = np.zeros((spec.rows, spec.cols), dtype=np.float32)
    lab_img = np.full((spec.rows, spec.cols), EMPTY_LABEL, dtype=np.int16)
    rng_img[row[order], col[order]] = r[order]
    lab_img[row[order], col[order]] = lab[order]
    return RangeImage(rng_img, lab_img)
