"""EM voxel association and Bayesian map fusion (paper 004 §IV-C) on synthetic maps.

Ground truth: a voxel world (road, two buildings, cars) with known labels. Each robot's local
map covers part of it, in the robot's own frame, with independent labelling errors (25% of the
voxels peak on a wrong class); the two maps overlap in the middle.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import FusionConfig
from mapweave.errors import InputError
from mapweave.fusion.em_fusion import (
    EMVoxelFusion,
    VoxelMapArrays,
    fuse_class_probs,
    fuse_occupancy,
    label_effects,
)
from mapweave.geometry import inv, make_pose, pose_distance, so3_exp, transform_points

VOXEL = 0.2
C = 5  # 0 road, 1 building, 2 car, 3 vegetation, 4 pole


def world(rng):
    """Voxel centres (cell centres of the 0.2 m lattice) and their true classes."""
    x, y = np.meshgrid(np.arange(0, 30, VOXEL), np.arange(-4, 4, VOXEL), indexing="ij")
    road = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    parts, labels = [road], [np.zeros(len(road), int)]
    for y0 in (-4.2, 4.2):  # facades
        xs, zs = np.meshgrid(np.arange(0, 30, VOXEL), np.arange(VOXEL, 4, VOXEL), indexing="ij")
        parts.append(np.column_stack([xs.ravel(), np.full(xs.size, y0), zs.ravel()]))
        labels.append(np.ones(xs.size, int))
    for _ in range(6):  # cars and trees as blocks
        c = np.round(np.array([rng.uniform(2, 28), rng.uniform(-3, 3), 0]) / VOXEL) * VOXEL
        g = (
            np.stack(
                np.meshgrid(*[np.arange(0, s, VOXEL) for s in (1.6, 1.0, 1.2)], indexing="ij"), -1
            ).reshape(-1, 3)
            + c
            + [0, 0, VOXEL]
        )
        parts.append(g)
        labels.append(np.full(len(g), rng.choice([2, 3, 4])))
    pts = np.round(np.concatenate(parts) / VOXEL).astype(np.int64)
    _, keep = np.unique(pts, axis=0, return_index=True)
    return np.concatenate(parts)[keep] + VOXEL / 2, np.concatenate(labels)[keep]


def local_map(centers, labels, mask, T_world_local, rng, error_rate=0.25):
    """A robot's map of the voxels in ``mask``: noisy labels, in the robot's own frame.

    As in paper 004's Table I, a false label is less confident than a true one and the true
    class keeps some probability: wrong peaks get +U(0.5, 2) (true class +U(0.3, 1)), right
    peaks +U(1, 4), on top of U(0.05, 1) per class, then normalised.
    """
    n = int(mask.sum())
    lab = labels[mask]
    wrong = rng.random(n) < error_rate
    peak = np.where(wrong, (lab + rng.integers(1, C, n)) % C, lab)
    q = rng.uniform(0.05, 1.0, (n, C))
    rows = np.arange(n)
    q[rows, peak] += np.where(wrong, rng.uniform(0.5, 2.0, n), rng.uniform(1.0, 4.0, n))
    q[rows[wrong], lab[wrong]] += rng.uniform(0.3, 1.0, int(wrong.sum()))
    q /= q.sum(axis=1, keepdims=True)
    occ = rng.uniform(0.6, 0.95, n)
    return VoxelMapArrays(transform_points(inv(T_world_local), centers[mask]), occ, q)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    centers, labels = world(rng)
    T_a = make_pose(so3_exp([0, 0, 0.3]), [1.0, 2.0, 0.0])  # T_world_a
    T_b = make_pose(so3_exp([0, 0, 2.5]), [25.0, -3.0, 0.5])  # T_world_b
    in_a, in_b = centers[:, 0] < 20, centers[:, 0] > 10
    map_a = local_map(centers, labels, in_a, T_a, rng)
    map_b = local_map(centers, labels, in_b, T_b, rng)
    return centers, labels, in_a, in_b, T_a, T_b, map_a, map_b


def test_eq18_eq19_by_hand():
    # occupancy: odds 0.7/0.3 * 0.8/0.2 / 1 = 28/3 -> p = 28/31
    assert fuse_occupancy(np.array([0.7]), np.array([0.8]))[0] == pytest.approx(28 / 31, 1e-5)
    a, b = np.array([[0.6, 0.3, 0.1]]), np.array([[0.7, 0.2, 0.1]])
    # per class odds_a * odds_b / odds(1/3) with odds(1/3) = 0.5, then normalised
    odds = np.array([1.5 * (7 / 3) / 0.5, (3 / 7) * 0.25 / 0.5, (1 / 9) * (1 / 9) / 0.5])
    p = odds / (1 + odds)
    assert fuse_class_probs(a, b, model="binary")[0] == pytest.approx(p / p.sum(), rel=1e-5)


def test_table_one_false_negative_is_corrected():
    """Robot 1 says road (0.638), robot 2 says car (0.973): fused label car (Table I)."""
    q1 = np.array([[0.638, 0.30, 0.062]])  # road, car, other
    q2 = np.array([[0.02, 0.973, 0.007]])
    fused = fuse_class_probs(q1, q2)
    assert fused.argmax() == 1 and fused[0, 1] > 0.9
    eff = label_effects(q1, q2, fused, np.array([1]))
    assert eff["corrected"] == 1 and eff["corrupted"] == 0


def test_table_two_true_positive_is_strengthened():
    q1, q2 = np.array([[0.695, 0.2, 0.105]]), np.array([[0.773, 0.15, 0.077]])
    fused = fuse_class_probs(q1, q2)
    assert fused[0, 0] > 0.773
    assert label_effects(q1, q2, fused, np.array([0]))["strengthened"] == 1


def _fused_overlap_accuracy(fused, centers, labels, overlap):
    """Label accuracy of the fused map on the true overlap voxels (nearest fused voxel)."""
    from scipy.spatial import cKDTree

    d, idx = cKDTree(fused.centers).query(centers[overlap])
    assert np.all(d < 0.05)
    return float(np.mean(fused.labels[idx] == labels[overlap]))


@pytest.mark.parametrize("pose_error", [0.0, 0.06])
def test_fusion_improves_overlap_accuracy(scene, pose_error):
    centers, labels, in_a, in_b, T_a, T_b, map_a, map_b = scene
    overlap = in_a & in_b
    acc_a = np.mean(map_a.labels[overlap[in_a]] == labels[overlap])
    acc_b = np.mean(map_b.labels[overlap[in_b]] == labels[overlap])
    # the registration is slightly off; EM alignment must absorb it
    yaw_err = np.deg2rad(0.3) * (pose_error > 0)
    T_err = make_pose(so3_exp([0, 0, yaw_err]), [pose_error, -pose_error / 2, 0])
    fusion = EMVoxelFusion.from_config(FusionConfig())
    fused, stats = fusion.fuse_sequence([(map_a, T_a), (map_b, T_err @ T_b)])
    s = stats[0]
    assert s.matched >= 0.97 * overlap.sum()
    dt, dr = pose_distance(s.T_correction @ T_err, np.eye(4))  # EM undid the pose error
    assert dt < 0.01 and np.rad2deg(dr) < 0.05
    assert abs(len(fused) - len(centers)) <= 0.02 * len(centers)
    acc = _fused_overlap_accuracy(fused, centers, labels, overlap)
    assert acc > max(acc_a, acc_b) + 0.05, (acc, acc_a, acc_b)
    # non-overlap voxels keep their local labels
    only_a = in_a & ~in_b
    acc_only = _fused_overlap_accuracy(fused, centers, labels, only_a)
    assert acc_only == pytest.approx(
        np.mean(map_a.labels[only_a[in_a]] == labels[only_a]), abs=0.01
    )


def test_label_corrections_and_strengthening_counted(scene):
    centers, labels, in_a, in_b, T_a, T_b, map_a, map_b = scene
    fused, (s,) = EMVoxelFusion().fuse_sequence([(map_a, T_a), (map_b, T_b)])
    i, j = s.pairs.T
    from scipy.spatial import cKDTree

    _, gt_idx = cKDTree(centers).query(fused.centers[i])
    truth = labels[gt_idx]
    eff = label_effects(map_a.class_probs[i], map_b.class_probs[j], fused.class_probs[i], truth)
    n_false_inputs = np.sum((map_a.labels[i] != truth) | (map_b.labels[j] != truth))
    assert eff["corrected"] >= 0.5 * n_false_inputs  # most disagreements resolved correctly
    assert eff["strengthened"] >= 0.95 * np.sum(
        (map_a.labels[i] == truth) & (map_b.labels[j] == truth)
    )
    assert eff["corrupted"] == 0
    assert eff["corrected"] > eff["kept_false"]


def test_mismatched_inputs_rejected():
    with pytest.raises(InputError, match="class_probs"):
        VoxelMapArrays(np.zeros((3, 3)), np.zeros(3), np.zeros((2, 4)))
    with pytest.raises(InputError, match="occupancy"):
        VoxelMapArrays(np.zeros((3, 3)), np.zeros(2), np.zeros((3, 4)))
    a = VoxelMapArrays(np.full((3, 3), 0.1), np.full(3, 0.5), np.full((3, 4), 0.25))
    b = VoxelMapArrays(np.full((3, 3), 0.1), np.full(3, 0.5), np.full((3, 5), 0.2))
    with pytest.raises(InputError, match="class counts"):
        EMVoxelFusion().fuse(a, b, np.eye(4))
    with pytest.raises(InputError):
        EMVoxelFusion().fuse_sequence([])
    off = VoxelMapArrays(
        np.full((3, 3), 0.05) + np.arange(3)[:, None], np.full(3, 0.5), np.full((3, 4), 0.25)
    )
    with pytest.raises(InputError, match="lattice"):
        EMVoxelFusion().fuse(off, a, np.eye(4))
    # a map off the lattice is snapped by to_lattice: centres become cell centres
    snapped = EMVoxelFusion().to_lattice(off, np.eye(4))
    assert np.allclose(snapped.centers, [[0.1, 0.1, 0.1], [1.1, 1.1, 1.1], [2.1, 2.1, 2.1]])


# ------------------------------------------------------- the mission's failure mode, synthetic
def _surface_world():
    """Dense points (0.05 m) of a street: road z=0 (class 0), a facade y=3 (class 1), a car box
    (class 2); the truth of a voxel is the class of the nearest surface point."""
    s = 0.05
    x, y = np.meshgrid(np.arange(0, 12, s), np.arange(-3, 3, s), indexing="ij")
    road = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    x, z = np.meshgrid(np.arange(0, 12, s), np.arange(0, 3, s), indexing="ij")
    wall = np.column_stack([x.ravel(), np.full(x.size, 3.0), z.ravel()])
    g = np.stack(np.meshgrid(*[np.arange(0, e, s) for e in (2.0, 1.6, 1.4)], indexing="ij"), -1)
    box = g.reshape(-1, 3) + [5.0, -1.0, 0.0]
    on_face = (np.isclose(box, [5.0, -1.0, 0.0], atol=1e-9) | (box > [6.94, 0.54, 1.34])).any(1)
    box = box[on_face]
    pts = np.concatenate([road, wall, box])
    cls = np.concatenate([np.zeros(len(road)), np.ones(len(wall)), np.full(len(box), 2)])
    return pts, cls.astype(int)


def _agent_map(pts, cls, T_world_agent, seen, labelled, rng, classes=19):
    """Occupied voxels on the agent's own lattice (rotated against the global one); only the
    ``labelled`` region carries class evidence (0-4 observations of 0.7 on the observed class,
    each wrong with probability 0.2), the rest is uniform, as the mission's maps where the
    camera saw a part of the LiDAR's voxels."""
    local = transform_points(inv(T_world_agent), pts[seen])
    keys = np.floor(local / VOXEL).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    centers = (keys[first] + 0.5) * VOXEL
    truth, lab_mask = cls[seen][first], labelled[seen][first]
    logq = np.zeros((len(centers), classes))
    rows = np.flatnonzero(lab_mask)
    for _ in range(4):  # categorical Bayes updates, as the local map does (eq. 9)
        obs = np.where(
            rng.random(len(rows)) < 0.2, rng.integers(0, classes, len(rows)), truth[rows]
        )
        z = np.full((len(rows), classes), 0.3 / (classes - 1))
        z[np.arange(len(rows)), obs] = 0.7
        more = rng.random(len(rows)) < 0.6  # up to 4 observations per voxel
        logq[rows[more]] += np.log(z[more])
    q = np.exp(logq - logq.max(axis=1, keepdims=True))
    q = (q / q.sum(axis=1, keepdims=True)).astype(np.float32)
    return VoxelMapArrays(centers, np.full(len(q), 0.7), q)


