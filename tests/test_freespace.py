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
