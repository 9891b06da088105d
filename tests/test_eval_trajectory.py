"""ATE/RPE: hand-computed cases and a cross-check against evo on random trajectories."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapweave.errors import InputError
from mapweave.eval.trajectory import (
    Alignment,
    DeltaUnit,
    PoseRelation,
    associate,
    ate,
    pair_indices,
    rpe,
)
from mapweave.geometry import make_pose
from mapweave.types import Trajectory


def random_trajectory(rng, n=200, dt=0.1, t0=1000.0) -> Trajectory:
    steps = rng.normal(0, 0.3, (n, 3)) + np.array([0.5, 0.0, 0.0])
    pos = np.cumsum(steps, axis=0)
    rotvec = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    poses[:, :3, 3] = pos
    return Trajectory(t0 + dt * np.arange(n), poses)


def noisy_copy(rng, traj: Trajectory, T, scale=1.0, sigma=0.05, jitter=0.002, keep=0.8):
    n = len(traj)
    idx = np.sort(rng.choice(n, int(keep * n), replace=False))
    poses = traj.poses[idx].copy()
    poses[:, :3, 3] = poses[:, :3, 3] * scale + rng.normal(0, sigma, (len(idx), 3))
    noise = Rotation.from_rotvec(rng.normal(0, 0.02, (len(idx), 3))).as_matrix()
    poses[:, :3, :3] = poses[:, :3, :3] @ noise
    stamps = traj.stamps[idx] + rng.uniform(-jitter, jitter, len(idx))
    return Trajectory(stamps, T @ poses)


def to_evo(traj: Trajectory):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=list(traj.poses), timestamps=traj.stamps.copy())


def evo_ape(ref, est, relation, align, scale, max_diff, offset=0.0):
    from evo.core import metrics, sync

    r, e = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=max_diff, offset_2=offset)
    e = copy.deepcopy(e)
    if align or scale:
        e.align(r, correct_scale=scale)
    m = metrics.APE(getattr(metrics.PoseRelation, relation.name))
    m.process_data((r, e))
    return m.get_all_statistics(), m.error


def evo_rpe(ref, est, relation, delta, unit, all_pairs, max_diff):
    from evo.core import metrics, sync

    r, e = sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=max_diff)
    m = metrics.RPE(
        getattr(metrics.PoseRelation, relation.name),
        delta=delta,
        delta_unit=metrics.Unit.meters if unit is DeltaUnit.meters else metrics.Unit.frames,
        all_pairs=all_pairs,
    )
    m.process_data((r, e))
    return m.get_all_statistics(), m.error


def random_T(rng):
    return make_pose(
        Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.uniform(-20, 20, 3)
    )


STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(
    "relation",
    [
        PoseRelation.translation_part,
        PoseRelation.rotation_angle_deg,
        PoseRelation.full_transformation,
    ],
)
@pytest.mark.parametrize("align", [Alignment.none, Alignment.se3, Alignment.sim3])
def test_ate_matches_evo(seed, relation, align):
    rng = np.random.default_rng(seed)
    ref = random_trajectory(rng)
    est = noisy_copy(rng, ref, random_T(rng), scale=1.3 if align is Alignment.sim3 else 1.0)
    ours = ate(ref, est, relation=relation, align=align, max_diff=0.01)
    stats, errors = evo_ape(
        ref, est, relation, align is not Alignment.none, align is Alignment.sim3, 0.01
    )
    assert len(ours.errors) == len(errors)
    np.testing.assert_allclose(ours.errors, errors, rtol=1e-6, atol=1e-6)
    for k in STAT_KEYS:
        assert getattr(ours.stats, k) == pytest.approx(stats[k], rel=1e-6, abs=1e-6)


def test_ate_time_offset_matches_evo():
    rng = np.random.default_rng(5)
    ref = random_trajectory(rng)
    est = noisy_copy(rng, ref, np.eye(4), jitter=0.0)
    shifted = Trajectory(est.stamps - 0.25, est.poses)  # estimate's clock runs 0.25 s behind
    ours = ate(ref, shifted, align=Alignment.se3, offset=0.25, max_diff=0.01)
    stats, _ = evo_ape(ref, shifted, PoseRelation.translation_part, True, False, 0.01, 0.25)
    assert ours.stats.rmse == pytest.approx(stats["rmse"], rel=1e-6)
    assert ours.matched == len(est)


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize(
    "relation",
    [PoseRelation.translation_part, PoseRelation.rotation_angle_deg, PoseRelation.point_distance],
)
@pytest.mark.parametrize(
    "delta,unit,all_pairs",
    [
        (1, DeltaUnit.frames, False),
        (5, DeltaUnit.frames, True),
        (3.0, DeltaUnit.meters, False),
        (4.0, DeltaUnit.meters, True),
    ],
)
def test_rpe_matches_evo(seed, relation, delta, unit, all_pairs):
    rng = np.random.default_rng(seed)
    ref = random_trajectory(rng)
    est = noisy_copy(rng, ref, random_T(rng))
    ours = rpe(ref, est, delta=delta, delta_unit=unit, relation=relation, all_pairs=all_pairs)
    stats, errors = evo_rpe(ref, est, relation, delta, unit, all_pairs, 0.01)
    np.testing.assert_allclose(ours.errors, errors, rtol=1e-6, atol=1e-6)
    for k in STAT_KEYS:
        assert getattr(ours.stats, k) == pytest.approx(stats[k], rel=1e-6, abs=1e-6)


def test_rotated_translated_copy_has_zero_ate_after_alignment():
    rng = np.random.default_rng(7)
    ref = random_trajectory(rng, n=50)
    T = make_pose(
        Rotation.from_euler("zyx", [70, 20, -10], degrees=True).as_matrix(), [12.0, -3.0, 4.5]
    )
    est = ref.transformed(T)
    assert ate(ref, est, align=Alignment.none).stats.rmse > 1.0
    for rel in (PoseRelation.translation_part, PoseRelation.rotation_angle_deg):
        assert ate(ref, est, align=Alignment.se3, relation=rel).stats.max < 1e-9
    scaled = Trajectory(ref.stamps, ref.poses.copy())
    scaled.poses[:, :3, 3] *= 0.5
    res = ate(ref, scaled.transformed(T), align=Alignment.sim3)
    assert res.stats.max < 1e-9
    assert res.scale == pytest.approx(2.0)


def test_constant_offset_without_alignment():
    rng = np.random.default_rng(8)
    ref = random_trajectory(rng, n=40)
    est = ref.transformed(make_pose(t=[3.0, 4.0, 0.0]))  # every position 5 m away
    res = ate(ref, est, align=Alignment.none)
    assert res.stats.rmse == pytest.approx(5.0)
    assert res.stats.std == pytest.approx(0.0, abs=1e-12)
    assert res.stats.sse == pytest.approx(40 * 25.0)
    assert ate(ref, est, align=Alignment.origin).stats.max < 1e-9


def straight_line(n, step):
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = step * np.arange(n)
    return Trajectory(np.arange(n, dtype=float), poses)


def test_rpe_hand_computed_frames_and_metres():
    ref = straight_line(11, 1.0)  # x = 0..10 m
    est = straight_line(11, 1.1)  # 10 % too long per step
    r1 = rpe(ref, est, delta=1)
    np.testing.assert_allclose(r1.errors, 0.1, atol=1e-12)
    assert len(r1.errors) == 10
    r2 = rpe(ref, est, delta=2)  # pairs (0,2),(2,4),...,(8,10): 0.2 m each
    np.testing.assert_allclose(r2.errors, 0.2, atol=1e-12)
    assert len(r2.errors) == 5
    # 3.3 m on the estimate is reached every 3 steps: pairs (0,3),(3,6),(6,9), error 0.3 m
    r3 = rpe(ref, est, delta=3.3, delta_unit=DeltaUnit.meters)
    np.testing.assert_array_equal(r3.pairs, [[0, 3], [3, 6], [6, 9]])
    np.testing.assert_allclose(r3.errors, 0.3, atol=1e-12)


def test_rpe_rotation_hand_computed():
    n = 6
    ref = straight_line(n, 1.0)
    est = Trajectory(ref.stamps, ref.poses.copy())
    for k in range(n):  # the estimate turns 2 degrees per frame about z
        est.poses[k, :3, :3] = Rotation.from_euler("z", 2 * k, degrees=True).as_matrix()
    res = rpe(ref, est, delta=1, relation=PoseRelation.rotation_angle_deg)
    np.testing.assert_allclose(res.errors, 2.0, atol=1e-9)


def test_association_respects_max_diff_and_offset():
    a = np.array([0.0, 1.0, 2.0, 3.0])
    b = np.array([0.004, 1.02, 1.995, 2.5, 3.009, 4.0])
    ia, ib = associate(a, b, max_diff=0.01)
    np.testing.assert_array_equal(ia, [0, 2, 3])
    np.testing.assert_array_equal(ib, [0, 2, 4])
    ia, ib = associate(a, b - 0.5, max_diff=0.01, offset_b=0.5)
    np.testing.assert_array_equal(ib, [0, 2, 4])


def test_errors_are_clean():
    rng = np.random.default_rng(1)
    ref = random_trajectory(rng, n=20)
    far = Trajectory(ref.stamps + 100.0, ref.poses)
    with pytest.raises(InputError, match="no matching timestamps"):
        ate(ref, far)
    with pytest.raises(InputError, match="collinear"):
        ate(straight_line(10, 1.0), straight_line(10, 1.0), align=Alignment.se3)
    with pytest.raises(InputError, match="integer"):
        pair_indices(ref.poses, 1.5, DeltaUnit.frames)
    with pytest.raises(InputError, match="no pose pairs"):
        rpe(ref, ref, delta=100)
