"""SemanticVoxelMap, ray casting and submaps against hand-computed and analytic ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.geometry import inv, make_pose, so3_exp, transform_points
from mapweave.mapping import (
    SemanticVoxelMap,
    SubmapCollection,
    load_map,
    load_submaps,
    save_map,
    save_submaps,
    traverse,
)

C3 = 3


def eq8(p_prev: float, p_meas: float, p0: float = 0.5) -> float:
    """Paper 004 eq. (8), written out as printed (odds form)."""
    return 1.0 / (1.0 + (1 - p_meas) / p_meas * (1 - p_prev) / p_prev * p0 / (1 - p0))


def eq9(p_prev: np.ndarray, z: np.ndarray, p0: float) -> np.ndarray:
    """Paper 004 eq. (9) per class, as printed."""
    return 1.0 / (1.0 + (1 - z) / z * (1 - p_prev) / p_prev * p0 / (1 - p0))


def unit_map(**kw) -> SemanticVoxelMap:
    return SemanticVoxelMap(1.0, C3, **kw)


P_IN_5 = np.array([[5.5, 0.5, 0.5]])  # inside voxel (5, 0, 0) of a 1 m grid
P_IN_10 = np.array([[10.5, 0.5, 0.5]])
ORIGIN = make_pose(t=[0.5, 0.5, 0.5])  # sensor in the centre of voxel (0, 0, 0)


def test_eq8_two_hits_and_one_miss():
    m = unit_map()
    m.integrate(P_IN_5 - 0.5, ORIGIN)
    m.integrate(P_IN_5 - 0.5, ORIGIN)
    m.integrate(P_IN_10 - 0.5, ORIGIN)  # its ray passes through voxel 5: a miss
    expected = eq8(eq8(eq8(0.5, 0.7), 0.7), 0.4)
    assert expected == pytest.approx(0.78400, abs=1e-5)  # 1 / (1 + (3/7)^2 * 1.5)
    assert m.occupancy_of(P_IN_5)[0] == pytest.approx(expected, abs=1e-6)
    assert m.occupancy_of(P_IN_10)[0] == pytest.approx(0.7, abs=1e-6)
    for x in (1.5, 4.5, 7.5):  # passed once (first scans' rays end at 5)
        n_miss = 3 if x < 5 else 1
        want = 1 / (1 + (0.6 / 0.4) ** n_miss)
        assert m.occupancy_of(np.array([[x, 0.5, 0.5]]))[0] == pytest.approx(want, abs=1e-6)


def test_eq8_clamping_and_hit_wins_within_a_scan():
    m = unit_map()
    for _ in range(20):
        m.integrate(P_IN_5 - 0.5, ORIGIN)
    assert m.occupancy_of(P_IN_5)[0] == pytest.approx(0.97, abs=1e-6)
    for _ in range(20):
        m.integrate(P_IN_10 - 0.5, ORIGIN)
    assert m.occupancy_of(P_IN_5)[0] == pytest.approx(0.12, abs=1e-6)
    m2 = unit_map()
    m2.integrate(np.vstack([P_IN_5, P_IN_10]) - 0.5, ORIGIN)  # voxel 5: hit and passed
    assert m2.occupancy_of(P_IN_5)[0] == pytest.approx(0.7, abs=1e-6)


Z1 = np.array([[0.6, 0.3, 0.1]], dtype=np.float32)
Z2 = np.array([[0.5, 0.2, 0.3]], dtype=np.float32)


def test_eq9_categorical_two_observations():
    m = unit_map()
    m.integrate(P_IN_5 - 0.5, ORIGIN, Z1)
    m.integrate(P_IN_5 - 0.5, ORIGIN, Z2)
    known, q = m.lookup(P_IN_5)
    assert known[0]
    # posterior ∝ prior (uniform) * z1 * z2 = (0.30, 0.06, 0.03) / 0.39
    np.testing.assert_allclose(
        q.probabilities[0], [0.30 / 0.39, 0.06 / 0.39, 0.03 / 0.39], atol=2e-3
    )
    assert q.labels[0] == 0


def test_eq9_binary_model_is_the_printed_formula():
    m = unit_map(semantic_model="binary")
    m.integrate(P_IN_5 - 0.5, ORIGIN, Z1)
    m.integrate(P_IN_5 - 0.5, ORIGIN, Z2)
    p0 = 1 / 3
    p = eq9(eq9(np.full(3, p0), Z1[0].astype(float), p0), Z2[0].astype(float), p0)
    _, q = m.lookup(P_IN_5)
    np.testing.assert_allclose(q.probabilities[0], p / p.sum(), atol=2e-3)


def test_points_of_one_scan_in_one_voxel():
    pts = np.array([[5.3, 0.4, 0.5], [5.7, 0.6, 0.5]]) - 0.5
    z = np.vstack([Z1, Z2])
    mean, prod = unit_map(point_fusion="mean"), unit_map(point_fusion="product")
    mean.integrate(pts, ORIGIN, z)
    prod.integrate(pts, ORIGIN, z)
    np.testing.assert_allclose(mean.lookup(P_IN_5)[1].probabilities[0], (Z1 + Z2)[0] / 2, atol=2e-3)
    np.testing.assert_allclose(
        prod.lookup(P_IN_5)[1].probabilities[0], [0.30 / 0.39, 0.06 / 0.39, 0.03 / 0.39], atol=2e-3
    )
    assert mean.occupancy_of(P_IN_5)[0] == pytest.approx(0.7, abs=1e-6)  # one update per scan


def test_compact_probabilities_with_mask():
    pts = np.vstack([P_IN_5, P_IN_10]) - 0.5
    m = unit_map()
    m.integrate(pts, ORIGIN, Z2, mask=np.array([False, True]))  # one row for one masked point
    known, q = m.lookup(np.vstack([P_IN_5, P_IN_10]))
    assert known.all()
    assert q.labels.tolist() == [-1, 0]
    np.testing.assert_allclose(q.probabilities[1], Z2[0], atol=2e-3)


def test_interleaved_voxels_masks_and_truncated_rays():
    """Class rows reach their own voxels when hits of several voxels interleave with an
    unlabelled hit and a labelled point beyond max_range (no hit, its row unused)."""
    pts = np.array(
        [
            [5.3, 0.5, 0.5],  # voxel (5, 0, 0), row Z1
            [0.5, 5.5, 0.5],  # voxel (0, 5, 0), unlabelled
            [30.5, 0.5, 0.5],  # beyond max_range: truncated at x = 20.5, no hit; row Z2
            [5.7, 0.5, 0.6],  # voxel (5, 0, 0), row Z2
            [0.5, 5.2, 0.5],  # voxel (0, 5, 0), row Z1
        ]
    )
    mask = np.array([True, False, True, True, True])
    m = unit_map(max_range=20.0)
    m.integrate(pts - 0.5, ORIGIN, np.vstack([Z1, Z2, Z2, Z1]), mask=mask)
    known, q = m.lookup(np.array([[5.5, 0.5, 0.5], [0.5, 5.5, 0.5], [19.5, 0.5, 0.5]]))
    assert known.all()
    np.testing.assert_allclose(q.probabilities[0], (Z1 + Z2)[0] / 2, atol=2e-3)
    np.testing.assert_allclose(q.probabilities[1], Z1[0], atol=2e-3)
    assert q.labels.tolist() == [0, 0, -1]
    assert q.occupancy.tolist() == pytest.approx([0.7, 0.7, 0.4], abs=1e-6)
    assert not m.lookup(np.array([[21.5, 0.5, 0.5]]))[0][0]  # beyond the truncated ray
    assert m.num_semantic == 2


def wall_scene(x_wall: float = 5.1, spacing: float = 0.05):
    y, z = np.meshgrid(np.arange(-1, 1, spacing) + 0.0123, np.arange(-1, 1, spacing) + 0.0171)
    return np.stack([np.full(y.size, x_wall), y.ravel(), z.ravel()], axis=1)


@pytest.mark.parametrize("opts", [{}, {"discretize": True}, {"max_ray_collisions": 4}])
def test_wall_ray_casting(opts):
    m = SemanticVoxelMap(0.2, C3, **opts)
    sensor = make_pose(t=[0.1, 0.1, 0.1])  # centre of voxel (0, 0, 0)
    m.integrate(wall_scene() - 0.1, sensor)
    occ = m.occupied()
    assert len(occ) > 0
    np.testing.assert_allclose(np.unique(occ.centers[:, 0]), [5.1])  # the wall's voxel column
    along = np.stack([np.arange(0.1, 5.0, 0.2), np.full(25, 0.1), np.full(25, 0.1)], axis=1)
    assert np.all(m.occupancy_of(along) < 0.5)  # between sensor and wall: free
    behind = along + [5.4, 0, 0]
    known, _ = m.lookup(behind)
    assert not known.any()  # behind the wall: never observed
    assert np.all(m.occupancy_of(behind) == 0.5)


def test_max_range_truncates_rays():
    m = SemanticVoxelMap(0.2, C3, max_range=10.0)
    m.integrate(np.array([[30.0, 0.0, 0.0]]), make_pose(t=[0.1, 0.1, 0.1]))
    assert len(m.occupied()) == 0
    xs = m.voxels().centers[:, 0]
    assert xs.max() == pytest.approx(10.1) and xs.min() == pytest.approx(0.1)
    assert len(m) == 51  # voxels 0..50 along x, all freed once


def voxels_by_crossings(a: np.ndarray, b: np.ndarray, vs: float) -> set:
    """Ground truth: the voxel of the midpoint between consecutive grid-plane crossings."""
    a, b = a / vs, b / vs
    ts = [0.0, 1.0]
    for ax in range(3):
        lo, hi = sorted((a[ax], b[ax]))
        planes = np.arange(np.ceil(lo), np.floor(hi) + 1)
        if b[ax] != a[ax]:
            ts.extend((planes - a[ax]) / (b[ax] - a[ax]))
    ts = np.unique(np.clip(ts, 0, 1))
    mids = (ts[1:] + ts[:-1]) / 2
    return {tuple(v) for v in np.floor(a + mids[:, None] * (b - a)).astype(int)}


def test_traverse_matches_plane_crossings():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        vox = traverse(a, b, 0.2)
        assert {tuple(v) for v in vox} == voxels_by_crossings(a, b, 0.2)
        assert len(vox) == len({tuple(v) for v in vox})  # each voxel once
        assert np.all(np.abs(np.diff(vox, axis=0)).sum(axis=1) == 1)  # face-connected walk
        assert tuple(vox[0]) == tuple(np.floor(a / 0.2).astype(int))
        assert tuple(vox[-1]) == tuple(np.floor(b / 0.2).astype(int))


def test_growth_and_lookup_consistency():
    rng = np.random.default_rng(0)
    m = SemanticVoxelMap(0.2, 5, initial_capacity=16)
    for _ in range(3):
        d = rng.normal(size=(3000, 3))
        pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2, 15, (3000, 1))
        m.integrate(
            pts,
            make_pose(t=rng.uniform(-1, 1, 3)),
            rng.dirichlet(np.ones(5), 3000).astype(np.float32),
        )
    allv = m.voxels()
    assert len(allv) == len(m) > 10_000
    known, q = m.lookup(allv.centers)
    assert known.all()
    np.testing.assert_array_equal(q.keys, allv.keys)
    np.testing.assert_allclose(q.occupancy, allv.occupancy)
    assert len(np.unique(allv.keys)) == len(allv)


def test_hash_table_has_short_probes_on_dense_blocks():
    """A dense block of voxels (free space near the sensor) must not cluster in the table:
    linear probing at load 1/2 with a well-mixed hash needs ~0.5 extra probes per lookup."""
    from mapweave.mapping import hashgrid

    ijk = np.stack(np.meshgrid(*[np.arange(64)] * 2, np.arange(32), indexing="ij"), -1)
    keys = hashgrid.pack_keys(ijk.reshape(-1, 3) - 20)
    tkey, tslot = hashgrid.table_from_keys(keys)
    assert len(keys) / len(tkey) == 0.5
    mask = len(tkey) - 1
    home = np.array([hashgrid.hash_slot(k, mask) for k in keys[::7]])
    where = np.array([hashgrid.find(tkey, k) for k in keys[::7]])
    assert np.array_equal(tkey[where], keys[::7])
    assert np.mean((where - home) & mask) < 1.5
    np.testing.assert_array_equal(hashgrid.lookup(tkey, tslot, keys), np.arange(len(keys)))


def test_bad_input_is_reported():
    m = unit_map()
    with pytest.raises(InputError, match="points"):
        m.integrate(np.zeros((4, 2)))
    with pytest.raises(InputError, match="probabilities"):
        m.integrate(np.ones((4, 3)), None, np.ones((4, 2), np.float32))
    with pytest.raises(InputError, match="grid"):
        m.integrate(np.array([[3e6, 0, 0]]))
    with pytest.raises(InputError):
        SemanticVoxelMap(0.2, 3, p_hit=0.4)
    pts = np.array([[np.nan, 0, 0], [5.0, 0.0, 0.0]])
    m.integrate(pts, ORIGIN)  # the non-finite point is dropped, the other integrated
    assert m.occupancy_of(np.array([[5.5, 0.5, 0.5]]))[0] == pytest.approx(0.7, abs=1e-6)


def test_save_load_roundtrip(tmp_path):
    m = SemanticVoxelMap(0.2, C3, max_range=20.0)
    m.integrate(wall_scene(), None, np.tile(Z1, (len(wall_scene()), 1)))
    save_map(tmp_path / "m.npz", m)
    m2 = load_map(tmp_path / "m.npz")
    a, b = m.voxels(), m2.voxels()
    order_a, order_b = np.argsort(a.keys), np.argsort(b.keys)
    np.testing.assert_array_equal(a.keys[order_a], b.keys[order_b])
    np.testing.assert_allclose(a.occupancy[order_a], b.occupancy[order_b])
    np.testing.assert_allclose(a.probabilities[order_a], b.probabilities[order_b])
    assert m2.params == m.params and m2.scans == 1
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        load_map(tmp_path / "bad.npz")
    np.savez(tmp_path / "old.npz", format="mapweave.voxel_map", format_version=99)
    with pytest.raises(InputError, match="format_version"):
        load_map(tmp_path / "old.npz")


def _scene_submaps():
    A = make_pose(so3_exp(np.array([0.0, 0.0, 0.4])), [2.0, -1.0, 0.3])
    sc = SubmapCollection(voxel_size=0.2, num_classes=C3)
    sc.add(7, A)
    pts = wall_scene()
    sc.integrate(7, pts, A @ make_pose(t=[0.45, 0.0, 0.0]), np.tile(Z1, (len(pts), 1)))
    return sc, A, pts


def test_submaps_render_under_corrected_poses():
    sc, A, pts = _scene_submaps()
    r = sc.render()
    # the wall's points, seen from A moved 0.5 m forward, lie in the rendered voxels
    world_pts = transform_points(A @ make_pose(t=[0.45, 0.0, 0.0]), pts)
    local = transform_points(inv(A), world_pts)
    want = (np.floor(local / 0.2) + 0.5) * 0.2
    got = transform_points(inv(A), r.points)
    assert {tuple(v) for v in np.round(want, 6)} == {tuple(v) for v in np.round(got, 6)}
    assert np.all(r.labels == 0) and np.all(r.submap_ids == 7)
    B = make_pose(so3_exp(np.array([0.1, 0.0, -0.2])), [0.0, 4.0, 0.0]) @ A  # corrected
    r2 = sc.render({7: B})
    np.testing.assert_allclose(r2.points, transform_points(B @ inv(A), r.points), atol=1e-9)


def test_submaps_merge_and_roundtrip(tmp_path):
    sc, A, _ = _scene_submaps()
    sc.add(8, A)  # a second submap seeing the same wall from the same pose
    sc.integrate(
        8, wall_scene(), A @ make_pose(t=[0.45, 0.0, 0.0]), np.tile(Z2, (len(wall_scene()), 1))
    )
    T = make_pose(t=[1.0, 2.0, 0.4])  # whole voxels: the world grid matches the submaps'
    merged = sc.merge({7: T, 8: T})
    occ = merged.occupied()
    assert len(occ) == len(sc.submaps[7].occupied())
    rotated = sc.merge()  # under the anchors' rotation: resampled to nearest world voxels
    assert 0.5 * len(occ) < len(rotated.occupied()) <= len(occ)
    # evidence adds: two hits -> eq. (8) twice; classes multiply: z1 * z2 -> class 0
    assert np.median(occ.occupancy) == pytest.approx(eq8(eq8(0.5, 0.7), 0.7), abs=1e-3)
    np.testing.assert_allclose(
        np.median(occ.probabilities, axis=0), [0.30 / 0.39, 0.06 / 0.39, 0.03 / 0.39], atol=5e-3
    )
    save_submaps(tmp_path / "s.npz", sc)
    sc2 = load_submaps(tmp_path / "s.npz")
    assert sorted(sc2.submaps) == [7, 8]
    np.testing.assert_allclose(sc2.anchors[7], A)
    np.testing.assert_allclose(
        np.sort(sc2.render().points, axis=0), np.sort(sc.render().points, axis=0)
    )


def test_memory_per_voxel_on_a_real_scan(semantickitti_seq):
    scan = np.fromfile(semantickitti_seq / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)
    pts = scan[:, :3]
    probs = np.random.default_rng(0).dirichlet(np.ones(19), len(pts)).astype(np.float32)
    m = SemanticVoxelMap(0.2, 19, max_range=50.0)
    m.integrate(pts, None, probs)
    m.compact()
    assert len(m) > 100_000 and m.num_semantic > 10_000
    assert m.memory_bytes() / len(m) <= 64


# --------------------------------------------------------------------------- semantic chain
# An analytic scene: axis-aligned boxes with a class each (ground, wall, two boxes, a pole).
# Faces lie mid-voxel (0.1 + k 0.2) so that no point sits on a voxel boundary, where the map
# and this test's own voxel ground truth could round differently.
BOXES = [
    ((-100, -100, -1), (100, 100, -0.1), 0),
    ((15.1, -20.1, -0.1), (16.1, 20.1, 6.1), 1),
    ((5.1, -1.9, -0.1), (7.1, 0.1, 2.1), 2),
    ((8.1, 1.5, -0.1), (10.1, 3.5, 1.3), 3),
    ((6.1, 3.1, -0.1), (6.5, 3.5, 4.1), 4),
]
R_CAM_LIDAR = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
CAM_T = make_pose(R_CAM_LIDAR, [0.0, 0.08, -0.1])  # camera 10 cm ahead, 8 cm below the LiDAR


def cast_scene(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit distance (inf = none) and class (-1) of world rays, by the slab method."""
    best_t = np.full(len(dirs), np.inf)
    best_c = np.full(len(dirs), -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi, cls in BOXES:
            t1 = (np.array(lo) - origins) / dirs
            t2 = (np.array(hi) - origins) / dirs
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tn <= tf) & (tn > 1e-6) & (tn < best_t)
            best_t[hit], best_c[hit] = tn[hit], cls
    return best_t, best_c


