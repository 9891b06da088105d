"""Exact free-space update of one scan, multi-threaded: collect the free voxels, then update.

The same result as :func:`mapweave.mapping.raycast.cast_rays` in exact mode with a scan bitset
(every ray walked from its end to the sensor's voxel, each voxel freed at most once per scan,
hits never freed), bit for bit and in the same slot order, split in two phases:

1. **walk** (``numba.prange`` over contiguous chunks of the coherently ordered rays): each chunk
   walks its rays with the same DDA over its own copy of the scan bitset (hits pre-set) and
   lists the voxels it reaches first, in order. No hashing happens here, only bit tests
   (see :func:`_walk` for the cheaper but equivalent form of the DDA step).
2. **merge and update**: the chunk lists are concatenated in chunk order, a voxel of a later
   chunk dropped if an earlier chunk already listed it (tested in the first chunk's bitset).
   This is exactly the serial first-visit order, since a serial walk reaches chunk ``c``'s
   rays after all of chunk ``c - 1``'s. The distinct voxels are then looked up in the hash
   table in parallel (read-only); voxels already in the map get ``l_miss`` in parallel (they
   are distinct, so no two threads touch one slot), and the new ones are inserted serially,
   in list order, resuming each probe where the parallel lookup stopped. Both loops prefetch
   the table entries of the key ``PREFETCH_AHEAD`` places on, so the cache misses of
   successive lookups overlap.

Free voxels are not stamped: the scan bitset alone deduplicates them, and a voxel's stamp is
only ever compared with the current scan's hit stamp (0 = never hit, as for a new voxel).

With one thread this is one chunk: the walk phase is then a plain serial bitset walk, and the
lookups and inserts are one serial pass (:func:`update_or_insert`, prefetching too), which
gives the same slots and table as the two loops without probing a new key twice. Either way
the hashing runs once per distinct voxel, not once per ray step.
"""

from __future__ import annotations

import numba
import numpy as np

import mapweave.mapping.hashgrid as hashgrid
from mapweave.mapping.raycast import _axis_setup, _bit_of, _pack, _unpack


@numba.njit(cache=True)
def ray_steps(ends, origin):
    """Voxels (M,) int64 each ray ``ends[r] -> origin`` passes (its DDA step count + 1)."""
    g0, g1, g2 = int(np.floor(origin[0])), int(np.floor(origin[1])), int(np.floor(origin[2]))
    out = np.empty(len(ends), dtype=np.int64)
    for r in range(len(ends)):
        out[r] = (
            abs(g0 - int(np.floor(ends[r, 0])))
            + abs(g1 - int(np.floor(ends[r, 1])))
            + abs(g2 - int(np.floor(ends[r, 2])))
            + 1
        )
    return out


@numba.njit(cache=True)
def _walk(ends, skip_end, origin, r0, r1, bits, box, out, o):
    """Walk rays r0..r1-1, listing each voxel whose bit was clear into ``out[o:]``; returns the
    end of the list.

    The voxels, and their order, are those of ``raycast._dda_step`` (same boundary parameters,
    same additions, same tie rules), in a cheaper form: an axis whose steps are used up gets the
    boundary parameter ``inf``, which replaces the step counts in the comparisons (an axis with
    steps left always has a finite one), and the voxel's bit index in the x-major bitset moves
    by the axis' stride, so a step costs two comparisons and a few additions. test_freespace
    checks the lists against the serial walk and against a brute-force traversal.
    """
    g0, g1, g2 = int(np.floor(origin[0])), int(np.floor(origin[1])), int(np.floor(origin[2]))
    ny, nz = box[4], box[5]
    inf = np.inf
    for r in range(r0, r1):
        c0, c1, c2 = int(np.floor(ends[r, 0])), int(np.floor(ends[r, 1])), int(np.floor(ends[r, 2]))
        n0, n1, n2 = abs(g0 - c0), abs(g1 - c1), abs(g2 - c2)
        s0, tm0, td0 = _axis_setup(ends[r, 0], c0, origin[0])
        s1, tm1, td1 = _axis_setup(ends[r, 1], c1, origin[1])
        s2, tm2, td2 = _axis_setup(ends[r, 2], c2, origin[2])
        tm0 = tm0 if n0 > 0 else inf
        tm1 = tm1 if n1 > 0 else inf
        tm2 = tm2 if n2 > 0 else inf
        i0, i1 = s0 * ny * nz, s1 * nz
        b = ((c0 - box[0]) * ny + (c1 - box[1])) * nz + (c2 - box[2])
        if not skip_end[r]:  # (skip_end: the end voxel is a hit)
            w, m = b >> 6, np.uint64(1) << np.uint64(b & 63)
            if not bits[w] & m:
                bits[w] |= m
                out[o] = _pack(c0, c1, c2)
                o += 1
        for _ in range(n0 + n1 + n2):
            if tm0 <= tm1 and tm0 <= tm2:
                c0, b, n0 = c0 + s0, b + i0, n0 - 1
                tm0 = tm0 + td0 if n0 > 0 else inf
            elif tm1 <= tm2:
                c1, b, n1 = c1 + s1, b + i1, n1 - 1
                tm1 = tm1 + td1 if n1 > 0 else inf
            else:
                c2, b, n2 = c2 + s2, b + s2, n2 - 1
                tm2 = tm2 + td2 if n2 > 0 else inf
            w, m = b >> 6, np.uint64(1) << np.uint64(b & 63)
            old = bits[w]
            if old & m:
                continue
            bits[w] = old | m
            out[o] = _pack(c0, c1, c2)
            o += 1
    return o


