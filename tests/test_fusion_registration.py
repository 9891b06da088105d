"""Semantic-weighted landmark registration and FPFH global registration against known poses."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import FusionConfig
from mapweave.errors import InputError
from mapweave.fusion.global_registration import GlobalRegistration
from mapweave.fusion.registration import (
    LandmarkSet,
    SemanticRegistration,
    semantic_correspondences,
)
from mapweave.geometry import inv, make_pose, pose_distance, so3_exp, transform_points
from mapweave.globalreg.coarse import mutual_matches

T_CASES = [
    make_pose(so3_exp([0.0, 0.0, np.pi]), [4.0, -2.0, 0.2]),  # revisit from the opposite way
    make_pose(so3_exp([0.02, -0.03, 0.7]), [-3.0, 6.0, -0.4]),
    make_pose(so3_exp([0.0, 0.0, -2.0]), [10.0, 1.0, 0.0]),
]


def structured_cloud(rng, n_boxes=14, extent=25.0, density=6.0):
    """Ground plane, two facades and boxes of random size: a synthetic street (float64)."""
    parts = [
        np.column_stack(
            [
                rng.uniform(-extent, extent, (int(400 * density), 2)),
                rng.normal(0, 0.01, int(400 * density)),
            ]
        )
    ]
    for y in (-8.0, 9.0):
        n = int(300 * density)
        parts.append(
            np.column_stack(
                [
                    rng.uniform(-extent, extent, n),
                    np.full(n, y) + rng.normal(0, 0.01, n),
                    rng.uniform(0, 6, n),
                ]
            )
        )
    for _ in range(n_boxes):
        c = np.array([rng.uniform(-extent, extent), rng.uniform(-7, 8), 0.0])
        size = rng.uniform([0.5, 0.5, 0.5], [3.0, 3.0, 3.0])
        n = int(size.prod() * 20 * density)
        p = rng.uniform(0, 1, (n, 3))
        face = rng.integers(0, 3, n)
        p[np.arange(n), face] = rng.integers(0, 2, n)  # push each point to a face
        parts.append(c + (p - [0.5, 0.5, 0.0]) * size)
    return np.concatenate(parts)


def street_landmarks(rng):
    """Target landmarks: shop signs (one text repeated three times) and objects, dim 16."""
    classes = ["text"] * 6 + ["object:car"] * 3 + ["object:sign"] * 3
    desc = rng.normal(size=(12, 16))
    desc[1] = desc[0]
    desc[2] = desc[0]  # "PHARMACY" is written on three shops along the street
    pos = np.column_stack([rng.uniform(-20, 20, 12), rng.uniform(-7, 8, 12), rng.uniform(0, 4, 12)])
    return LandmarkSet(pos, desc, classes)


def observed_from(tgt: LandmarkSet, T_tgt_src, rng, noise=0.05, keep=None):
    keep = np.arange(len(tgt)) if keep is None else keep
    pos = transform_points(inv(T_tgt_src), tgt.positions[keep]) + rng.normal(
        0, noise, (len(keep), 3)
    )
    desc = tgt.descriptors[keep] + rng.normal(0, 0.1, tgt.descriptors[keep].shape)
    return LandmarkSet(pos, desc, tgt.classes[keep])


def assert_close(T, T_true, t_tol=0.2, r_tol_deg=1.0):
    dt, dr = pose_distance(T, T_true)
    assert dt <= t_tol and np.rad2deg(dr) <= r_tol_deg, (dt, np.rad2deg(dr))


def test_correspondence_weights_are_cosine_similarity_of_compatible_pairs():
    a = LandmarkSet([[0, 0, 0], [1, 0, 0]], [[1, 0], [0, 1]], ["text", "object:car"])
    b = LandmarkSet(
        [[0, 0, 0], [1, 1, 0], [2, 0, 0]], [[3, 4], [0, 1], [1, 0]], ["text", "text", "object:car"]
    )
    i, j, w = semantic_correspondences(a, b, min_similarity=0.5)
    # text 0 ~ text 0: cos = 3/5; text 0 ~ text 1: cos = 0 (dropped); car 1 ~ car 2: cos = 0
    assert list(zip(i, j, strict=True)) == [(0, 0)]
    assert w[0] == pytest.approx(0.6)


@pytest.mark.parametrize("T_true", T_CASES)
def test_landmark_registration_with_repeated_text(T_true):
    rng = np.random.default_rng(3)
    tgt = street_landmarks(rng)
    src = observed_from(tgt, T_true, rng, keep=np.array([0, 1, 2, 3, 5, 6, 8, 9, 11]))
    res = SemanticRegistration.from_config(FusionConfig()).register(src, tgt)
    assert res.accepted and res.info["landmark_inliers"] >= 7
    assert_close(res.T_tgt_src, T_true)


def test_landmark_and_cloud_registration_refines_on_clouds():
    rng = np.random.default_rng(5)
    T_true = T_CASES[0]
    cloud = structured_cloud(rng)
    tgt_cloud = cloud[rng.random(len(cloud)) < 0.7]
    src_cloud = transform_points(inv(T_true), cloud[rng.random(len(cloud)) < 0.7])
    tgt = street_landmarks(rng)
    src = observed_from(tgt, T_true, rng, noise=0.3)  # coarse landmark positions
    res = SemanticRegistration().register(src, tgt, src_cloud, tgt_cloud)
    assert res.accepted and res.method == "landmarks+gicp" and res.fitness > 0.8
    assert_close(res.T_tgt_src, T_true, t_tol=0.05, r_tol_deg=0.2)


def test_unrelated_landmarks_are_rejected():
    rng = np.random.default_rng(8)
    tgt = street_landmarks(rng)
    other = LandmarkSet(rng.uniform(-20, 20, (12, 3)), tgt.descriptors, tgt.classes)
    res = SemanticRegistration().register(other, tgt)
    assert not res.accepted
    assert (
        not SemanticRegistration()
        .register(LandmarkSet(np.zeros((0, 3)), np.zeros((0, 16)), []), tgt)
        .accepted
    )


def test_bad_landmark_input_names_the_field():
    with pytest.raises(InputError, match="descriptors"):
        LandmarkSet(np.zeros((3, 3)), np.zeros((2, 8)), ["text"] * 3)


@pytest.mark.parametrize("T_true", T_CASES)
def test_global_registration_on_synthetic_street(T_true):
    rng = np.random.default_rng(11)
    cloud = structured_cloud(rng)
    tgt = cloud[rng.random(len(cloud)) < 0.7]
    src = transform_points(inv(T_true), cloud[rng.random(len(cloud)) < 0.7])
    src += rng.normal(0, 0.01, src.shape)
    res = GlobalRegistration(voxel=0.5).register(src, tgt)
    assert res.accepted
    assert_close(res.T_tgt_src, T_true)


def test_global_registration_rejects_unrelated_clouds():
    rng = np.random.default_rng(12)
    a, b = structured_cloud(rng), structured_cloud(np.random.default_rng(99))
    res = GlobalRegistration(voxel=0.5).register(a, b)
    assert not res.accepted


def test_mutual_matches_hand_example():
    fa = np.array([[0.0, 0], [1, 0], [5, 5]])
    fb = np.array([[1.1, 0], [0.1, 0], [0.2, 0]])
    i, j = mutual_matches(fa, fb)
    assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1), (1, 0)]


def _kitti_scan(seq, index):
    pts = np.fromfile(seq / "velodyne" / f"{index:06d}.bin", dtype=np.float32).reshape(-1, 4)
    return pts[:, :3].astype(np.float64)


def _kitti_velo_poses(seq):
    tr = [ln for ln in (seq / "calib.txt").read_text().splitlines() if ln.startswith("Tr:")][0]
    Tr = np.eye(4)
    Tr[:3] = np.array(tr.split()[1:], dtype=np.float64).reshape(3, 4)
    P = np.loadtxt(seq / "poses.txt").reshape(-1, 3, 4)
    P = np.concatenate([P, np.tile([[[0, 0, 0, 1.0]]], (len(P), 1, 1))], axis=1)
    return inv(Tr) @ P @ Tr  # T_velo0_velok


@pytest.mark.parametrize("T_extra", T_CASES[:2])
def test_global_registration_on_semantickitti_scan(semantickitti_seq, T_extra):
    """A real scan against the same scan moved by a known pose (and resampled, with noise)."""
    rng = np.random.default_rng(0)
    pts = _kitti_scan(semantickitti_seq, 0)
    tgt = pts[rng.random(len(pts)) < 0.7]
    src = transform_points(inv(T_extra), pts[rng.random(len(pts)) < 0.7])
    res = GlobalRegistration.from_config(FusionConfig()).register(src, tgt)
    assert res.accepted
    assert_close(res.T_tgt_src, T_extra)


def test_global_registration_between_two_semantickitti_scans(semantickitti_seq):
    """Scan 2 against scan 0 (1.7 m apart), scan 2 also turned by 180 degrees.

    The sample's poses.txt is a constant-velocity fill for seq 00 frames 0-13 (0.86 m/frame
    where the scans move ~0.69 m/frame, docs/kitti_sample.md), so even GICP started at that pose
    settles about 0.35 m short of it along the driving direction; the global result must reach
    that same optimum (0.05 m) and the poses.txt pose within 0.5 m / 1 degree.
    """
    from mapweave.fusion.cloud import gicp_refine

    poses = _kitti_velo_poses(semantickitti_seq)
    T_extra = T_CASES[0]
    T_true = inv(poses[0]) @ poses[2] @ T_extra
    src = transform_points(inv(T_extra), _kitti_scan(semantickitti_seq, 2))
    tgt = _kitti_scan(semantickitti_seq, 0)
    res = GlobalRegistration().register(src, tgt)
    assert res.accepted
    T_local, _ = gicp_refine(tgt, src, T_true, downsample=0.25, max_correspondence=1.0)
    assert_close(res.T_tgt_src, T_local, t_tol=0.05, r_tol_deg=0.2)
    assert_close(res.T_tgt_src, T_true, t_tol=0.5, r_tol_deg=1.0)


def test_keyframe_registration_falls_back_to_geometry():
    from mapweave.fusion.keyframe_registration import KeyframeRegistration

    rng = np.random.default_rng(21)
    T_true = T_CASES[1]
    cloud = structured_cloud(rng)
    tgt_cloud = cloud[rng.random(len(cloud)) < 0.7]
    src_cloud = transform_points(inv(T_true), cloud[rng.random(len(cloud)) < 0.7])
    tgt = street_landmarks(rng)
    reg = KeyframeRegistration.from_config(FusionConfig())
    sem = reg.register(src_cloud, tgt_cloud, observed_from(tgt, T_true, rng), tgt)
    assert sem.accepted and sem.method == "landmarks+gicp" and sem.info["tried"] == [sem.method]
    # no landmarks: geometry only
    geo = reg.register(src_cloud, tgt_cloud)
    assert geo.accepted and geo.info["tried"] == ["fpfh+gicp"]
    # landmarks that do not agree with the clouds: semantic rejected, geometry recovers
    wrong = observed_from(tgt, T_CASES[2], rng)
    fb = reg.register(src_cloud, tgt_cloud, wrong, tgt)
    assert fb.info["tried"] == ["landmarks+gicp", "fpfh+gicp"] and fb.accepted
    for r in (sem, geo, fb):
        assert_close(r.T_tgt_src, T_true)


def test_low_similarity_threshold_still_works():
    """With every compatible pair allowed, negative cosines weigh (almost) nothing."""
    rng = np.random.default_rng(4)
    tgt = street_landmarks(rng)
    src = observed_from(tgt, T_CASES[1], rng)
    res = SemanticRegistration(min_similarity=-1.0).register(src, tgt)
    assert res.accepted
    assert_close(res.T_tgt_src, T_CASES[1])


def test_ransac_with_weight_on_two_pairs_terminates():
    from mapweave.globalreg.robust import ransac_rigid

    rng = np.random.default_rng(0)
    p = rng.normal(size=(6, 3))
    w = np.array([1.0, 1.0, 0, 0, 0, 0])
    T, inl = ransac_rigid(p, p, w + 1e-12, 0.1, 50, rng)
    assert T is not None and inl.all()


def test_fpfh_is_invariant_to_rotation_and_discriminates_shapes():
    from mapweave.fusion.cloud import voxel_downsample
    from mapweave.globalreg.fpfh import compute_fpfh

    rng = np.random.default_rng(6)
    pts = voxel_downsample(structured_cloud(rng), 0.5)
    R = so3_exp([0.1, -0.2, 2.5])
    f1 = compute_fpfh(pts, radius=2.5)
    f2 = compute_fpfh(pts @ R.T, radius=2.5)
    assert f1.shape == (len(pts), 33)
    assert np.allclose(f1.reshape(len(pts), 3, 11).sum(axis=2), 100.0)
    # equal up to the rounding of values lying on a bin edge (planar neighbourhoods)
    diff = np.abs(f1 - f2).max(axis=1)
    assert np.median(diff) < 1e-9 and np.mean(diff > 1.0) < 0.05
    # a point on the ground plane and one on a box corner look different
    ground = np.argmin(np.abs(pts[:, 2]) + np.abs(pts[:, 0]))
    tall = np.argmax(pts[:, 2])
    assert np.linalg.norm(f1[ground] - f1[tall]) > 10.0


# ---------------------------------------------------------------- eq. (1) by LM (issue 24)
def _weighted_umeyama_by_hand(p, q, w):
    """Closed-form argmin of sum_k w_k |R p_k + t - q_k|^2 (weighted Kabsch), in numpy."""
    w = w / w.sum()
    mp, mq = w @ p, w @ q
    H = ((q - mq) * w[:, None]).T @ (p - mp)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return make_pose(R, mq - R @ mp)


def _eq1_landmarks():
    """Six landmarks, a known pose (rotation near 180 degrees) and unequal weights; the
    target positions carry fixed offsets so the weighted optimum is not the true pose."""
    p = np.array(
        [[0, 0, 0], [4, 0, 0], [0, 3, 0], [0, 0, 2], [5, 5, 1], [-3, 2, 4]], dtype=np.float64
    )
    T_true = make_pose(so3_exp([0.1, -0.2, 3.0]), [2.0, -1.0, 0.5])
    offsets = np.array(
        [[0.05, 0, 0], [0, -0.04, 0.02], [0, 0, 0.06], [-0.03, 0.03, 0], [0, 0, 0], [0.8, 0, 0]]
    )
    q = transform_points(T_true, p) + offsets  # the last pair is 0.8 m off: a bad landmark
    w = np.array([1.0, 0.9, 0.8, 0.95, 0.7, 0.6])
    return p, q, w, T_true


def test_lm_refine_reaches_the_weighted_umeyama_optimum_from_a_perturbed_start():
    from mapweave.fusion.registration import lm_refine

    p, q, w, T_true = _eq1_landmarks()
    T_closed = _weighted_umeyama_by_hand(p, q, w)
    # the closed form is the weighted optimum, not the true pose (the 0.8 m offset pulls it)
    assert pose_distance(T_closed, T_true)[0] > 0.05
    for T0 in (
        T_closed,
        make_pose(so3_exp([0.05, 0.08, -0.1]), [0.3, -0.2, 0.1]) @ T_closed,
        make_pose(so3_exp([0.0, 0.0, 0.4]), [1.0, 0.5, -0.5]) @ T_closed,
    ):
        T = lm_refine(p, q, w, T0, solver="lm")
        dt, dr = pose_distance(T, T_closed)
        assert dt < 1e-6 and dr < 1e-6, (dt, dr)

    def cost(T):
        return float(w @ np.sum((transform_points(T, p) - q) ** 2, axis=1))

    # the soft-L1 solver minimises another cost: it leans away from the 0.8 m pair
    T_soft = lm_refine(p, q, w, T_closed, scale=1.0 / 3, solver="trf_soft_l1")
    assert pose_distance(T_soft, T_closed)[0] > 1e-3
    assert cost(T_soft) > cost(T_closed) + 1e-4
    with pytest.raises(InputError, match="landmark_solver"):
        lm_refine(p, q, w, T_closed, solver="gauss")


def test_landmark_solver_and_pose_are_reachable_from_config():
    rng = np.random.default_rng(3)
    tgt = street_landmarks(rng)
    src = observed_from(tgt, T_CASES[0], rng, keep=np.array([0, 1, 2, 3, 5, 6, 8, 9, 11]))
    reg = SemanticRegistration.from_config(FusionConfig())
    assert (reg.solver, reg.landmark_pose) == ("lm", "seed")
    soft = SemanticRegistration.from_config(FusionConfig(landmark_solver="trf_soft_l1"))
    assert soft.solver == "trf_soft_l1"
    a, b = reg.register(src, tgt), soft.register(src, tgt)
    assert a.accepted and b.accepted
    assert_close(a.T_tgt_src, T_CASES[0])
    # the lm result is the weighted Umeyama of the landmark inliers (here: every kept pair)
    i, j, w = semantic_correspondences(src, tgt, 0.5)
    res = transform_points(a.T_tgt_src, src.positions[i]) - tgt.positions[j]
    inl = np.linalg.norm(res, axis=1) < 1.0
    T_closed = _weighted_umeyama_by_hand(src.positions[i[inl]], tgt.positions[j[inl]], w[inl])
    assert pose_distance(a.T_tgt_src, T_closed)[0] < 1e-6
    with pytest.raises(InputError, match="landmark_pose"):
        SemanticRegistration(landmark_pose="last")


def test_final_landmark_pose_is_kept_and_the_clouds_only_accept_it():
    from mapweave.fusion.keyframe_registration import SubmapRefinement

    rng = np.random.default_rng(5)
    T_true = T_CASES[0]
    cloud = structured_cloud(rng)
    tgt_cloud = cloud[rng.random(len(cloud)) < 0.7]
    src_cloud = transform_points(inv(T_true), cloud[rng.random(len(cloud)) < 0.7])
    tgt = street_landmarks(rng)
    src = observed_from(tgt, T_true, rng, noise=0.05)
    final = SemanticRegistration.from_config(FusionConfig(landmark_pose="final"))
    res = final.register(src, tgt, src_cloud, tgt_cloud)
    lm_only = final.register(src, tgt)  # no clouds: the eq. (1) pose itself
    assert res.method == "landmarks" and res.accepted
    assert np.allclose(res.T_tgt_src, lm_only.T_tgt_src)
    assert_close(res.T_tgt_src, T_true, t_tol=0.2, r_tol_deg=1.0)
    # the mission's submap refinement leaves a final landmark pose alone
    kept = SubmapRefinement(final.refiner).refine(src_cloud, tgt_cloud, res)
    assert kept is res and kept.info["refined"] is False
    seeded = SemanticRegistration().register(src, tgt, src_cloud, tgt_cloud)
    assert seeded.method == "landmarks+gicp"