def lidar_scan(T_world_lidar):
    az, el = np.meshgrid(np.radians(np.arange(-50, 50, 0.4)), np.radians(np.arange(-25, 5, 0.8)))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    dw = d @ T_world_lidar[:3, :3].T
    t, cls = cast_scene(np.broadcast_to(T_world_lidar[:3, 3], dw.shape), dw)
    ok = np.isfinite(t) & (t < 40)
    return (d[ok] * t[ok, None]).astype(np.float32), cls[ok]


def label_image(T_world_lidar, K, w, h):
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack(
        [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1
    ).reshape(-1, 3)
    T_world_cam = T_world_lidar @ inv(CAM_T)
    dw = rays @ T_world_cam[:3, :3].T
    _, cls = cast_scene(np.broadcast_to(T_world_cam[:3, 3], dw.shape), dw)
    return np.where(cls < 0, 255, cls).reshape(h, w)


def test_noisy_segmentation_gives_accurate_voxel_labels():
    from mapweave.perception.projection import SemanticProjector
    from mapweave.perception.segmentation_source import LabelImageSource
    from mapweave.types import CameraFrame, CameraModel

    W, H = 320, 180
    K = np.array([[160.0, 0, 160], [0, 160, 90], [0, 0, 1]])
    cam = CameraModel(W, H, K, T_cam_lidar=CAM_T)
    source = LabelImageSource(5, error_rate=0.3, confidence=0.7, seed=11)
    projector = SemanticProjector()
    m = SemanticVoxelMap(0.2, 5, max_range=40.0)
    world_pts, world_cls, right, seen_in = [], [], [], []
    views = [(x, y, yaw) for x in (0.0, 1.0, 2.0, 3.0) for y, yaw in ((-0.5, 0.05), (0.5, -0.05))]
    for i, (x, y, yaw) in enumerate(views):
        T = make_pose(so3_exp(np.array([0.0, 0.0, yaw])), [x, y, 1.5])
        pts, cls = lidar_scan(T)
        frame = CameraFrame(
            float(i), np.zeros((H, W, 3), np.uint8), cam, labels=label_image(T, K, W, H), index=i
        )
        sem = projector.label(pts, cam, source.probabilities(frame))
        m.integrate(pts, T, sem.labelled_probabilities, sem.mask)
        right.append(sem.labels[sem.mask] == cls[sem.mask])
        world_pts.append(transform_points(T, pts.astype(np.float64)))
        world_cls.append(cls)
        seen_in.append(np.full(len(cls), i))
    point_acc = np.concatenate(right).mean()
    # ground truth per voxel: the majority true class of the points that fell in it
    keys = m.keys_of(np.concatenate(world_pts))
    cls = np.concatenate(world_cls)
    uk, inv_idx = np.unique(keys, return_inverse=True)
    votes = np.zeros((len(uk), 5), int)
    np.add.at(votes, (inv_idx, cls), 1)
    occ = m.occupied()
    labelled = occ.labels >= 0
    v = votes[np.searchsorted(uk, occ.keys[labelled])]
    right_voxel = occ.labels[labelled] == v.argmax(axis=1)
    voxel_acc = right_voxel.mean()
    pairs = np.unique(np.stack([inv_idx, np.concatenate(seen_in)]), axis=1)[0]
    n_views = np.bincount(pairs, minlength=len(uk))[np.searchsorted(uk, occ.keys[labelled])]
    well_seen = n_views >= 6  # voxels hit in at least 6 of the 8 views
    print(
        f"per-point source accuracy {point_acc:.3f}, voxel label accuracy {voxel_acc:.3f} "
        f"({labelled.sum()} labelled voxels; {right_voxel[well_seen].mean():.3f} on the "
        f"{well_seen.sum()} hit in >= 6 views)"
    )
    assert 0.6 < point_acc < 0.75  # 30 % of pixels wrong, plus edge effects
    assert labelled.sum() > 2000
    assert voxel_acc > point_acc + 0.15  # far voxels seen once cannot beat the source
    assert right_voxel[well_seen].mean() > 0.94  # ~ a 6-view majority vote at 70 %: ~4 % wrong


def test_stamp_only_deduplication_matches_bitset(monkeypatch):
    from mapweave.mapping import integrate

    pts = wall_scene()
    ref = SemanticVoxelMap(0.2, C3)
    ref.integrate(pts, make_pose(t=[0.1, 0.1, 0.1]))
    monkeypatch.setattr(integrate, "MAX_BITSET_BITS", 0)  # as for a scan spanning a huge box
    m = SemanticVoxelMap(0.2, C3)
    m.integrate(pts, make_pose(t=[0.1, 0.1, 0.1]))
    a, b = ref.voxels(), m.voxels()
    ia, ib = np.argsort(a.keys), np.argsort(b.keys)
    np.testing.assert_array_equal(a.keys[ia], b.keys[ib])
    np.testing.assert_allclose(a.occupancy[ia], b.occupancy[ib])


def test_empty_and_unlabelled_scans():
    m = unit_map()
    m.integrate(np.zeros((0, 3)), ORIGIN, np.zeros((0, C3), np.float32))
    assert len(m) == 0 and m.scans == 1
    m.integrate(P_IN_5 - 0.5, ORIGIN, np.zeros((0, C3), np.float32), mask=np.array([False]))
    known, q = m.lookup(P_IN_5)
    assert known[0] and q.labels[0] == -1 and m.num_semantic == 0
    assert len(m.occupied()) == 1


def test_every_voxel_map_knob_is_a_mapping_setting_with_the_same_choices():
    """map_kwargs reads the VoxelMapParams fields from the ``mapping`` section by name: each one
    is a setting there, the modes with the same Literal choices, the semantic models those the
    class update knows."""
    from dataclasses import fields
    from typing import get_args, get_type_hints

    from mapweave.config import MappingConfig, SemanticModel
    from mapweave.mapping import VoxelMapParams, map_kwargs, semantics

    section = MappingConfig.model_fields
    hints = get_type_hints(VoxelMapParams)
    for f in fields(VoxelMapParams):
        assert f.name in section
        if f.name in ("semantic_model", "point_fusion"):
            assert section[f.name].annotation == hints[f.name]
    assert set(semantics.MODELS) == set(get_args(SemanticModel))
    kw = map_kwargs(MappingConfig())
    m = SemanticVoxelMap(**kw)
    assert m.params == {k: v for k, v in kw.items() if k not in ("voxel_size", "num_classes")}
    with pytest.raises(TypeError):
        SemanticVoxelMap(0.2, 3, no_such_knob=1)
