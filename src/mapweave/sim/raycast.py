"""Vectorised ray casting against a :class:`~mapweave.sim.world.World` (numba, one core).

Rays walk a uniform 2D grid over xy (a 2D DDA); in each cell only the primitives overlapping the
cell are tested, and the walk stops as soon as the nearest hit lies inside the cell walked so far.
Primitives spanning much of the world (ground, garage ceiling) are tested once per ray before
the walk. Cells whose tallest primitive is below the ray's lowest point in the cell are skipped,
so rays towards the sky end quickly. Intersections are exact (analytic) in float64.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mapweave.sim.world import World

EPS = 1e-6


@njit(cache=True, inline="always")
def _hit_box(p, ox, oy, oz, dx, dy, dz):
    t0, t1 = -1e30, 1e30
    o = (ox, oy, oz)
    d = (dx, dy, dz)
    for a in range(3):
        lo, hi = p[a], p[a + 3]
        if abs(d[a]) < 1e-15:
            if o[a] < lo or o[a] > hi:
                return np.inf
        else:
            ta, tb = (lo - o[a]) / d[a], (hi - o[a]) / d[a]
            if ta > tb:
                ta, tb = tb, ta
            t0, t1 = max(t0, ta), min(t1, tb)
            if t0 > t1:
                return np.inf
    return t0 if t0 > EPS else np.inf


@njit(cache=True, inline="always")
def _hit_cylinder(p, ox, oy, oz, dx, dy, dz):
    cx, cy, r, z0, z1 = p[0], p[1], p[2], p[3], p[4]
    best = np.inf
    fx, fy = ox - cx, oy - cy
    a = dx * dx + dy * dy
    if a > 1e-15:
        b = fx * dx + fy * dy
        c = fx * fx + fy * fy - r * r
        disc = b * b - a * c
        if disc >= 0:
            t = (-b - np.sqrt(disc)) / a
            if t > EPS and z0 <= oz + t * dz <= z1:
                best = t
    if abs(dz) > 1e-15:
        for zc in (z0, z1):
            t = (zc - oz) / dz
            if EPS < t < best:
                hx, hy = fx + t * dx, fy + t * dy
                if hx * hx + hy * hy <= r * r:
                    best = t
    return best


@njit(cache=True, inline="always")
def _hit_sphere(p, ox, oy, oz, dx, dy, dz):
    fx, fy, fz = ox - p[0], oy - p[1], oz - p[2]
    b = fx * dx + fy * dy + fz * dz
    c = fx * fx + fy * fy + fz * fz - p[3] * p[3]
    disc = b * b - c
    if disc < 0:
        return np.inf
    t = -b - np.sqrt(disc)
    return t if t > EPS else np.inf


@njit(cache=True, inline="always")
def _hit_quad(p, ox, oy, oz, dx, dy, dz):
    nx, ny, nz = p[3], p[4], p[5]
    den = nx * dx + ny * dy + nz * dz
    if abs(den) < 1e-12:
        return np.inf
    t = (nx * (p[0] - ox) + ny * (p[1] - oy) + nz * (p[2] - oz)) / den
    if t <= EPS:
        return np.inf
    hx, hy, hz = ox + t * dx - p[0], oy + t * dy - p[1], oz + t * dz - p[2]
    ux, uy, uz = p[6], p[7], p[8]
    vx, vy, vz = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux
    if abs(hx * ux + hy * uy + hz * uz) > p[9] or abs(hx * vx + hy * vy + hz * vz) > p[10]:
        return np.inf
    return t


@njit(cache=True, inline="always")
def _hit(kind, p, ox, oy, oz, dx, dy, dz):
    if kind == 0:
        return _hit_box(p, ox, oy, oz, dx, dy, dz)
    if kind == 1:
        return _hit_cylinder(p, ox, oy, oz, dx, dy, dz)
    if kind == 2:
        return _hit_sphere(p, ox, oy, oz, dx, dy, dz)
    return _hit_quad(p, ox, oy, oz, dx, dy, dz)


@njit(cache=True)
def _cast(
    orig, dirs, tmax, kinds, params, global_ids, lo, cell, nx, ny, start, items, zmax, out_t, out_id
):
    ztop = zmax.max()
    for r in range(orig.shape[0]):
        ox, oy, oz = orig[r, 0], orig[r, 1], orig[r, 2]
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        best, bid = tmax[r], -1
        for g in global_ids:
            t = _hit(kinds[g], params[g], ox, oy, oz, dx, dy, dz)
            if t < best:
                best, bid = t, g
        # clip the ray to the grid's xy rectangle
        te, tx = 0.0, best
        gx0, gy0 = lo[0], lo[1]
        gx1, gy1 = gx0 + nx * cell, gy0 + ny * cell
        for o, d, a0, a1 in ((ox, dx, gx0, gx1), (oy, dy, gy0, gy1)):
            if abs(d) < 1e-15:
                if o < a0 or o > a1:
                    te = 1e30
            else:
                ta, tb = (a0 - o) / d, (a1 - o) / d
                if ta > tb:
                    ta, tb = tb, ta
                te, tx = max(te, ta), min(tx, tb)
        if te <= tx:
            px, py = ox + te * dx, oy + te * dy
            ix = min(max(int((px - gx0) / cell), 0), nx - 1)
            iy = min(max(int((py - gy0) / cell), 0), ny - 1)
            sx = 1 if dx > 0 else -1
            sy = 1 if dy > 0 else -1
            ddx = cell / abs(dx) if abs(dx) > 1e-15 else 1e30
            ddy = cell / abs(dy) if abs(dy) > 1e-15 else 1e30
            if abs(dx) > 1e-15:
                nxt_x = (gx0 + (ix + (1 if dx > 0 else 0)) * cell - ox) / dx
            else:
                nxt_x = 1e30
            if abs(dy) > 1e-15:
                nxt_y = (gy0 + (iy + (1 if dy > 0 else 0)) * cell - oy) / dy
            else:
                nxt_y = 1e30
            tcur = te
            while True:
                texit = min(nxt_x, nxt_y)
                c = ix * ny + iy
                zlow = min(oz + dz * tcur, oz + dz * min(texit, best))
                if zlow <= zmax[c]:
                    for k in range(start[c], start[c + 1]):
                        i = items[k]
                        t = _hit(kinds[i], params[i], ox, oy, oz, dx, dy, dz)
                        if t < best:
                            best, bid = t, i
                if best <= texit or texit >= tx:
                    break
                if dz > 0 and oz + dz * texit > ztop:
                    break
                if nxt_x < nxt_y:
                    ix += sx
                    nxt_x += ddx
                    if ix < 0 or ix >= nx:
                        break
                else:
                    iy += sy
                    nxt_y += ddy
                    if iy < 0 or iy >= ny:
                        break
                tcur = texit
        out_t[r] = best if bid >= 0 else np.inf
        out_id[r] = bid


@njit(cache=True)
def normal_one(k, p, x, y, z, dx, dy, dz):
    """Unit normal of primitive (kind ``k``, params ``p``) at hit (x, y, z) of ray (dx, dy, dz)."""
    nx = ny = nz = 0.0
    if k == 0:
        best, axis, sgn = 1e30, 0, 1.0
        q = (x, y, z)
        for a in range(3):
            for sg, v in ((-1.0, p[a]), (1.0, p[a + 3])):
                dd = abs(q[a] - v)
                if dd < best:
                    best, axis, sgn = dd, a, sg
        if axis == 0:
            nx = sgn
        elif axis == 1:
            ny = sgn
        else:
            nz = sgn
    elif k == 1:
        if abs(z - p[4]) < 1e-6:
            nz = 1.0
        elif abs(z - p[3]) < 1e-6:
            nz = -1.0
        else:
            nx, ny = x - p[0], y - p[1]
            nn = np.sqrt(nx * nx + ny * ny) + 1e-12
            nx, ny = nx / nn, ny / nn
    elif k == 2:
        nx, ny, nz = (x - p[0]) / p[3], (y - p[1]) / p[3], (z - p[2]) / p[3]
    else:
        nx, ny, nz = p[3], p[4], p[5]
        if nx * dx + ny * dy + nz * dz > 0:
            nx, ny, nz = -nx, -ny, -nz
    return nx, ny, nz


@njit(cache=True)
def _normals(ids, pts, dirs, kinds, params, out):
    for r in range(ids.shape[0]):
        i = ids[r]
        if i >= 0:
            out[r, 0], out[r, 1], out[r, 2] = normal_one(
                kinds[i],
                params[i],
                pts[r, 0],
                pts[r, 1],
                pts[r, 2],
                dirs[r, 0],
                dirs[r, 1],
                dirs[r, 2],
            )


def cast_rays(
    world: World, origins: np.ndarray, dirs: np.ndarray, max_range: float | np.ndarray = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray: distance ``t`` (inf for none) and primitive id (-1 for none).

    ``dirs`` must be unit vectors (the distance is then in metres); ``origins`` is (M, 3) or (3,).
    """
    a = world.finalize()
    dirs = np.ascontiguousarray(dirs, dtype=np.float64).reshape(-1, 3)
    m = len(dirs)
    orig = np.ascontiguousarray(np.broadcast_to(np.asarray(origins, np.float64), (m, 3)))
    tmax = np.ascontiguousarray(np.broadcast_to(np.asarray(max_range, np.float64), (m,)))
    out_t = np.empty(m)
    out_id = np.empty(m, dtype=np.int64)
    _cast(
        orig,
        dirs,
        tmax,
        a["kinds"],
        a["params"],
        a["global_ids"],
        a["grid_lo"],
        a["cell"],
        a["nx"],
        a["ny"],
        a["cell_start"],
        a["cell_items"],
        a["cell_zmax"],
        out_t,
        out_id,
    )
    return out_t, out_id


