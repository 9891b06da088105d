"""The spherical projection of paper 003 eq. (1): one spec for every range image of a scan.

A :class:`ProjectionSpec` (rows, columns, vertical field of view, range limits) puts a
sensor-frame point ``(x, y, z)`` at range ``R`` on the pixel

    col = 1/2 [1 - atan2(y, x) / pi] W_r                 (eq. 1, first row)
    row = [1 - (asin(z / R) + F_down) / F_v] (H_r - 1)   (eq. 1, second row)

Two readings of eq. (1) are made explicit here: the paper's first row divides the azimuth by
``F_v``, which is a misprint for ``pi`` (the column must span the full turn), and the paper's
``H_r = F_v / H_scale + 1`` rows put the beams *on* the row centres, so the row is rounded on
``H_r - 1`` intervals (beam +15 deg -> row 0, beam -15 deg -> row 15), not floored on ``H_r``.
Column 0 looks backwards (azimuth +pi) and columns grow clockwise, as in the paper. Each pixel
keeps the nearest point that falls into it (a z-buffer, :func:`nearest_points`).

Two images are made with this one projection; they differ only in what a pixel holds and in
the width they are usually made at:

- the semantic range image of localization (:mod:`mapweave.localization.range_image`: range
  and label per pixel), at the sensor's own width (16 x 1800 for a VLP-16, the default spec);
- the network input of the LiDAR segmenter (:func:`project`, used by
  :mod:`mapweave.perception.point_segmenter` and the training in :mod:`mapweave.learning`),
  usually 16 x 1024 (the network needs a width that is a multiple of 8; the model's metadata
  records its spec). Its feature channels are

    0 range / 20 m, 1 x / 20 m, 2 y / 20 m, 3 z / 5 m, 4 intensity / 255, 5 occupied (0/1)

  (empty pixels are all zero). A 16-beam scan with 1800 returns a ring put on 1024 columns has
  about 1.8 points per pixel, so points hidden behind a pixel's nearest point get a label from
  the pixel only through :func:`backproject` (range-consistent neighbourhood vote).

numpy only: inference never needs torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mapweave.errors import InputError

CHANNELS = ("range", "x", "y", "z", "intensity", "mask")
_SCALE = np.array([20.0, 20.0, 20.0, 5.0, 255.0], dtype=np.float32)


@dataclass(frozen=True)
class ProjectionSpec:
    """Image size, vertical field of view (degrees, ``fov_down_deg`` negative) and the range
    limits of the points kept (a 16-beam VLP-16 at its 1800 returns per ring by default)."""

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

    def to_dict(self) -> dict:
        return asdict(self)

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
        row, col, r, _ = self.pixels(points)
        return row, col, r

    def pixels(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`pixel_of` plus each point's nearest row (clipped to the image, also for the
        points outside the vertical FOV or the range limits)."""
        p = np.asarray(points, dtype=np.float64)
        r = _norm(p)
        safe = np.maximum(r, 1e-9)
        el = np.arcsin(np.clip(p[:, 2] / safe, -1.0, 1.0))
        col = self._cols(p)
        if self.rows == 1:
            frac = np.full(len(p), 0.5)
        else:
            frac = 1.0 - (el - np.radians(self.fov_down_deg)) / self.fov
        row = np.rint(np.clip(frac, -1.0, 2.0) * (self.rows - 1)).astype(np.int64)
        near = np.clip(row, 0, self.rows - 1)
        half = 0.5 / max(self.rows - 1, 1)
        outside = (
            (frac < -half)
            | (frac > 1.0 + half)
            | (r < self.min_range)
            | (r > self.max_range)
            | ~np.isfinite(r)
        )
        row[outside] = -1
        return row, col, r, near

    def _cols(self, p: np.ndarray) -> np.ndarray:
        """Eq. (1)'s column of float64 points (N, 3)."""
        az = np.arctan2(p[:, 1], p[:, 0])
        return np.floor(0.5 * (1.0 - az / np.pi) * self.cols).astype(np.int64) % self.cols


def _norm(p: np.ndarray) -> np.ndarray:
    """Row norms of (N, 3) points: ``np.linalg.norm(p, axis=1)``'s values (the same sums in
    the same order) at a third of its cost (its reduction over a length-3 axis is slow)."""
    q = p * p
    return np.sqrt(q[:, 0] + q[:, 1] + q[:, 2])


def check_points(points: np.ndarray, dtype=None) -> np.ndarray:
    """``points`` as an (N, 3) array, else :class:`InputError` (field ``points``)."""
    pts = np.asarray(points) if dtype is None else np.asarray(points, dtype=dtype)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"expected (N, 3) points, got shape {pts.shape}", field="points")
    return pts


def nearest_points(
    row: np.ndarray, col: np.ndarray, r: np.ndarray, spec: ProjectionSpec
) -> np.ndarray:
    """(rows, cols) int64 z-buffer: the index of the nearest point in each pixel, -1 empty.

    ``row``/``col``/``r`` come from :meth:`ProjectionSpec.pixel_of` (points with row -1 are
    left out). Of equally near points the last in the scan wins.

    No sort: each pixel's least range by ``np.minimum.at``, then the points at it are written
    (a fancy assignment keeps the last of repeated indices); an argsort of the ~120 k points of
    a 64-beam scan cost 4x more."""
    ok = np.flatnonzero(row >= 0)
    pix = row[ok] * spec.cols + col[ok]
    rk = r[ok]
    best = np.full(spec.rows * spec.cols, np.inf, dtype=rk.dtype)
    np.minimum.at(best, pix, rk)
    win = rk == best[pix]
    winner = np.full(spec.rows * spec.cols, -1, dtype=np.int64)
    winner[pix[win]] = ok[win]
    return winner.reshape(spec.rows, spec.cols)


