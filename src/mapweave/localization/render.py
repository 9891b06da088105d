"""Expected semantic range images from a prior map, fast enough for thousands of particles.

The prior map (a labelled point cloud, or voxel centres with labels) is packed into a 2.5D
grid: square xy cells of ``cell`` metres, each holding a 64-bit occupancy mask over height
levels of ``dz`` metres (level 0 at the map's lowest point, or, when a few stray points lie
far below the rest -- a real LiDAR's multipath returns under the road, 10 m down in KITTI --
``ZBASE_MARGIN`` below the ``ZBASE_PERCENTILE``-th percentile of the heights, the points
under it dropped; points above 64 levels are dropped) and the majority label of every
occupied (cell, level) voxel.

A pixel of the expected image is rendered by casting its ray (azimuth, elevation) from the
particle pose ``(x, y, yaw)`` at the fixed sensor height ``z`` (roll = pitch = 0, the paper's
3-DoF constraint): a 2D DDA walks the xy cells and, per cell, the levels the ray's height sweeps
through are tested against the mask. All rows of one column share the 2D walk, so one walk
resolves every beam of that azimuth. Approximations: a vertical surface is hit at the cell
boundary where the ray enters the occupied cell (range error up to ``cell`` / cos(elevation));
a horizontal surface at the level boundary (error up to ``dz``); voxels are solid.

:func:`render` gives full images (for checks); :func:`score` fuses rendering with the
comparison of eq. (2) so MCL never materialises (particles x pixels) arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from mapweave.errors import InputError

LEVELS = 64
BLOCK = 4  # cells per side of the skipping blocks
#: the grid's lowest level: at most ZBASE_MARGIN m under this percentile of the map's heights
ZBASE_PERCENTILE = 0.5
ZBASE_MARGIN = 0.5


@dataclass
class MapGrid:
    """The 2.5D occupancy/label grid of a prior map (see the module docstring)."""

    origin: np.ndarray  # (x0, y0) of cell (0, 0)'s corner
    cell: float
    zbase: float
    dz: float
    nx: int
    ny: int
    masks: np.ndarray  # (nx * ny,) uint64, cell index = ix * ny + iy
    labels: np.ndarray  # (nx * ny * LEVELS,) int16, -1 = free
    _blocks: np.ndarray | None = field(default=None, repr=False)
    _coarse: dict = field(default_factory=dict, repr=False)

    @staticmethod
    def from_points(
        points: np.ndarray,
        labels: np.ndarray,
        *,
        cell: float = 0.25,
        dz: float = 0.1,
        margin: float = 1.0,
    ) -> MapGrid:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise InputError(
                f"expected a non-empty (M, 3) map cloud, got shape {pts.shape}", field="map points"
            )
        lab = np.asarray(labels).reshape(-1).astype(np.int64)
        if len(lab) != len(pts):
            raise InputError(f"{len(lab)} labels for {len(pts)} map points", field="map labels")
        ok = np.isfinite(pts).all(axis=1)
        pts, lab = pts[ok], lab[ok]
        origin = pts[:, :2].min(axis=0) - margin
        nx, ny = np.ceil((pts[:, :2].max(axis=0) + margin - origin) / cell).astype(int) + 1
        low = float(np.percentile(pts[:, 2], ZBASE_PERCENTILE)) - ZBASE_MARGIN
        zbase = max(float(pts[:, 2].min()), low) - 1e-6
        ix = ((pts[:, 0] - origin[0]) / cell).astype(np.int64)
        iy = ((pts[:, 1] - origin[1]) / cell).astype(np.int64)
        iz = np.floor((pts[:, 2] - zbase) / dz).astype(np.int64)
        keep = (iz >= 0) & (iz < LEVELS)
        cid = (ix * ny + iy)[keep]
        vox, lab = cid * LEVELS + iz[keep], lab[keep]
        masks = np.zeros(nx * ny, dtype=np.uint64)
        np.bitwise_or.at(masks, cid, np.left_shift(np.uint64(1), iz[keep].astype(np.uint64)))
        labels = np.full(nx * ny * LEVELS, -1, dtype=np.int16)
        vox_u, lab_u = _majority(vox, lab)
        labels[vox_u] = lab_u
        return MapGrid(
            origin.astype(np.float64),
            float(cell),
            zbase,
            float(dz),
            int(nx),
            int(ny),
            masks,
            labels,
        )

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid."""
        x0, y0 = self.origin
        return x0, y0, x0 + self.nx * self.cell, y0 + self.ny * self.cell

    def free_cells(self, z_sensor: float, clearance: float = 0.3) -> np.ndarray:
        """(K, 2) centres of cells where a sensor at ``z_sensor`` fits: something lies below
        (a floor) and nothing within ``clearance`` of the sensor height."""
        lo = max(int((z_sensor - clearance - self.zbase) / self.dz), 0)
        hi = min(int((z_sensor + clearance - self.zbase) / self.dz), LEVELS - 1)
        if lo >= LEVELS or hi < 0:  # the sensor is above (or below) every level of the grid
            return np.zeros((0, 2))
        band = np.uint64(0)
        for lvl in range(lo, hi + 1):
            band |= np.uint64(1) << np.uint64(lvl)
        below = np.uint64((1 << lo) - 1) if lo > 0 else np.uint64(0)
        ok = ((self.masks & band) == 0) & ((self.masks & below) != 0)
        k = np.flatnonzero(ok)
        ix, iy = k // self.ny, k % self.ny
        return np.stack(
            [self.origin[0] + (ix + 0.5) * self.cell, self.origin[1] + (iy + 0.5) * self.cell],
            axis=1,
        )

    def coarsened(self, factor: int) -> MapGrid:
        """This grid with ``factor`` x ``factor`` cells merged (same origin and levels; cached):
        a level is occupied when it is in any merged cell, its label the most frequent among
        the merged cells' labels there (ties: the first in cell order). Approximate: a ray
        stops at the coarse cell's boundary, so vertical surfaces move by up to ``factor *
        cell``, and gaps narrower than a coarse cell close."""
        factor = int(factor)
        if factor <= 1:
            return self
        if factor not in self._coarse:
            self._coarse[factor] = self._merge(factor)
        return self._coarse[factor]

    def _merge(self, f: int) -> MapGrid:
        nx, ny = -(-self.nx // f), -(-self.ny // f)
        m = np.zeros((nx * f, ny * f), dtype=np.uint64)
        m[: self.nx, : self.ny] = self.masks.reshape(self.nx, self.ny)
        m = m.reshape(nx, f, ny, f)
        masks = np.bitwise_or.reduce(np.bitwise_or.reduce(m, axis=3), axis=1).reshape(-1)
        lab = np.full((nx * f, ny * f, LEVELS), -1, dtype=np.int16)
        lab[: self.nx, : self.ny] = self.labels.reshape(self.nx, self.ny, LEVELS)
        v = lab.reshape(nx, f, ny, f, LEVELS).transpose(0, 2, 4, 1, 3).reshape(-1, f * f)
        votes = (v[:, :, None] == v[:, None, :]).sum(axis=2)
        votes[v < 0] = 0
        labels = v[np.arange(len(v)), np.argmax(votes, axis=1)]
        return MapGrid(
            self.origin.copy(), self.cell * f, self.zbase, self.dz, nx, ny, masks, labels
        )

    def block_masks(self) -> np.ndarray:
        """OR of the masks over blocks of BLOCK x BLOCK cells (a ray whose height span misses
        a block's mask skips the whole block). Cached."""
        if self._blocks is None:
            bx, by = -(-self.nx // BLOCK), -(-self.ny // BLOCK)
            m = np.zeros((bx * BLOCK, by * BLOCK), dtype=np.uint64)
            m[: self.nx, : self.ny] = self.masks.reshape(self.nx, self.ny)
            m = m.reshape(bx, BLOCK, by, BLOCK)
            self._blocks = np.bitwise_or.reduce(np.bitwise_or.reduce(m, axis=3), axis=1)
            self._blocks = np.ascontiguousarray(self._blocks.reshape(-1))
        return self._blocks

    def args(self) -> tuple:
        """The grid as the kernels take it: masks, block masks, labels, x0, y0, cell, nx, ny,
        zbase, dz (one tuple argument)."""
        return (
            self.masks,
            self.block_masks(),
            self.labels,
            self.origin[0],
            self.origin[1],
            self.cell,
            self.nx,
            self.ny,
            self.zbase,
            self.dz,
        )


def _majority(vox: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each distinct voxel the most frequent label among its points."""
    if len(vox) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int16)
    pair, counts = np.unique(np.stack([vox, lab], axis=1), axis=0, return_counts=True)
    order = np.lexsort((-counts, pair[:, 0]))  # by voxel, most frequent first
    pair = pair[order]
    first = np.ones(len(pair), dtype=bool)
    first[1:] = pair[1:, 0] != pair[:-1, 0]
    return pair[first, 0], pair[first, 1].astype(np.int16)


@nb.njit(cache=True, inline="always")
def _span_mask(a, b):  # pragma: no cover - compiled
    """Bits a..b (inclusive) of a uint64, 0 <= a <= b < 64."""
    hi = (
        np.uint64(0xFFFFFFFFFFFFFFFF)
        if b >= 63
        else (np.uint64(1) << np.uint64(b + 1)) - np.uint64(1)
    )
    lo = (np.uint64(1) << np.uint64(a)) - np.uint64(1)
    return hi & ~lo


@nb.njit(cache=True, fastmath=True)
def _cast_column(px, py, theta, rays, grid, out_r, out_l, done):  # pragma: no cover - compiled
    """Cast every row of one azimuth (``tans`` ascending); ranges (0 = no return) and labels
    into out_r/out_l (``done``: a work buffer). A 2D DDA over the cells; when the height span
    of the unresolved rows until the ray leaves the current block misses the block's mask,
    the walk jumps to the block's exit. ``rays`` = (z_s, tans, cosines, max_range) and
    ``grid`` = :meth:`MapGrid.args`, as :func:`_kernel_args` prepares them."""
    z_s, tans, cosines, max_range = rays
    masks, blocks, labels, x0, y0, cell, nx, ny, zbase, dz = grid
    nrows = len(tans)
    for r in range(nrows):
        out_r[r] = 0.0
        out_l[r] = -1
        done[r] = False
    ztop = zbase + LEVELS * dz
    nby = (ny + BLOCK - 1) // BLOCK
    bsize = BLOCK * cell
    lo, hi = 0, nrows - 1
    dx, dy = math.cos(theta), math.sin(theta)
    gx, gy = (px - x0) / cell, (py - y0) / cell
    ix, iy = int(math.floor(gx)), int(math.floor(gy))
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    tdx = cell / abs(dx) if abs(dx) > 1e-12 else 1e30
    tdy = cell / abs(dy) if abs(dy) > 1e-12 else 1e30
    tx = ((ix + 1 - gx) if dx > 0 else (gx - ix)) * tdx
    ty = ((iy + 1 - gy) if dy > 0 else (gy - iy)) * tdy
    d0 = 0.0
    while d0 < max_range:
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            break
        # drop resolved rows and rows that left the map's height range at the span's ends
        while lo <= hi and (done[lo] or (tans[lo] < 0 and z_s + d0 * tans[lo] < zbase)):
            done[lo] = True
            lo += 1
        while hi >= lo and (done[hi] or (tans[hi] > 0 and z_s + d0 * tans[hi] >= ztop)):
            done[hi] = True
            hi -= 1
        if lo > hi:
            break
        # block skipping: span of the unresolved rows from here to the block's exit
        bx, by = ix // BLOCK, iy // BLOCK
        ex = (
            ((x0 + (bx + 1) * bsize - px) / dx)
            if dx > 1e-12
            else (((x0 + bx * bsize - px) / dx) if dx < -1e-12 else 1e30)
        )
        ey = (
            ((y0 + (by + 1) * bsize - py) / dy)
            if dy > 1e-12
            else (((y0 + by * bsize - py) / dy) if dy < -1e-12 else 1e30)
        )
        d_exit = min(ex, ey, max_range)
        if d_exit > d0 + cell:
            bm = blocks[bx * nby + by]
            if bm == 0 or (bm & _span(z_s, d0, d_exit, tans[lo], tans[hi], zbase, dz)) == 0:
                d0 = d_exit + 1e-6
                gxn, gyn = gx + d0 * dx / cell, gy + d0 * dy / cell
                ix, iy = int(math.floor(gxn)), int(math.floor(gyn))
                tx = d0 + ((ix + 1 - gxn) if dx > 0 else (gxn - ix)) * tdx
                ty = d0 + ((iy + 1 - gyn) if dy > 0 else (gyn - iy)) * tdy
                continue
        d1 = min(tx, ty, max_range)
        c = ix * ny + iy
        m = masks[c]
        if m != 0 and (m & _span(z_s, d0, d1, tans[lo], tans[hi], zbase, dz)) != 0:
            _hit_rows(
                m, c, lo, hi, d0, d1, z_s, tans, cosines, labels, zbase, dz, out_r, out_l, done
            )
        if tx < ty:
            ix += sx
            d0 = tx
            tx += tdx
        else:
            iy += sy
            d0 = ty
            ty += tdy


@nb.njit(cache=True, inline="always")
def _span(z_s, d0, d1, t_lo, t_hi, zbase, dz):  # pragma: no cover - compiled
    """Bit mask of the levels the rows between slopes t_lo and t_hi sweep over [d0, d1]."""
    zlo = z_s + min(d0 * t_lo, d1 * t_lo)
    zhi = z_s + max(d0 * t_hi, d1 * t_hi)
    a = min(max(int(math.floor((zlo - zbase) / dz)), 0), LEVELS - 1)
    b = min(max(int(math.floor((zhi - zbase) / dz)), 0), LEVELS - 1)
    return _span_mask(a, b)


@nb.njit(cache=True, fastmath=True)
def _hit_rows(
    m, c, lo, hi, d0, d1, z_s, tans, cosines, labels, zbase, dz, out_r, out_l, done
):  # pragma: no cover - compiled
    """Test rows lo..hi against the occupied levels ``m`` of cell ``c`` between d0 and d1."""
    for r in range(lo, hi + 1):
        if done[r]:
            continue
        t = tans[r]
        la = int(math.floor((z_s + d0 * t - zbase) / dz))
        lb = int(math.floor((z_s + d1 * t - zbase) / dz))
        step = 1 if t >= 0 else -1
        lvl = la
        while True:
            if 0 <= lvl < LEVELS and (m >> np.uint64(lvl)) & np.uint64(1):
                if lvl == la:
                    dh = d0
                elif step > 0:
                    dh = (zbase + lvl * dz - z_s) / t
                else:
                    dh = (zbase + (lvl + 1) * dz - z_s) / t
                out_r[r] = dh / cosines[r]
                out_l[r] = labels[c * LEVELS + lvl]
                done[r] = True
                break
            if lvl == lb:
                break
            lvl += step


@nb.njit(parallel=True, cache=True)
def _render_kernel(poses, az, rays, grid):  # pragma: no cover - compiled
    tans = rays[1]
    P, A, R = len(poses), len(az), len(tans)
    out_r = np.zeros((P, A, R), dtype=np.float32)
    out_l = np.full((P, A, R), -1, dtype=np.int16)
    for p in nb.prange(P):
        rr = np.zeros(R, dtype=np.float64)
        ll = np.zeros(R, dtype=np.int16)
        done = np.zeros(R, dtype=np.bool_)
        for a in range(A):
            _cast_column(poses[p, 0], poses[p, 1], poses[p, 2] + az[a], rays, grid, rr, ll, done)
            for r in range(R):
                out_r[p, a, r] = rr[r]
                out_l[p, a, r] = ll[r]
    return out_r, out_l


@nb.njit(parallel=True, cache=True, fastmath=True)
def _score_kernel(poses, az, rays, grid, obs_r, obs_l, clip, label_scale, ignore):
    # pragma: no cover - compiled
    tans, max_range = rays[1], rays[3]
    P, A, R = len(poses), len(az), len(tans)
    d_range = np.zeros(P)
    d_label = np.zeros(P)
    n_r = 0
    n_l = 0
    for a in range(A):
        for r in range(R):
            if obs_r[a, r] > 0:
                n_r += 1
                if obs_l[a, r] >= 0 and not ignore[obs_l[a, r]]:
                    n_l += 1
    for p in nb.prange(P):
        rr = np.zeros(R, dtype=np.float64)
        ll = np.zeros(R, dtype=np.int16)
        done = np.zeros(R, dtype=np.bool_)
        sr = 0.0
        sl = 0.0
        for a in range(A):
            _cast_column(poses[p, 0], poses[p, 1], poses[p, 2] + az[a], rays, grid, rr, ll, done)
            for r in range(R):
                o = obs_r[a, r]
                if o <= 0:
                    continue
                e = rr[r] if rr[r] > 0 else max_range
                sr += min(abs(o - e), clip) / clip
                lo = obs_l[a, r]
                if lo < 0 or ignore[lo]:
                    continue
                if ll[r] < 0:
                    sl += 1.0
                elif label_scale > 0:
                    sl += min(abs(lo - ll[r]) / label_scale, 1.0)
                elif lo != ll[r]:
                    sl += 1.0
        d_range[p] = sr / max(n_r, 1)
        d_label[p] = sl / max(n_l, 1)
    return d_range, d_label


def _rays(elevations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """tan and cos of the elevations sorted ascending (the kernels need it) and the order."""
    el = np.asarray(elevations, dtype=np.float64).reshape(-1)
    order = np.argsort(el, kind="stable")
    return np.tan(el[order]), np.cos(el[order]), order


def _kernel_args(
    grid: MapGrid,
    poses: np.ndarray,
    z_sensor: float,
    azimuths: np.ndarray,
    elevations: np.ndarray,
    max_range: float,
) -> tuple[tuple, np.ndarray]:
    """The arguments the render and score kernels share, (poses (P, 3), azimuths, rays,
    grid), and the order that sorted the elevations (rays = z, tan and cos of the sorted
    elevations, max range)."""
    tans, cosines, order = _rays(elevations)
    rays = (float(z_sensor), tans, cosines, float(max_range))
    poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 3))
    return (poses, np.asarray(azimuths, np.float64), rays, grid.args()), order


def render(
    grid: MapGrid,
    poses: np.ndarray,
    z_sensor: float,
    azimuths: np.ndarray,
    elevations: np.ndarray,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Expected (range, label) at pixels (azimuth a, elevation r) for poses (P, 3) x,y,yaw:
    two (P, A, R) arrays, range 0 / label -1 where the ray returns nothing."""
    args, order = _kernel_args(grid, poses, z_sensor, azimuths, elevations, max_range)
    rng, lab = _render_kernel(*args)
    back = np.argsort(order)
    return rng[:, :, back], lab[:, :, back]


def score(
    grid: MapGrid,
    poses: np.ndarray,
    z_sensor: float,
    azimuths: np.ndarray,
    elevations: np.ndarray,
    max_range: float,
    obs_range: np.ndarray,
    obs_labels: np.ndarray,
    *,
    clip: float = 2.0,
    label_scale: float = 0.0,
    ignore: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose mean pixel differences (d_range, d_label) against observed (A, R) pixels.

    d_range: mean of min(|r_obs - r_exp|, clip) / clip over observed returns (no expected
    return counts as ``max_range``). d_label: mean label disagreement over observed pixels
    whose label is not ignored: 1 for a different label (``label_scale`` = 0) or
    min(|l_obs - l_exp| / label_scale, 1), eq. (2)'s literal index difference (``label_scale``
    > 0); an expected pixel with no return counts 1.
    """
    args, order = _kernel_args(grid, poses, z_sensor, azimuths, elevations, max_range)
    obs_range = np.asarray(obs_range)[:, order]
    obs_labels = np.asarray(obs_labels)[:, order]
    if ignore is None:
        ignore = np.zeros(1, dtype=np.bool_)
    obs_l = np.asarray(obs_labels, dtype=np.int16)
    n_lab = max(int(obs_l.max(initial=0)) + 1, len(ignore))
    ign = np.zeros(n_lab, dtype=np.bool_)
    ign[: len(ignore)] = ignore
    return _score_kernel(
        *args,
        np.ascontiguousarray(obs_range, dtype=np.float32),
        np.ascontiguousarray(obs_l),
        float(clip),
        float(label_scale),
        ign,
    )