def test_fused_overlap_accuracy_beats_each_local_map_mission_like():
    """Issue 6: rotated lattices, mostly unlabelled voxels, quantised messages, a registration
    error the EM absorbs; accuracy measured cell by cell on the overlap as the demo does."""
    from scipy.spatial import cKDTree

    from mapweave.fusion.global_map import GlobalMap
    from mapweave.fusion.lattice import cell_index, encode
    from mapweave.fusion.messages import MapMessage, encode_message

    rng = np.random.default_rng(3)
    pts, cls = _surface_world()
    poses = {
        "a": make_pose(so3_exp([0, 0, 0.35]), [0.0, 0.0, 0.0]),
        "b": make_pose(so3_exp([0, 0, 2.9]), [12.0, -1.0, 0.1]),
    }
    seen = {"a": pts[:, 0] < 8, "b": pts[:, 0] > 3}
    labelled = {"a": (pts[:, 0] > 2) & (pts[:, 0] < 7), "b": (pts[:, 0] > 4) & (pts[:, 0] < 9)}
    local = {k: _agent_map(pts, cls, poses[k], seen[k], labelled[k], rng) for k in poses}
    T_err = make_pose(so3_exp([0, 0, np.deg2rad(0.2)]), [0.03, -0.02, 0.01])
    est = {"a": poses["a"], "b": T_err @ poses["b"]}  # global = world here
    gm = GlobalMap(EMVoxelFusion.from_config(FusionConfig(), voxel=VOXEL))
    for k in ("a", "b"):
        gm.receive(encode_message(MapMessage(k, 0, VOXEL, local[k])), est[k])
    g = gm.voxels
    fus = gm.fusion
    gkeys = encode(cell_index(g.centers, VOXEL))
    d, nn = cKDTree(pts).query(g.centers)
    per, seen_n = {}, np.zeros(len(g), int)
    for k in ("a", "b"):
        lat = fus.to_lattice(local[k], gm.placed(k))
        _, ig, il = np.intersect1d(
            gkeys, encode(cell_index(lat.centers, VOXEL)), return_indices=True
        )
        seen_n[ig] += 1
        has = lat.class_probs[il].max(axis=1) > 1 / 19 + 1e-3
        per[k] = (ig[has], lat.class_probs[il[has]].argmax(axis=1))
    valid = (seen_n >= 2) & (d < VOXEL)
    for k, (ig, lab) in per.items():
        ok = valid[ig]
        truth = cls[nn[ig[ok]]]
        acc_local = np.mean(lab[ok] == truth)
        acc_fused = np.mean(g.labels[ig[ok]] == truth)
        assert ok.sum() > 200
        assert acc_fused > acc_local, (k, acc_local, acc_fused)