@dataclass
class Projection:
    """``image`` (6, rows, cols) float32; per point its ``row``/``col`` (-1 outside the FOV)
    and ``range``; ``winner`` (rows, cols) the index of the point each pixel holds (-1 empty);
    ``near_row`` the row a point outside the image is labelled from (its nearest row)."""

    image: np.ndarray
    row: np.ndarray
    col: np.ndarray
    range: np.ndarray
    winner: np.ndarray
    near_row: np.ndarray | None = None


def project(
    points: np.ndarray,
    intensity: np.ndarray | None,
    spec: ProjectionSpec,
    rows: np.ndarray | None = None,
) -> Projection:
    """The network input of one scan (sensor-frame points (N, 3)).

    ``rows``: each point's row from the sensor's own beams (its ring or its place in the scan
    order ranked by elevation, :meth:`mapweave.perception.sensor_geometry.SensorGeometry.rows_of`;
    -1 = unknown) instead of eq. (1)'s rounding of its elevation: a real sensor's beams are not
    evenly spaced (a KITTI HDL-64E scan puts its 64 beams on only 57 of 64 evenly spaced rows),
    one row per beam is what a simulator-trained model saw. Points with -1 keep eq. (1)."""
    pts = check_points(points, np.float32)
    inten = (
        np.zeros(len(pts), np.float32)
        if intensity is None
        else np.asarray(intensity, np.float32).reshape(-1)
    )
    if len(inten) != len(pts):
        raise InputError(f"{len(inten)} intensities for {len(pts)} points", field="intensity")
    if rows is None:
        row, col, r, near = spec.pixels(pts)
    else:
        row, col, r, near = _beam_pixels(pts, spec, rows)
    winner = nearest_points(row, col, r, spec)
    image = np.zeros((len(CHANNELS), spec.rows * spec.cols), dtype=np.float32)
    pix = np.flatnonzero(winner.reshape(-1) >= 0)  # integer columns: 4x faster than a mask
    w = winner.reshape(-1)[pix]
    image[0, pix] = r[w].astype(np.float32) / _SCALE[0]
    image[1:4, pix] = (pts[w] / _SCALE[1:4]).T
    image[4, pix] = inten[w] / _SCALE[4]
    image[5, pix] = 1.0
    return Projection(
        image.reshape(len(CHANNELS), spec.rows, spec.cols),
        row,
        col,
        r.astype(np.float32),
        winner,
        near,
    )


def _beam_pixels(pts: np.ndarray, spec: ProjectionSpec, rows) -> tuple:
    """:meth:`ProjectionSpec.pixels` with the given rows: the elevation (eq. 1's row) only for
    the points without a beam row, the same values as computing it for all."""
    rows = np.asarray(rows, np.int64).reshape(-1)
    if len(rows) != len(pts):
        raise InputError(f"{len(rows)} rows for {len(pts)} points", field="rows")
    beam = (rows >= 0) & (rows < spec.rows)
    p = np.asarray(pts, dtype=np.float64)
    r = _norm(p)
    col = spec._cols(p)
    ok = beam & (r >= spec.min_range) & (r <= spec.max_range) & np.isfinite(r)
    row = np.where(ok, rows, -1)
    near = rows.copy()
    rest = np.flatnonzero(~beam)
    if len(rest):
        row_rest, _, _, near_rest = spec.pixels(p[rest])
        row[rest], near[rest] = row_rest, near_rest
    return row, col, r, near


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
    row = np.clip(proj.row if proj.near_row is None else proj.near_row, 0, H - 1)
    col = proj.col % W
    # (H*W, C) made contiguous once (~1 MB): a gather of whole rows, not of C strided values
    flat = np.ascontiguousarray(probs.reshape(C, -1).T, dtype=np.float32)
    pix_range = (proj.image[0] * _SCALE[0]).reshape(-1)
    own = row * W + col
    out = flat.take(own, axis=0)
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
    """The range-weighted vote of :func:`backproject` for the points ``row``/``col``/``rng``:
    all window offsets at once ((offsets, n) weights and (offsets, n, C) gathered pixels),
    summed over the offsets in the window's row-major order."""
    from scipy.sparse import csr_matrix

    H, W = shape
    dr = np.arange(-(window[0] // 2), window[0] // 2 + 1)
    dc = np.arange(-(window[1] // 2), window[1] // 2 + 1)
    rr = row[None, :] + dr[:, None]  # (rows of the window, n)
    inside = np.repeat((rr >= 0) & (rr < H), len(dc), axis=0)
    rr = np.clip(rr, 0, H - 1)
    idx = (rr[:, None, :] * W + (col[None, None, :] + dc[None, :, None]) % W).reshape(
        len(dr) * len(dc), -1
    )
    wgt = np.exp(-np.abs(rng - pix_range[idx]) / sigma) * (inside & occupied[idx])
    wgt = wgt.astype(np.float32, copy=False)
    # acc = sum over offsets of wgt * flat[idx]: a sparse (n, H*W) matrix with one entry per
    # offset, kept in the window's order, times the pixel probabilities (scipy's loop in C)
    n, k = len(row), len(wgt)
    mat = csr_matrix(
        (wgt.T.reshape(-1), idx.T.reshape(-1), np.arange(0, n * k + 1, k)), shape=(n, H * W)
    )
    acc = np.asarray(mat @ flat, dtype=np.float32)
    wsum = wgt.sum(0)
    empty = wsum < 1e-6
    acc[empty], wsum[empty] = fallback[empty], 1.0
    acc /= wsum[:, None]
    return acc / np.maximum(acc.sum(1, keepdims=True), 1e-12)