@numba.njit(cache=True, parallel=True)
def collect_free(ends, skip_end, origin, bounds, offsets, bits, box, buf):
    """Distinct free voxel keys of the scan, in serial first-visit order (a view of ``buf``).

    Chunk ``c`` walks rays ``bounds[c]:bounds[c+1]`` into ``buf[offsets[c]:]`` (``offsets``:
    cumulative voxel counts, an upper bound of each chunk's list; ``buf`` holds at least
    ``offsets[-1]``, allocated by the caller: numpy backs large arrays with huge pages, which
    saves most of the page faults of first touching the list). ``bits`` (hits set) is chunk
    0's bitset and holds all listed voxels afterwards.
    """
    nc = len(bounds) - 1
    counts = np.zeros(nc, dtype=np.int64)
    copies = np.empty((max(nc - 1, 0), len(bits)), dtype=np.uint64)
    for c in numba.prange(nc):
        if c == 0:
            b = bits
        else:
            b = copies[c - 1]
            b[:] = bits
        counts[c] = _walk(ends, skip_end, origin, bounds[c], bounds[c + 1], b, box, buf, offsets[c])
    n = counts[0] - offsets[0]
    for c in range(1, nc):
        for p in range(offsets[c], counts[c]):
            key = buf[p]
            i, j, k = _unpack(key)
            w, m = _bit_of(box, i, j, k)
            old = bits[w]
            if old & m:
                continue
            bits[w] = old | m
            buf[n] = key
            n += 1
    return buf[:n]


@numba.njit(cache=True, parallel=True)
def update_known(tkey, tslot, logodds, keys, l_miss, l_min, pos):
    """Free the voxels of ``keys`` already in the map (in parallel). Fills ``pos`` (as long as
    ``keys``) with each key's table position, ``h`` where it is or ``-1 - h`` for a new key
    (``h``: the empty entry its probe stopped at); returns the indices of the new keys in list
    order."""
    mask = np.int64(len(tkey) - 1)
    for p in numba.prange(len(keys)):
        if p + hashgrid.PREFETCH_AHEAD < len(keys):
            q = hashgrid.hash_slot(keys[p + hashgrid.PREFETCH_AHEAD], mask)
            hashgrid.prefetch(tkey, q)
            hashgrid.prefetch(tslot, q)
        h = hashgrid.find(tkey, keys[p])
        if tkey[h] >= 0:
            pos[p] = h
            s = tslot[h]
            v = logodds[s] + l_miss
            logodds[s] = v if v > l_min else l_min
        else:
            pos[p] = -1 - h
    return np.flatnonzero(pos < 0)


@numba.njit(cache=True)
def insert_new(tkey, tslot, logodds, stamp, sem_idx, n, keys, pos, new, resume, l_miss, l_min):
    """Insert the new keys ``keys[new]``, in list order, as freed voxels. ``resume``: probe on
    from ``pos`` (the table has not been rebuilt since :func:`update_known`)."""
    mask = np.int64(len(tkey) - 1)
    v = np.float32(0.0) + l_miss
    v = v if v > l_min else l_min
    for q in range(len(new)):
        if q + hashgrid.PREFETCH_AHEAD < len(new):
            p = new[q + hashgrid.PREFETCH_AHEAD]
            h = -1 - pos[p] if resume else hashgrid.hash_slot(keys[p], mask)
            hashgrid.prefetch(tkey, h)
            hashgrid.prefetch(tslot, h)
        p = new[q]
        key = keys[p]
        h = -1 - pos[p] if resume else hashgrid.hash_slot(key, mask)
        while tkey[h] >= 0:  # probe on past keys inserted since the lookup
            h = (h + 1) & mask
        s = n[0]
        tkey[h] = key
        tslot[h] = s
        logodds[s] = v
        stamp[s] = 0
        sem_idx[s] = -1
        n[0] = s + 1


@numba.njit(cache=True)
def update_or_insert(
    tkey, tslot, logodds, stamp, sem_idx, n, max_entries, keys, start, l_miss, l_min
):
    """One thread's form of :func:`update_known` + :func:`insert_new`: the keys from
    ``start`` in one pass, each freed where it is or inserted (in list order, so the same slots
    and table). Returns the index of the first key not processed: ``len(keys)``, or less when
    the next insert would pass ``max_entries`` (grow the storage and resume)."""
    mask = np.int64(len(tkey) - 1)
    v_new = np.float32(0.0) + l_miss
    v_new = v_new if v_new > l_min else l_min
    for p in range(start, len(keys)):
        if p + hashgrid.PREFETCH_AHEAD < len(keys):
            q = hashgrid.hash_slot(keys[p + hashgrid.PREFETCH_AHEAD], mask)
            hashgrid.prefetch(tkey, q)
            hashgrid.prefetch(tslot, q)
        key = keys[p]
        h = hashgrid.find(tkey, key)
        if tkey[h] >= 0:
            s = tslot[h]
            v = logodds[s] + l_miss
            logodds[s] = v if v > l_min else l_min
            continue
        s = n[0]
        if s >= max_entries:
            return p
        tkey[h] = key
        tslot[h] = s
        logodds[s] = v_new
        stamp[s] = 0
        sem_idx[s] = -1
        n[0] = s + 1
    return len(keys)
