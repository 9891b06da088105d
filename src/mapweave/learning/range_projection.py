"""Network input of a scan: the spherical projection of paper 003 eq. (1) with feature channels.

The pixel of a point comes from :meth:`mapweave.localization.range_image.RangeImageSpec.pixel_of`
(eq. 1: rows by elevation rounded on the beam spacing, columns by azimuth). Each pixel keeps the
nearest point (z-buffer); its channels are

    0 range / 20 m, 1 x / 20 m, 2 y / 20 m, 3 z / 5 m, 4 intensity / 255, 5 occupied (0/1)

(empty pixels are all zero). A 16-beam scan with 1800 returns a ring put on 1024 columns has
about 1.8 points per pixel, so points hidden behind a pixel's nearest point get a label from
the pixel only through :func:`backproject` (range-consistent neighbourhood vote).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.localization.range_image import RangeImageSpec

CHANNELS = ("range", "x", "y", "z", "intensity", "mask")
_SCALE = np.array([20.0, 20.0, 20.0, 5.0, 255.0], dtype=np.float32)


@dataclass(frozen=True)
class ProjectionSpec:
    """Image size and vertical field of view of the network input (a 16-beam VLP-16 default)."""

    rows: int = 16
    cols: int = 1024
    fov_up_deg: float = 15.0
    fov_down_deg: float = -15.0
    max_range: float = 100.0
    min_range: float = 0.3

    def range_spec(self) -> RangeImageSpec:
        return RangeImageSpec(**asdict(self))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Projection:
    """``image`` (6, rows, cols) float32; per point its ``row``/``col`` (-1 outside the FOV)
    and ``range``; ``winner`` (rows, cols) the index of the point each pixel holds (-1 empty)."""

    image: np.ndarray
    row: np.ndarray
    col: np.ndarray
    range: np.ndarray
    winner: np.ndarray


def project(points: np.ndarray, intensity: np.ndarray | None, spec: ProjectionSpec) -> Projection:
    """The network input of one scan (sensor-frame points (N, 3))."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"expected (N, 3) points, got shape {pts.shape}", field="points")
    inten = (
        np.zeros(len(pts), np.float32)
        if intensity is None
        else np.asarray(intensity, np.float32).reshape(-1)
    )
    if len(inten) != len(pts):
        raise InputError(f"{len(inten)} intensities for {len(pts)} points", field="intensity")
    row, col, r = spec.range_spec().pixel_of(pts)
    ok = np.flatnonzero(row >= 0)
    order = ok[np.argsort(-r[ok], kind="stable")]  # far first: the nearest is written last
    winner = np.full((spec.rows, spec.cols), -1, dtype=np.int64)
    winner[row[order], col[order]] = order
    image = np.zeros((len(CHANNELS), spec.rows, spec.cols), dtype=np.float32)
    occ = winner >= 0
    w = winner[occ]
    feats = np.column_stack([r[w], pts[w], inten[w]]).astype(np.float32) / _SCALE
    image[:5, occ] = feats.T
    image[5, occ] = 1.0
    return Projection(image, row, col, r.astype(np.float32), winner)


def pixel_labels(proj: Projection, labels: np.ndarray, ignore_index: int = -1) -> np.ndarray:
    """(rows, cols) int64 training target: the label of each pixel's nearest point."""
    out = np.full(proj.winner.shape, ignore_index, dtype=np.int64)
    occ = proj.winner >= 0
    out[occ] = np.asarray(labels)[proj.winner[occ]]
    return out


def backproject(
    probs: np.ndarray,
    proj: Projection,
    *,
    window: tuple[int, int] = (3, 5),
    range_sigma: float = 0.3,
) -> np.ndarray:
    """Per-point class probabilities (N, C) from pixel probabilities (C, rows, cols).

    A point whose range is within ``2 * range_sigma`` of its pixel's (the pixel's own point
    and the points on the same surface) takes the pixel's probabilities. Any other point — one
    hidden behind a nearer object in the same pixel, the back-projection "bleeding" — averages
    the occupied pixels of a ``window`` (rows x cols) around its pixel weighted by
    ``exp(-|r_point - r_pixel| / range_sigma)`` (approximate, RangeNet++-style kNN), so it
    takes the class of the pixels at its own range. Points outside the vertical FOV take the
    nearest row's pixel in their column. ``window=(1, 1)`` is the plain nearest-pixel lookup.
    """
    C, H, W = probs.shape
    row = np.clip(proj.row, 0, H - 1)
    col = proj.col % W
    flat = probs.reshape(C, -1).T  # (H*W, C)
    pix_range = (proj.image[0] * _SCALE[0]).reshape(-1)
    own = row * W + col
    out = flat[own].astype(np.float32)
    far = np.flatnonzero(np.abs(proj.range - pix_range[own]) > 2 * range_sigma)
    if len(far) and window != (1, 1):
        out[far] = _vote(
            flat,
            pix_range,
            proj.image[5].reshape(-1) > 0,
            row[far],
            col[far],
            proj.range[far],
            (H, W),
            window,
            range_sigma,
            out[far],
        )
    return out


def _vote(flat, pix_range, occupied, row, col, rng, shape, window, sigma, fallback) -> np.ndarray:
    H, W = shape
    acc = np.zeros_like(fallback)
    wsum = np.zeros(len(row), dtype=np.float32)
    for dr in range(-(window[0] // 2), window[0] // 2 + 1):
        rr = row + dr
        inside = (rr >= 0) & (rr < H)
        rr = np.clip(rr, 0, H - 1)
        for dc in range(-(window[1] // 2), window[1] // 2 + 1):
            idx = rr * W + (col + dc) % W
            wgt = np.exp(-np.abs(rng - pix_range[idx]) / sigma) * (inside & occupied[idx])
            acc += wgt[:, None].astype(np.float32) * flat[idx]
            wsum += wgt
    empty = wsum < 1e-6
    acc[empty], wsum[empty] = fallback[empty], 1.0
    acc /= wsum[:, None]
    return acc / np.maximum(acc.sum(1, keepdims=True), 1e-12)