def test_unlabelled_side_is_the_prior_and_cells_combine_evidence():
    from mapweave.fusion.em_fusion import informative

    # a top-3 quantised uniform row (messages) is not a label: the other side is kept
    flat = np.full((1, 19), (1 - 3 * 13 / 255) / 16, np.float32)
    flat[0, :3] = 13 / 255
    lab = np.full((1, 19), 0.3 / 18, np.float32)
    lab[0, 7] = 0.7
    assert not informative(flat)[0] and informative(lab)[0]
    assert np.allclose(fuse_class_probs(flat, lab), lab)
    assert np.allclose(fuse_class_probs(flat, flat), 1 / 19)
    # two voxels in one cell, 0.6 and 0.8 on class 1 of 2: product 0.48 : 0.08 -> 6/7
    m = VoxelMapArrays(
        [[0.05, 0.05, 0.05], [0.15, 0.15, 0.15], [0.5, 0.5, 0.5]],
        [0.7, 0.7, 0.7],
        [[0.4, 0.6], [0.2, 0.8], [0.5, 0.5]],
    )
    out = EMVoxelFusion(voxel=0.2).to_lattice(m, np.eye(4), combine=True)
    assert len(out) == 2
    row = np.flatnonzero(np.isclose(out.centers[:, 0], 0.1))[0]
    assert out.class_probs[row, 1] == pytest.approx(6 / 7, rel=1e-4)
    # without combining, the most confident of the equally occupied voxels stays
    kept = EMVoxelFusion(voxel=0.2).to_lattice(m, np.eye(4))
    assert kept.class_probs[np.flatnonzero(np.isclose(kept.centers[:, 0], 0.1))[0], 1] == (
        pytest.approx(0.8)
    )


