"""One scan into a SemanticVoxelMap: hits, free-space rays, then the class update.

Order within a scan (OctoMap's rule, each voxel updated at most once per scan):
1. voxels holding a point within range are stamped as hits;
2. rays from every point (truncated at ``max_range``) back to the sensor free the voxels they
   pass, except stamped hits and voxels already freed in this scan;
3. hit voxels get ``l_hit`` (clamped), and voxels with labelled points the eq. (9) update.

Step 2 in exact mode with a scan bitset (the default) runs through
:mod:`mapweave.mapping.freespace` (bitset walk in numba threads, then one hash lookup per
distinct voxel); the fast mode (``max_ray_collisions > 0``) and scans too large for a bitset
use the serial :func:`mapweave.mapping.raycast.cast_rays`. Both give the same map bit for bit.

Threads: a scan runs with numba's thread count, less the cores other processes keep busy at
that moment (:func:`scan_threads`; ``ADAPTIVE_THREADS = False`` turns this off). The map is the
same for any thread count.
"""

from __future__ import annotations

import logging
import os

import numba
import numpy as np

import mapweave.mapping.freespace as freespace
import mapweave.mapping.hashgrid as hashgrid
import mapweave.mapping.raycast as raycast
import mapweave.mapping.semantics as semantics
from mapweave.errors import InputError

log = logging.getLogger(__name__)

THREADED_EXACT = True  # exact mode through mapweave.mapping.freespace (False: the serial cast)
ADAPTIVE_THREADS = True  # fewer numba threads while other processes occupy the cores
MAX_BITSET_BITS = 1 << 29  # 64 MiB: per-scan "voxel handled" bitset, else stamps only


def _check_inputs(m, points, T, probabilities, mask):
    pts = np.asarray(points)
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"expected an (N, 3) array, got shape {pts.shape}", field="points")
    T = np.eye(4) if T is None else np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(
            f"sensor pose must be a finite 4x4 matrix, got shape {T.shape}", field="T_map_sensor"
        )
    if probabilities is not None:
        probabilities = np.asarray(probabilities)
        mask = (
            np.ones(len(pts), dtype=bool)
            if mask is None
            else np.asarray(mask, dtype=bool).reshape(-1)
        )
        if len(mask) != len(pts):
            raise InputError(f"mask has {len(mask)} entries for {len(pts)} points", field="mask")
        rows = (len(pts), int(mask.sum()))
        if (
            probabilities.ndim != 2
            or probabilities.shape[1] != m.num_classes
            or probabilities.shape[0] not in rows
        ):
            raise InputError(
                f"expected ({len(pts)} or {rows[1]} masked, {m.num_classes}) class "
                f"probabilities, got {probabilities.shape}",
                field="probabilities",
            )
        if probabilities.shape[0] == len(pts) and rows[1] < len(pts):
            probabilities = probabilities[mask]  # keep the masked rows only (compact form)
    return pts, T, probabilities, mask


def _discretize(ends, skip_end):
    """One ray per distinct end voxel, ending at the voxel centre (OctoMap's ``discretize``).

    Approximate: rays to different points of one end voxel pass through nearly, not exactly,
    the same voxels; this casts the one through the centre. A voxel is a hit end if any of its
    rays ends in a measured point.
    """
    ijk = np.floor(ends).astype(np.int64)
    keys = hashgrid.pack_keys(ijk)
    uniq, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    skip = np.zeros(len(uniq), dtype=bool)
    skip[inv[skip_end]] = True
    return ijk[first] + 0.5, skip


def _coherent_order(ends, origin_v):
    """Rays sorted by azimuth bins (~0.6 deg), then elevation: consecutive rays then walk
    neighbouring voxels, which keeps the bitset and the table in cache (~30 % faster)."""
    dx, dy, dz = (ends[:, a] - origin_v[a] for a in range(3))  # contiguous: numpy's SIMD loops
    az = np.arctan2(dy, dx)
    el = np.arctan2(dz, np.hypot(dx, dy))
    return np.argsort(np.floor((az + np.pi) * 100.0) + (el + np.pi / 2) / np.pi)


