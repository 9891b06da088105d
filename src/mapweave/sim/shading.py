"""Surface appearance at hit points: albedo for the camera, reflectivity and dropout for LiDAR.

One function serves both sensors, so what the camera sees (a window, a sign's text, a tape
marker) is what the LiDAR measures there. Procedural patterns are deterministic functions of the
world position (no randomness at render time):

- ``facade``: a grid of windows (glass: dark, low reflectivity, 50 % dropout) 3 m apart on
  floors of 3.2 m above the ground floor, and a door every 12 m at street level;
- ``noise`` / ``asphalt``: the albedo modulated by a hashed value noise on a 0.2 m lattice
  (gives images and intensities some texture to track);
- quads with a texture (text signs): the texture image looked up at the hit's (u, v); the back
  of a sign is plain metal. :func:`surface_one` (LiDAR, one point per beam) takes the nearest
  texel; the camera filters over the pixel's footprint with :func:`texture_area` on a mip-map
  pyramid (built once per finalised world), as a real pixel integrates light over its area.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mapweave.sim.textures import mip_pyramid
from mapweave.sim.world import MATERIALS, World

_ALBEDO = np.array([m.color for m in MATERIALS])
_REFL = np.array([m.reflectivity for m in MATERIALS])
_DROP = np.array([m.dropout for m in MATERIALS])
GLASS_C, GLASS_R, GLASS_D = np.array([0.12, 0.16, 0.22]), 0.05, 0.5
_PCODE = np.array(
    [("plain", "noise", "asphalt", "facade", "tape").index(m.pattern) for m in MATERIALS],
    dtype=np.int64,
)
DOOR = np.array([0.30, 0.18, 0.10])


def surface(
    world: World, ids: np.ndarray, points: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Albedo (M, 3) in [0, 1], LiDAR reflectivity (M,) and dropout probability (M,) per hit.

    ``ids`` must all be valid primitive ids (no misses).
    """
    m = len(ids)
    albedo, refl, drop = np.empty((m, 3)), np.empty(m), np.empty(m)
    _surface_kernel(
        np.ascontiguousarray(ids, np.int64),
        np.ascontiguousarray(points, np.float64),
        np.ascontiguousarray(normals, np.float64),
        surface_tables(world),
        albedo,
        refl,
        drop,
    )
    return albedo, refl, drop


def _pack_textures(textures: list[np.ndarray]) -> dict:
    sizes = [t.shape[0] * t.shape[1] for t in textures]
    off = np.r_[0, np.cumsum(sizes)].astype(np.int64)
    data = (
        np.concatenate([t.reshape(-1, 3) for t in textures])
        if textures
        else np.zeros((1, 3), np.uint8)
    )
    return dict(
        tex_data=np.ascontiguousarray(data, np.uint8),
        tex_off=off,
        tex_w=np.array([t.shape[1] for t in textures] or [1], np.int64),
        tex_h=np.array([t.shape[0] for t in textures] or [1], np.int64),
        **_pack_mips(textures),
    )


def _pack_mips(textures: list[np.ndarray]) -> dict:
    """All textures' mip levels in one float32 (N, 3) array, addressed per (texture, level)."""
    pyramids = [mip_pyramid(t) for t in textures] or [[np.zeros((1, 1, 3), np.float32)]]
    nlev = max(len(p) for p in pyramids)
    off, mw, mh = (np.zeros((len(pyramids), nlev), np.int64) for _ in range(3))
    chunks, n = [], 0
    for k, pyr in enumerate(pyramids):
        for level, img in enumerate(pyr):
            off[k, level], mh[k, level], mw[k, level] = n, img.shape[0], img.shape[1]
            chunks.append(img.reshape(-1, 3))
            n += img.shape[0] * img.shape[1]
    return dict(
        mip_data=np.ascontiguousarray(np.concatenate(chunks), np.float32),
        mip_off=off,
        mip_w=mw,
        mip_h=mh,
        mip_n=np.array([len(p) for p in pyramids], np.int64),
    )


