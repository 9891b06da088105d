"""Free-space ray casting: 3D DDA (Amanatides & Woo 1987) over a hashed voxel grid, in numba.

Coordinates here are in voxel units (metres / voxel_size), so voxel (i, j, k) is the unit cube
``[i, i+1) x [j, j+1) x [k, k+1)``. A ray is walked from its END towards the sensor origin: every
voxel the segment passes through is visited once, in order, ending at the origin's voxel. The
end voxel is skipped for rays that end in a measured point (that voxel is a hit, not free).

Per-scan deduplication follows OctoMap's ``insertPointCloud``: each voxel gets at most one
update per scan, and a voxel hit in this scan is never marked free by another ray (occupied
wins), using a per-voxel stamp (``2 s + 1`` = hit in scan s, ``2 s + 2`` = freed in scan s).

``max_collisions > 0`` turns on the fast mode (voxblox's "fast" integrator idea): a ray stops
once it has met that many consecutive voxels already freed by earlier rays of the same scan,
because near the sensor the rays converge and the rest of its path has almost surely been
freed already. This is approximate: a few voxels near the origin that only this ray would have
reached are not updated. ``max_collisions = 0`` is the exact traversal.
"""

from __future__ import annotations

import numba
import numpy as np

from mapweave.mapping.hashgrid import (
    KEY_BITS,
    KEY_MASK,
    KEY_OFFSET,
    PREFETCH_AHEAD,
    find,
    hash_slot,
    prefetch,
)


@numba.njit(cache=True)
def _pack(i, j, k):
    return ((i + KEY_OFFSET) << (2 * KEY_BITS)) | ((j + KEY_OFFSET) << KEY_BITS) | (k + KEY_OFFSET)


@numba.njit(cache=True)
def _unpack(key):
    """The voxel coordinates (i, j, k) of a key (:func:`_pack`'s inverse)."""
    return (
        ((key >> (2 * KEY_BITS)) & KEY_MASK) - KEY_OFFSET,
        ((key >> KEY_BITS) & KEY_MASK) - KEY_OFFSET,
        (key & KEY_MASK) - KEY_OFFSET,
    )


@numba.njit(cache=True)
def _get_or_insert(tkey, tslot, logodds, stamp, sem_idx, n, key):
    h = find(tkey, key)
    if tkey[h] >= 0:
        return tslot[h]
    s = n[0]
    tkey[h] = key
    tslot[h] = s
    logodds[s] = 0.0
    stamp[s] = 0
    sem_idx[s] = -1
    n[0] = s + 1
    return s


@numba.njit(cache=True)
def _bit_of(box, i, j, k):
    """Word and mask of voxel (i, j, k) in the scan bitset.

    The bitset is the box ``box[0:3] .. box[0:3] + box[3:6] - 1`` in x-major order (bit
    ``((i - x0) * ny + (j - y0)) * nz + (k - z0)``): a step along one axis moves the bit by a
    fixed stride, so a walk can follow its bit with one addition per step
    (:func:`mapweave.mapping.freespace._walk`).
    """
    b = ((i - box[0]) * box[4] + (j - box[1])) * box[5] + (k - box[2])
    return b >> 6, np.uint64(1) << np.uint64(b & 63)


@numba.njit(cache=True)
def _test_and_set(bits, box, i, j, k):
    """Set the bit of voxel (i, j, k) in the scan's bitset; returns whether it was set."""
    w, m = _bit_of(box, i, j, k)
    old = bits[w]
    bits[w] = old | m
    return (old & m) != 0