def _scan_bitset(lo, hi):
    """A zeroed bitset over the voxel box [lo, hi] of the scan, and its box descriptor."""
    box = np.zeros(7, dtype=np.int64)
    dims = hi - lo + 1
    nbits = float(np.prod(dims.astype(np.float64)))
    if nbits > MAX_BITSET_BITS:
        log.debug("scan spans %s voxels: deduplicating by stamps only", dims.tolist())
        return np.zeros(1, dtype=np.uint64), box
    box[:3], box[3:6], box[6] = lo, dims, 1
    return np.zeros(int(nbits) // 64 + 1, dtype=np.uint64), box


def _cast_exact(m, ends, skip_end, origin_v, bits, box):
    """Exact free-space update in two phases (:mod:`mapweave.mapping.freespace`), threaded."""
    steps = freespace.ray_steps(ends, origin_v)
    cum = np.concatenate([[0], np.cumsum(steps)])
    nc = max(1, min(numba.get_num_threads(), len(ends) // 1024))
    bounds = np.searchsorted(cum, np.linspace(0, cum[-1], nc + 1), side="left")
    bounds[0], bounds[-1] = 0, len(ends)
    buf = np.empty(cum[-1], dtype=np.int64)  # numpy: huge pages, fewer page faults
    keys = freespace.collect_free(ends, skip_end, origin_v, bounds, cum[bounds], bits, box, buf)
    l_miss, l_min = np.float32(m.l_miss), np.float32(m.l_min)
    if nc == 1:  # one pass (a second probe per new key costs more than one thread gains)
        _resumed(
            m,
            len(keys),
            lambda cap, start: freespace.update_or_insert(
                *_storage(m), cap, keys, start, l_miss, l_min
            ),
            lambda start: len(keys) - start,  # (at most this many are new)
        )
        return
    pos = np.empty(len(keys), dtype=np.int64)
    new = freespace.update_known(m._tkey, m._tslot, m._logodds, keys, l_miss, l_min, pos)
    table = m._tkey
    m._reserve(len(new))
    freespace.insert_new(*_storage(m), keys, pos, new, m._tkey is table, l_miss, l_min)


def _cast(m, ends, skip_end, origin_v, hit_stamp, miss_stamp, bits, box):
    """Free-space update of the serial cast (:func:`mapweave.mapping.raycast.cast_rays`)."""
    l_miss, l_min = np.float32(m.l_miss), np.float32(m.l_min)
    after_start = (hit_stamp, miss_stamp, l_miss, l_min, m.max_ray_collisions, bits, box)

    def run(max_entries, start):
        rays = (ends, origin_v, skip_end)
        return raycast.cast_rays(*_storage(m), max_entries, *rays, start, *after_start)

    _resumed(m, len(ends), run, lambda start: max(len(m), 1 << 16))


def _storage(m) -> tuple[np.ndarray, ...]:
    """The map's table and per-voxel arrays, in the order the kernels take them: table keys and
    slots, log-odds, stamps, class-row indices and the voxel count (a 1-array)."""
    return m._tkey, m._tslot, m._logodds, m._stamp, m._sem_idx, m._n


def _resumed(m, total: int, run, room) -> None:
    """Run a kernel that stops before it would fill the storage until its ``total`` items are
    done: ``run(max_entries, start)`` returns the first item not processed, and the storage
    then grows by ``room(start)`` voxels (read anew each round: growing replaces the arrays)."""
    start = 0
    while start < total:
        max_entries = min(len(m._logodds), int(len(m._tkey) * hashgrid.MAX_LOAD))
        start = run(max_entries, start)
        if start < total:
            m._reserve(room(start))


def _semantic_update(m, hit, mask, probs, hits, T):
    """Eq. (9) for the hit voxels with labelled points; ``hits``: what ``mark_hits`` returned;
    ``T`` the sensor pose (its origin is the viewpoint of :mod:`.semantics`' weighting)."""
    slots, keys, hit_voxel = hits
    m._reserve_sem(len(slots))
    angle = np.deg2rad(m.semantic_view_angle_deg)
    centers = m.centers_of(keys) if angle > 0 else None
    semantics.scan_update(
        m._sem_idx,
        m._sem,
        m._n_sem,
        hit,
        mask,
        probs,
        hit_voxel,
        slots,
        keys,
        model=semantics.MODELS[m.semantic_model],
        point_fusion=m.point_fusion,
        eps=m.likelihood_eps,
        floor=m.semantic_floor,
        views=m._sem_view,
        origin=T[:3, 3],
        centers=centers,
        view_angle=angle,
    )


def scan_threads(available: int) -> int:
    """Numba threads for one scan: ``available`` (numba's setting), fewer while other work
    keeps cores busy (``ADAPTIVE_THREADS``).

    Reads the number of runnable threads now (``/proc/loadavg``, Linux; elsewhere the setting
    is kept) and leaves out the cores those of other processes occupy, never going below 1: a
    parallel region only ends when its slowest thread does, and a thread that shares a core
    with a busy process makes the whole scan wait (on the shared 2-core machine at load 4,
    KITTI took 456 ms with 2 threads and 278 ms with 1). The map does not depend on the thread
    count (test_freespace), only the speed does.
    """
    if available <= 1 or not ADAPTIVE_THREADS:
        return available
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
        cores = len(os.sched_getaffinity(0))
    except (OSError, ValueError, IndexError, AttributeError):
        return available
    return threads_for(available, running, cores)


def threads_for(available: int, running: int, cores: int) -> int:
    """Threads to use of ``available`` when ``running`` threads are runnable on ``cores``
    cores, this (calling) thread among them: the cores the others leave free, at least 1."""
    return max(1, min(available, cores - (running - 1)))


def integrate_scan(m, points, T_map_sensor=None, probabilities=None, mask=None) -> None:
    """Integrate one scan into map ``m`` (``SemanticVoxelMap.integrate``): sensor-frame
    ``points`` (N, 3) observed from pose ``T_map_sensor`` in the map frame (None = identity),
    optional class ``probabilities`` (N, C) and a ``mask`` (N,) of the points that carry them
    (the probabilities then as (N, C) or as the masked rows only)."""
    pts, T, probabilities, mask = _check_inputs(m, points, T_map_sensor, probabilities, mask)
    available = numba.get_num_threads()
    threads = scan_threads(available)
    if threads != available:
        log.debug("other work keeps cores busy: %d of %d numba threads", threads, available)
        numba.set_num_threads(threads)
    try:
        _integrate(m, pts, T, probabilities, mask)
    finally:
        if threads != available:
            numba.set_num_threads(available)


def label_scan(m, points, T_map_sensor=None, probabilities=None, mask=None) -> None:
    """Class evidence of one scan without its occupancy (``SemanticVoxelMap.label``, arguments
    as for :func:`integrate_scan`): the eq. (9) update of the voxels the map already holds
    that receive a labelled point in range; no ray is cast, no occupancy changes and no voxel
    is added (points in voxels the map has not observed are skipped).

    For labelling more views than the scans integrated in full (``pipeline.label_every``):
    the free-space rays are most of a scan's cost, the class update is a small part of it."""
    pts, T, probabilities, mask = _check_inputs(m, points, T_map_sensor, probabilities, mask)
    if probabilities is None or not mask.any():
        return
    _, _, hit, hit_ijk, _, _ = raycast.prepare_rays(
        pts, T[:3, :3].copy(), T[:3, 3].copy(), 1.0 / m.voxel_size, m.min_range, m.max_range
    )
    slots = hashgrid.lookup(m._tkey, m._tslot, hashgrid.pack_keys(hit_ijk))
    known = slots >= 0
    hit[np.flatnonzero(hit)[~known]] = False  # only hits in observed voxels
    keys, first, hit_voxel = np.unique(
        hashgrid.pack_keys(hit_ijk[known]), return_index=True, return_inverse=True
    )
    if not len(keys):
        return
    _semantic_update(
        m, hit, mask, probabilities, (slots[known][first], keys, hit_voxel.reshape(-1)), T
    )


def _integrate(m, pts, T, probabilities, mask) -> None:
    ends, skip_end, hit, hit_ijk, lo, hi = raycast.prepare_rays(
        pts, T[:3, :3].copy(), T[:3, 3].copy(), 1.0 / m.voxel_size, m.min_range, m.max_range
    )
    hashgrid.pack_keys(np.vstack([lo, hi]))  # raises if the scan leaves the grid
    if len(ends) < len(pts):
        log.debug("dropped %d points (not finite or nearer than min_range)", len(pts) - len(ends))
    if m.discretize and len(ends):
        ends, skip_end = _discretize(ends, skip_end)
    origin_v = T[:3, 3] / m.voxel_size
    order = _coherent_order(ends, origin_v)
    ends, skip_end = np.take(ends, order, axis=0), skip_end[order]  # (take: 5x a fancy index)
    bits, box = _scan_bitset(lo, hi)
    hit_stamp, miss_stamp = 2 * m.scans + 1, 2 * m.scans + 2
    m._reserve(len(hit_ijk))
    hits = raycast.mark_hits(*_storage(m), hit_ijk, hit_stamp, bits, box)
    if THREADED_EXACT and m.max_ray_collisions == 0 and box[6] != 0 and len(ends):
        _cast_exact(m, ends, skip_end, origin_v, bits, box)
    else:
        _cast(m, ends, skip_end, origin_v, hit_stamp, miss_stamp, bits, box)
    slots = hits[0]
    m._logodds[slots] = np.minimum(m._logodds[slots] + np.float32(m.l_hit), np.float32(m.l_max))
    if probabilities is not None and len(slots) and mask.any():
        _semantic_update(m, hit, mask, probabilities, hits, T)
    m.scans += 1