@njit(cache=True)
def _hash(x, y, z):
    h = (
        np.sin(
            np.floor(x * 5.0) * 12.9898 + np.floor(y * 5.0) * 78.233 + np.floor(z * 5.0) * 37.719
        )
        * 43758.5453
    )
    return h - np.floor(h)


@njit(cache=True)
def quad_uv(p, dx, dy, dz):
    """Texture (u, v) in [0, 1] of the in-plane offset (dx, dy, dz) from quad ``p``'s centre."""
    qx, qy, qz, ux, uy, uz = p[3], p[4], p[5], p[6], p[7], p[8]
    vx, vy, vz = qy * uz - qz * uy, qz * ux - qx * uz, qx * uy - qy * ux
    uu = (dx * ux + dy * uy + dz * uz) / (2 * p[9]) + 0.5
    vv = (dx * vx + dy * vy + dz * vz) / (2 * p[10]) + 0.5
    return uu, vv


@njit(cache=True)
def _bilinear(mip, off, w, h, uu, vv, out):
    """Add the bilinear sample at (uu, vv) of one mip level (texel centres at (k + 0.5) / w)."""
    x, y = uu * w - 0.5, (1.0 - vv) * h - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    c0, c1 = min(max(x0, 0), w - 1), min(max(x0 + 1, 0), w - 1)
    r0, r1 = min(max(y0, 0), h - 1), min(max(y0 + 1, 0), h - 1)
    for c in range(3):
        top = mip[off + r0 * w + c0, c] * (1 - fx) + mip[off + r0 * w + c1, c] * fx
        bot = mip[off + r1 * w + c0, c] * (1 - fx) + mip[off + r1 * w + c1, c] * fx
        out[c] += top * (1 - fy) + bot * fy


@njit(cache=True)
def texture_area(t, uu, vv, ju, jv, ku, kv, mip, mip_off, mip_w, mip_h, mip_n, out):
    """Mean colour (into ``out``, [0, 1]) of texture ``t`` over a pixel's footprint.

    (ju, jv) and (ku, kv) are d(u, v)/d(column) and d(u, v)/d(row) at the pixel, so the pixel's
    footprint is the parallelogram they span around (uu, vv). Approximate box filter: a grid of
    bilinear taps at the centres of an ``na x nb`` split of that parallelogram, on the mip level
    whose texel is about 1/4 of the footprint's shorter side (at most 1/8 of the longer one,
    at least one level-0 texel), so each tap averages ~1/4 of the footprint and the taps tile
    it. Up to 16 x 8 taps; one bilinear tap when the texture is magnified.
    """
    w0, h0 = mip_w[t, 0], mip_h[t, 0]
    la, lb = np.hypot(ju * w0, jv * h0), np.hypot(ku * w0, kv * h0)  # level-0 texels per pixel
    if la < lb:
        ju, jv, ku, kv, la, lb = ku, kv, ju, jv, lb, la
    lod = int(np.floor(np.log2(max(lb / 4.0, la / 8.0, 1.0))))
    lod = min(max(lod, 0), mip_n[t] - 1)
    texel = 2.0**lod
    na = min(16, max(1, int(np.ceil(la / texel - 1e-6))))
    nb = min(8, max(1, int(np.ceil(lb / texel - 1e-6))))
    off, w, h = mip_off[t, lod], mip_w[t, lod], mip_h[t, lod]
    acc = np.zeros(3)
    for i in range(na):
        a = (i + 0.5) / na - 0.5
        for j in range(nb):
            b = (j + 0.5) / nb - 0.5
            _bilinear(mip, off, w, h, uu + a * ju + b * ku, vv + a * jv + b * kv, acc)
    for c in range(3):
        out[c] = acc[c] / (na * nb * 255.0)