@numba.njit(cache=True)
def mark_hits(tkey, tslot, logodds, stamp, sem_idx, n, hit_ijk, hit_stamp, bits, box):
    """Insert the hit voxels, stamp them for this scan and set their bits in the scan bitset.

    Returns the distinct hit voxels in first-hit order, as slots (U,) and keys (U,), and the
    index of each hit's voxel among them (H,). A hit in the voxel of the hit before it (most
    duplicates: neighbours along a scan line) is recognised at once, other duplicates in a
    scan-local table (key -> index), so every hit knows its voxel without a map lookup; the
    distinct voxels are then looked up in (or added to) the map, in first-hit order.
    """
    H = len(hit_ijk)
    hkey = np.empty(H, dtype=np.int64)
    runs = 0
    for r in range(H):
        hkey[r] = _pack(hit_ijk[r, 0], hit_ijk[r, 1], hit_ijk[r, 2])
        runs += r == 0 or hkey[r] != hkey[r - 1]
    size = 16
    while size < 2 * runs:
        size *= 2
    mask = np.int64(size - 1)
    lkey = np.full(size, -1, dtype=np.int64)
    lidx = np.empty(size, dtype=np.int32)
    slots = np.empty(H, dtype=np.int64)
    keys = np.empty(H, dtype=np.int64)
    voxel = np.empty(H, dtype=np.int64)
    use_bits = box[6] != 0
    u = 0
    for r in range(H):
        key = hkey[r]
        if r > 0 and key == hkey[r - 1]:
            voxel[r] = voxel[r - 1]
            continue
        h = hash_slot(key, mask)
        seen = (
            _test_and_set(bits, box, hit_ijk[r, 0], hit_ijk[r, 1], hit_ijk[r, 2])
            if use_bits
            else True
        )
        if seen:  # (without a bitset: maybe) an earlier hit's voxel
            while lkey[h] >= 0 and lkey[h] != key:
                h = (h + 1) & mask
            if lkey[h] == key:
                voxel[r] = lidx[h]
                continue
        else:
            while lkey[h] >= 0:
                h = (h + 1) & mask
        lkey[h], lidx[h], voxel[r] = key, u, u
        keys[u] = key
        u += 1
    tmask = np.int64(len(tkey) - 1)
    for q in range(u):  # map lookups apart, prefetching: their cache misses overlap
        if q + PREFETCH_AHEAD < u:
            p = hash_slot(keys[q + PREFETCH_AHEAD], tmask)
            prefetch(tkey, p)
            prefetch(tslot, p)
        s = _get_or_insert(tkey, tslot, logodds, stamp, sem_idx, n, keys[q])
        stamp[s] = hit_stamp
        slots[q] = s
    return slots[:u], keys[:u], voxel


@numba.njit(cache=True)
def _axis_setup(e, c, o):
    """Step, first boundary parameter and boundary spacing along one axis of ray e -> o."""
    d = o - e
    if d > 0:
        return 1, (c + 1 - e) / d, 1.0 / d
    if d < 0:
        return -1, (c - e) / d, -1.0 / d
    return 0, np.inf, np.inf


@numba.njit(cache=True, inline="always")
def _dda_step(c0, c1, c2, tm0, tm1, tm2, n0, n1, n2, s0, s1, s2, td0, td1, td2):
    """One Amanatides-Woo step: along the axis whose boundary comes first, never past the
    target (ties go to x, then y). Shared by every walker so all traverse the same voxels."""
    if n0 > 0 and (n1 == 0 or tm0 <= tm1) and (n2 == 0 or tm0 <= tm2):
        return c0 + s0, c1, c2, tm0 + td0, tm1, tm2, n0 - 1, n1, n2
    if n1 > 0 and (n2 == 0 or tm1 <= tm2):
        return c0, c1 + s1, c2, tm0, tm1 + td1, tm2, n0, n1 - 1, n2
    return c0, c1, c2 + s2, tm0, tm1, tm2 + td2, n0, n1, n2 - 1


@numba.njit(cache=True)
def cast_rays(
    tkey,
    tslot,
    logodds,
    stamp,
    sem_idx,
    n,
    max_entries,
    ends,
    origin,
    skip_end,
    start,
    hit_stamp,
    miss_stamp,
    l_miss,
    l_min,
    max_collisions,
    bits,
    box,
):
    """Free-space update along rays ``ends[r] -> origin`` (voxel units), from ray ``start``.

    Returns the index of the first ray not processed: ``len(ends)`` when all are done, less when
    the next ray could push the voxel count past ``max_entries`` (grow the storage and resume).
    ``bits``/``box`` is the scan's bitset of handled voxels over the box starting at voxel
    ``box[0:3]`` of ``box[3:6]`` voxels (see :func:`_bit_of`; ``box[6] = 0``: no bitset, stamps
    alone deduplicate).
    """
    use_bits = box[6] != 0
    g0, g1, g2 = int(np.floor(origin[0])), int(np.floor(origin[1])), int(np.floor(origin[2]))
    for r in range(start, len(ends)):
        c0, c1, c2 = int(np.floor(ends[r, 0])), int(np.floor(ends[r, 1])), int(np.floor(ends[r, 2]))
        n0, n1, n2 = abs(g0 - c0), abs(g1 - c1), abs(g2 - c2)
        nsteps = n0 + n1 + n2
        if n[0] + nsteps + 1 > max_entries:
            return r
        s0, tm0, td0 = _axis_setup(ends[r, 0], c0, origin[0])
        s1, tm1, td1 = _axis_setup(ends[r, 1], c1, origin[1])
        s2, tm2, td2 = _axis_setup(ends[r, 2], c2, origin[2])
        collisions = 0
        for k in range(nsteps + 1):
            if k > 0:
                c0, c1, c2, tm0, tm1, tm2, n0, n1, n2 = _dda_step(
                    c0, c1, c2, tm0, tm1, tm2, n0, n1, n2, s0, s1, s2, td0, td1, td2
                )
            elif skip_end[r]:
                continue
            if use_bits:
                w, m = _bit_of(box, c0, c1, c2)
                old = bits[w]
                if old & m:
                    collisions += 1
                    if max_collisions > 0 and collisions >= max_collisions:
                        break
                    continue
                bits[w] = old | m
            s = _get_or_insert(tkey, tslot, logodds, stamp, sem_idx, n, _pack(c0, c1, c2))
            st = stamp[s]
            if st == hit_stamp:
                continue
            if st == miss_stamp:
                collisions += 1
                if max_collisions > 0 and collisions >= max_collisions:
                    break
                continue
            collisions = 0
            stamp[s] = miss_stamp
            v = logodds[s] + l_miss
            logodds[s] = v if v > l_min else l_min
    return len(ends)