# ------------------------------------------- issue 24: the association gate, hand-built maps
def _odds(p):
    return p / (1 - p)


def _eq18(*ps):
    """Eq. (18) applied in turn (prior 0.5): the odds multiply."""
    o = np.prod([_odds(p) for p in ps])
    return o / (1 + o)


def _eq19(a, b):
    """Eq. (19) per class with prior 1/C (odds 1/(C-1)), then normalised."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    o = _odds(a) * _odds(b) * (len(a) - 1)
    p = o / (1 + o)
    return p / p.sum()


def _tiny(centers, occ, probs):
    return VoxelMapArrays(np.asarray(centers, float), occ, probs)


CAR, ROAD = [0.9, 0.05, 0.05], [0.1, 0.8, 0.1]


@pytest.mark.parametrize("association", ["cell", "em"])
def test_disagreeing_own_cell_is_fused_not_dropped(association):
    """Issue 24: own cell at occupancy 0.97 / class 0, incoming 0.12 / class 1 at the same
    centre: cost 0 + (0.85 / 0.3)^2 + 1 = 9.03 > d_out = 9. Its evidence used to be dropped
    as a duplicate; the cell is taken, so the own-cell voxel is the only place it can go."""
    g = _tiny([[0.1, 0.1, 0.1]], [0.97], [CAR])
    inc = _tiny([[0.1, 0.1, 0.1]], [0.12], [ROAD])
    f = EMVoxelFusion(association=association, align=False, class_model="binary")
    assert (0.85 / 0.3) ** 2 + 1 > f.d_out
    fused, s = f.fuse(g, inc, np.eye(4))
    assert len(fused) == 1 and s.matched == 1 and s.added == 0
    # odds 0.97/0.03 * 0.12/0.88 = 4.409 -> 0.8151
    assert fused.occupancy[0] == pytest.approx(_eq18(0.97, 0.12), rel=1e-4)
    assert fused.occupancy[0] == pytest.approx(0.8151, abs=1e-4)
    assert fused.class_probs[0] == pytest.approx(_eq19(CAR, ROAD), rel=1e-4)


def test_better_neighbour_takes_the_voxel_under_em_own_cell_under_cell():
    """Incoming (0.19, 0.1, 0.1), occupancy 0.12, class 1, in cell 0 (0.97, class 0), next
    to cell 1 (0.15, class 1). Eq. (14): to cell 0, 0.09^2/0.1^2 + (0.85/0.3)^2 + 1 = 9.84;
    to cell 1, 0.11^2/0.1^2 + (0.03/0.3)^2 = 1.22: em fuses it into cell 1. The old gate forced
    the own-cell cost to 0."""
    g = _tiny([[0.1, 0.1, 0.1], [0.3, 0.1, 0.1]], [0.97, 0.15], [CAR, ROAD])
    inc = _tiny([[0.19, 0.1, 0.1]], [0.12], [ROAD])
    fused, s = EMVoxelFusion(association="em", align=False, class_model="binary").fuse(
        g, inc, np.eye(4)
    )
    assert len(fused) == 2 and s.pairs.tolist() == [[1, 0]]
    assert fused.occupancy.tolist() == pytest.approx([0.97, _eq18(0.15, 0.12)], rel=1e-4)
    assert fused.class_probs[0] == pytest.approx(CAR, rel=1e-6)
    assert fused.class_probs[1] == pytest.approx(_eq19(ROAD, ROAD), rel=1e-4)
    fused, s = EMVoxelFusion(association="cell", align=False, class_model="binary").fuse(
        g, inc, np.eye(4)
    )
    assert s.pairs.tolist() == [[0, 0]]
    assert fused.occupancy.tolist() == pytest.approx([_eq18(0.97, 0.12), 0.15], rel=1e-4)
    assert fused.class_probs[0] == pytest.approx(_eq19(CAR, ROAD), rel=1e-4)


@pytest.mark.parametrize("association", ["cell", "em"])
def test_every_incoming_voxel_is_fused_or_added(association):
    """Global: cell 0 (0.9, class 0). Incoming: two voxels in cell 0 (one unlabelled: the
    prior of eq. 19), one in cell 1 (0.2 m from cell 0: cost 4 < d_out, em fuses it there,
    cell adds it), two in cell 2 (0.4 m away, beyond the radius: one new voxel of both)."""
    flat = [1 / 3] * 3
    g = _tiny([[0.1, 0.1, 0.1]], [0.9], [CAR])
    inc = _tiny(
        [
            [0.05, 0.05, 0.05],
            [0.15, 0.15, 0.15],
            [0.3, 0.1, 0.1],
            [0.5, 0.1, 0.1],
            [0.45, 0.1, 0.1],
        ],
        [0.7, 0.8, 0.9, 0.6, 0.7],
        [ROAD, flat, CAR, CAR, ROAD],
    )
    fused, s = EMVoxelFusion(association=association, align=False, class_model="binary").fuse(
        g, inc, np.eye(4)
    )
    cell0 = fused.class_probs[0]
    if association == "em":
        assert len(fused) == 2 and s.matched == 3 and s.added == 1
        assert fused.occupancy[0] == pytest.approx(_eq18(0.9, 0.7, 0.8, 0.9), rel=1e-4)
        # labelled ones first, the cheaper first: ROAD (cost 0.75 + 0.44 + 1) then CAR (4)
        assert cell0 == pytest.approx(_eq19(_eq19(CAR, ROAD), CAR), rel=1e-4)
    else:
        assert len(fused) == 3 and s.matched == 2 and s.added == 2
        assert fused.occupancy[0] == pytest.approx(_eq18(0.9, 0.7, 0.8), rel=1e-4)
        assert cell0 == pytest.approx(_eq19(CAR, ROAD), rel=1e-4)
        row1 = np.flatnonzero(np.isclose(fused.centers[:, 0], 0.3))[0]
        assert fused.occupancy[row1] == pytest.approx(0.9, rel=1e-6)
    # cell 2 (no candidates, both at cost inf): the first starts it, the other is fused in
    row2 = np.flatnonzero(np.isclose(fused.centers[:, 0], 0.5))[0]
    assert fused.centers[row2] == pytest.approx([0.5, 0.1, 0.1])
    assert fused.occupancy[row2] == pytest.approx(_eq18(0.6, 0.7), rel=1e-4)
    assert fused.class_probs[row2] == pytest.approx(_eq19(CAR, ROAD), rel=1e-4)
    assert s.matched + s.added + s.duplicates == len(inc)


def test_association_and_alignment_from_config():
    f = EMVoxelFusion.from_config(FusionConfig(em_association="em", em_align=False))
    assert f.association == "em" and not f.align
    with pytest.raises(Exception, match="em_association"):
        FusionConfig(em_association="nearest")
    with pytest.raises(InputError, match="association"):
        EMVoxelFusion(association="nearest")