@njit(cache=True)
def surface_one(i, x, y, z, nx, ny, nz, tables):
    """(r, g, b, reflectivity, dropout) of primitive ``i`` at (x, y, z) with normal n;
    ``tables`` is :func:`surface_tables`' tuple (one argument, so the LiDAR and camera kernels
    pass the world's surface arrays without spelling out all eleven)."""
    mats, texids, params, alb_t, refl_t, drop_t, pcode, tex, tex_off, tex_w, tex_h = tables
    m = mats[i]
    c0, c1, c2 = alb_t[m, 0], alb_t[m, 1], alb_t[m, 2]
    rf, dp = refl_t[m], drop_t[m]
    pc = pcode[m]
    if pc == 1 or pc == 2 or pc == 3:  # noise, asphalt, facade
        h = _hash(x, y, z)
        c0, c1, c2 = c0 * (0.82 + 0.36 * h), c1 * (0.82 + 0.36 * h), c2 * (0.82 + 0.36 * h)
        rf = rf * (0.85 + 0.3 * h)
    if pc == 3 and abs(nz) < 0.5:
        s = y if abs(nx) > abs(ny) else x
        fs = (s / 3.0) % 1.0
        fz = ((z - 0.5) / 3.2) % 1.0
        fd = (s / 12.0) % 1.0
        if z > 3.7 and 0.2 < fs < 0.8 and 0.25 < fz < 0.8:
            c0, c1, c2, rf, dp = GLASS_C[0], GLASS_C[1], GLASS_C[2], GLASS_R, GLASS_D
        elif z < 2.3 and 0.44 < fd < 0.56:
            c0, c1, c2 = DOOR[0], DOOR[1], DOOR[2]
    t = texids[i]
    if t >= 0:
        p = params[i]
        dx, dy, dz = x - p[0], y - p[1], z - p[2]
        qx, qy, qz = p[3], p[4], p[5]
        if nx * qx + ny * qy + nz * qz > 0:  # front side
            uu, vv = quad_uv(p, dx, dy, dz)
            w, hh = tex_w[t], tex_h[t]
            col = min(max(int(uu * w), 0), w - 1)
            row = min(max(int((1.0 - vv) * hh), 0), hh - 1)
            k = tex_off[t] + row * w + col
            c0, c1, c2 = tex[k, 0] / 255.0, tex[k, 1] / 255.0, tex[k, 2] / 255.0
            rf = rf * (0.4 + 0.6 * (c0 + c1 + c2) / 3.0)  # dark ink reflects less
    return min(c0, 1.0), min(c1, 1.0), min(c2, 1.0), min(rf, 1.0), dp


@njit(cache=True)
def _surface_kernel(ids, pts, nrm, tables, albedo, refl, drop):
    for r in range(ids.shape[0]):
        c0, c1, c2, rf, dp = surface_one(
            ids[r], pts[r, 0], pts[r, 1], pts[r, 2], nrm[r, 0], nrm[r, 1], nrm[r, 2], tables
        )
        albedo[r, 0], albedo[r, 1], albedo[r, 2], refl[r], drop[r] = c0, c1, c2, rf, dp


def surface_tables(world: World) -> tuple:
    """The arrays :func:`surface_one` needs after ``i, x, y, z, nx, ny, nz``, as one tuple:
    materials, texture ids, params, albedo, reflectivity, dropout and pattern code per
    material, then the packed textures (data, offsets, widths, heights)."""
    a = world.finalize()
    if "tex_data" not in a:
        a.update(_pack_textures(world.textures))
    return (
        a["materials"],
        a["texture_ids"],
        a["params"],
        _ALBEDO,
        _REFL,
        _DROP,
        _PCODE,
        a["tex_data"],
        a["tex_off"],
        a["tex_w"],
        a["tex_h"],
    )


def mip_tables(world: World) -> tuple:
    """The pyramid arrays :func:`texture_area` needs after the footprint (cached per finalise)."""
    surface_tables(world)
    a = world.finalize()
    return a["mip_data"], a["mip_off"], a["mip_w"], a["mip_h"], a["mip_n"]