@numba.njit(cache=True)
def prepare_rays(pts, R, t, inv_vs, min_range, max_range):
    """Sensor-frame points -> map-frame ray ends in voxel units, in one pass.

    Returns ends (M, 3), ``skip_end`` (M,) (true: the ray ends in a measured point), the hit
    mask per input point (N,), the hits' voxel coordinates (H, 3) and the voxel box (lo, hi)
    spanned by the rays and the origin. Points not finite, at zero range or nearer than
    ``min_range`` are dropped; beyond ``max_range`` (> 0) a ray is truncated and is no hit.
    """
    N = len(pts)
    ends = np.empty((N, 3))
    skip = np.empty(N, dtype=np.bool_)
    hit = np.zeros(N, dtype=np.bool_)
    hit_ijk = np.empty((N, 3), dtype=np.int64)
    lo = np.floor(t * inv_vs).astype(np.int64)
    lo0, lo1, lo2 = lo[0], lo[1], lo[2]
    hi0, hi1, hi2 = lo0, lo1, lo2
    m = 0
    h = 0
    for i in range(N):  # (scalars, not 3-vectors: the compiler keeps them in registers)
        x, y, z = np.float64(pts[i, 0]), np.float64(pts[i, 1]), np.float64(pts[i, 2])
        r = np.sqrt(x * x + y * y + z * z)
        if not np.isfinite(r) or r <= 0.0 or r < min_range:
            continue
        f = max_range / r if (max_range > 0 and r > max_range) else 1.0
        e0 = (t[0] + f * (R[0, 0] * x + R[0, 1] * y + R[0, 2] * z)) * inv_vs
        e1 = (t[1] + f * (R[1, 0] * x + R[1, 1] * y + R[1, 2] * z)) * inv_vs
        e2 = (t[2] + f * (R[2, 0] * x + R[2, 1] * y + R[2, 2] * z)) * inv_vs
        c0, c1, c2 = int(np.floor(e0)), int(np.floor(e1)), int(np.floor(e2))
        ends[m, 0], ends[m, 1], ends[m, 2] = e0, e1, e2
        lo0, lo1, lo2 = min(lo0, c0), min(lo1, c1), min(lo2, c2)
        hi0, hi1, hi2 = max(hi0, c0), max(hi1, c1), max(hi2, c2)
        skip[m] = f == 1.0
        if f == 1.0:
            hit_ijk[h, 0], hit_ijk[h, 1], hit_ijk[h, 2] = c0, c1, c2
            hit[i] = True
            h += 1
        m += 1
    lo[0], lo[1], lo[2] = lo0, lo1, lo2
    hi = np.array([hi0, hi1, hi2], dtype=np.int64)
    return ends[:m], skip[:m], hit, hit_ijk[:h], lo, hi


@numba.njit(cache=True)
def _traverse(a, b):
    cur = np.floor(a).astype(np.int64)
    tgt = np.floor(b).astype(np.int64)
    nsteps = int(np.abs(tgt - cur).sum())
    out = np.empty((nsteps + 1, 3), dtype=np.int64)
    d = b - a
    stp = np.sign(d).astype(np.int64)
    tmax = np.full(3, np.inf)
    tdel = np.full(3, np.inf)
    for ax in range(3):
        if d[ax] > 0:
            tmax[ax], tdel[ax] = (cur[ax] + 1 - a[ax]) / d[ax], 1.0 / d[ax]
        elif d[ax] < 0:
            tmax[ax], tdel[ax] = (cur[ax] - a[ax]) / d[ax], -1.0 / d[ax]
    out[0] = cur
    for k in range(1, nsteps + 1):
        best = -1
        for ax in range(3):
            if cur[ax] != tgt[ax] and (best < 0 or tmax[ax] < tmax[best]):
                best = ax
        cur[best] += stp[best]
        tmax[best] += tdel[best]
        out[k] = cur
    return out


def traverse(start: np.ndarray, end: np.ndarray, voxel_size: float) -> np.ndarray:
    """Integer coordinates (K, 3) of the voxels the segment start -> end passes, in order.

    The same DDA as :func:`cast_rays`; for inspection and tests.
    """
    a = np.asarray(start, dtype=np.float64).reshape(3) / voxel_size
    b = np.asarray(end, dtype=np.float64).reshape(3) / voxel_size
    return _traverse(a, b)
