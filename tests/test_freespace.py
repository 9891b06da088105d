"""The threaded exact free-space update (mapping.freespace) against the serial cast and a
brute-force per-ray traversal."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from mapweave.geometry import make_pose, so3_exp
from mapweave.mapping import SemanticVoxelMap, integrate, traverse


def _maps(scans, monkeypatch, max_range=50.0):
    out = []
    for threaded in (False, True):
        monkeypatch.setattr(integrate, "THREADED_EXACT", threaded)
        m = SemanticVoxelMap(0.2, 4, max_range=max_range)
        for pts, T, p in scans:
            m.integrate(pts, T, p)
        out.append(m)
    return out


def _assert_identical(a, b):
    sa, sb = a.state(), b.state()
    for k in sa:  # same voxels, same slot order, same log-odds and class rows, bit for bit
        assert np.array_equal(sa[k], sb[k]), k


def _synthetic(n_scans=3, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    scans = []
    for s in range(n_scans):
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = d * rng.uniform(1.0, 30.0, (n, 1))
        pts[:50] *= 3.0  # beyond max_range: truncated rays
        T = make_pose(so3_exp(rng.normal(0, 0.3, 3)), np.array([0.7 * s, 0.1, 0.05]))
        p = rng.dirichlet(np.ones(4), n).astype(np.float32)
        scans.append((pts.astype(np.float32), T, p))
    return scans


@pytest.mark.parametrize("threads", [1, 2])
def test_threaded_exact_matches_serial_on_synthetic_scans(monkeypatch, threads):
    monkeypatch.setattr(integrate, "ADAPTIVE_THREADS", False)  # these threads, whatever the load
    old = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        ref, new = _maps(_synthetic(), monkeypatch, max_range=40.0)
    finally:
        numba.set_num_threads(old)
    assert len(new) > 10000
    _assert_identical(ref, new)


def test_threaded_exact_frees_exactly_the_traversed_voxels(monkeypatch):
    rng = np.random.default_rng(3)
    d = rng.normal(size=(300, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 6.0, (300, 1))
    monkeypatch.setattr(integrate, "THREADED_EXACT", True)
    m = SemanticVoxelMap(0.2, 4, max_range=0.0)
    m.integrate(pts, np.eye(4))
    hits = {tuple(v) for v in np.floor(pts / 0.2).astype(int)}
    passed = {tuple(v) for p in pts for v in traverse(np.zeros(3), p, 0.2)}
    free = passed - hits
    vox = m.voxels()
    got_free = {tuple(v) for v in np.floor(m.centers_of(vox.keys) / 0.2).astype(int)}
    assert got_free == free | hits
    occ = vox.occupancy
    assert np.sum(occ < 0.5) == len(free) and np.sum(occ > 0.5) == len(hits)


def test_threaded_exact_matches_serial_on_real_scans(semantickitti_seq, monkeypatch):
    files = sorted((semantickitti_seq / "velodyne").glob("*.bin"))[:2]
    rng = np.random.default_rng(1)
    scans = []
    for i, f in enumerate(files):
        pts = np.fromfile(f, np.float32).reshape(-1, 4)[:, :3]
        T = make_pose(np.eye(3), np.array([0.8 * i, 0.0, 0.0]))
        scans.append((pts, T, rng.dirichlet(np.ones(4), len(pts)).astype(np.float32)))
    ref, new = _maps(scans, monkeypatch)
    assert len(new) > 500_000
    _assert_identical(ref, new)


def test_thread_count_leaves_out_cores_busy_with_other_work():
    assert integrate.threads_for(2, running=1, cores=2) == 2  # only this thread runs
    assert integrate.threads_for(2, running=2, cores=2) == 1  # one core busy elsewhere
    assert integrate.threads_for(2, running=5, cores=2) == 1  # never below one
    assert integrate.threads_for(4, running=3, cores=16) == 4  # never above the setting
    assert integrate.threads_for(8, running=11, cores=16) == 6


def _walk_list(ends, skip, origin):
    """freespace._walk over rays in voxel units (bitset box spanning rays and origin)."""
    from mapweave.mapping import freespace
    from mapweave.mapping.hashgrid import unpack_keys

    cells = np.floor(np.vstack([ends, origin])).astype(np.int64)
    lo, hi = cells.min(axis=0), cells.max(axis=0)
    bits, box = integrate._scan_bitset(lo, hi)
    out = np.empty(int(freespace.ray_steps(ends, origin).sum()), dtype=np.int64)
    o = freespace._walk(ends, skip, origin, 0, len(ends), bits, box, out, 0)
    return [tuple(v) for v in unpack_keys(out[:o])]


def test_walk_on_hand_checked_rays():
    origin = np.array([0.5, 0.5, 0.5])
    # along x; a diagonal through voxel corners (ties go to x, then y); an end in the
    # origin's voxel; the first ray's end voxel is a hit (skipped)
    ends = np.array([[2.5, 0.5, 0.5], [2.0, 2.0, 0.5], [0.9, 0.1, 0.7]])
    got = _walk_list(ends, np.array([True, False, False]), origin)
    assert got == [(1, 0, 0), (0, 0, 0), (2, 2, 0), (1, 2, 0), (1, 1, 0), (0, 1, 0)]


def test_walk_matches_the_reference_traversal_on_degenerate_rays():
    from mapweave.mapping.raycast import _traverse

    rng = np.random.default_rng(5)
    origin = np.array([0.25, 0.5, 0.0])  # on voxel faces and edges
    ends = np.round(rng.uniform(-12, 12, (600, 3)) * 2) / 2  # half-integers: ties everywhere
    ends[:100, 1:] = origin[1:]  # axis-parallel
    ends[100:200, 2] = origin[2]  # in a plane of the grid
    ends[200:300] = origin + (ends[200:300] - origin) * 1e-3  # in or next to the origin voxel
    ends[300:400, 0] = ends[300:400, 1] + 0.25  # 45 degrees, through edges
    skip = rng.random(len(ends)) < 0.5
    ref, seen = [], set()
    for e, s in zip(ends, skip, strict=True):
        path = [tuple(v) for v in _traverse(e, origin)]
        for v in path[1:] if s else path:
            if v not in seen:
                seen.add(v)
                ref.append(v)
    assert _walk_list(ends, skip, origin) == ref