def surface_normals(
    world: World, ids: np.ndarray, points: np.ndarray, dirs: np.ndarray
) -> np.ndarray:
    """Unit normals at hit points (facing the ray for quads; outward for solids); 0 for misses."""
    a = world.finalize()
    out = np.zeros((len(ids), 3))
    _normals(
        np.ascontiguousarray(ids, dtype=np.int64),
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(dirs, dtype=np.float64).reshape(-1, 3),
        a["kinds"],
        a["params"],
        out,
    )
    return out


def distance_to_surfaces(world: World, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Exact unsigned distance of each point to the nearest primitive surface (for checks)."""
    a = world.finalize()
    kinds, params = a["kinds"], a["params"]
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    best = np.full(len(pts), np.inf)
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk, None, :]
        for kind, fn in ((0, _dist_box), (1, _dist_cylinder), (2, _dist_sphere), (3, _dist_quad)):
            sel = params[kinds == kind]
            if len(sel):
                best[s : s + chunk] = np.minimum(best[s : s + chunk], fn(p, sel[None]).min(axis=1))
    return best


def _dist_box(p, q):
    lo, hi = q[..., 0:3], q[..., 3:6]
    out = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
    inside = np.minimum(p - lo, hi - p).min(axis=-1)
    return np.where(out > 0, out, np.abs(inside))


def _dist_cylinder(p, q):
    dr = np.hypot(p[..., 0] - q[..., 0], p[..., 1] - q[..., 1]) - q[..., 2]
    dz = np.maximum(q[..., 3] - p[..., 2], p[..., 2] - q[..., 4])
    out = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0))
    return np.where((dr > 0) | (dz > 0), out, np.minimum(-dr, -dz))


def _dist_sphere(p, q):
    return np.abs(np.linalg.norm(p - q[..., 0:3], axis=-1) - q[..., 3])


def _dist_quad(p, q):
    d = p - q[..., 0:3]
    n, u = q[..., 3:6], q[..., 6:9]
    v = np.cross(n, u)
    a = np.abs((d * u).sum(-1)) - q[..., 9]
    b = np.abs((d * v).sum(-1)) - q[..., 10]
    h = (d * n).sum(-1)
    return np.sqrt(np.maximum(a, 0) ** 2 + np.maximum(b, 0) ** 2 + h * h)
