"""SemanticVoxelMap.label / SubmapCollection.label: class evidence without occupancy.

Expected values are computed by hand: the categorical eq. (9) update multiplies the class
likelihoods of each observation and renormalises (uniform prior)."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.mapping.submaps import SubmapCollection
from mapweave.mapping.voxel_map import SemanticVoxelMap

PTS = np.array([[2.05, 0.05, 0.05], [2.05, 0.45, 0.05]])  # two voxels of 0.2 m
P = np.array([[0.7, 0.2, 0.1], [0.1, 0.2, 0.7]], np.float32)


def _map(**kw) -> SemanticVoxelMap:
    m = SemanticVoxelMap(voxel_size=0.2, num_classes=3, **kw)
    m.integrate(PTS, np.eye(4), P)
    return m


def test_label_multiplies_class_evidence_of_observed_voxels_only():
    m = _map()
    n, logodds = len(m), m._logodds[: len(m)].copy()
    q = np.array([[0.7, 0.2, 0.1], [0.2, 0.7, 0.1]], np.float32)
    m.label(np.array([PTS[0], [5.05, 0.05, 0.05]]), np.eye(4), q)  # 2nd: a voxel never observed
    assert len(m) == n and np.array_equal(m._logodds[:n], logodds)  # no voxel, no occupancy
    known, got = m.lookup(PTS)
    assert known.all()
    np.testing.assert_allclose(got.probabilities[0], np.array([0.49, 0.04, 0.01]) / 0.54, atol=1e-3)
    np.testing.assert_allclose(got.probabilities[1], P[1], atol=1e-3)  # not labelled again
    assert m.lookup(np.array([[5.05, 0.05, 0.05]]))[0].sum() == 0


def test_label_gives_a_first_class_row_to_an_unlabelled_voxel_and_honours_the_mask():
    m = SemanticVoxelMap(voxel_size=0.2, num_classes=3)
    m.integrate(PTS, np.eye(4))  # occupancy only
    assert m.num_semantic == 0
    q = np.array([[0.1, 0.8, 0.1]], np.float32)
    m.label(PTS, np.eye(4), q, mask=np.array([False, True]))  # compact rows: masked points only
    _, got = m.lookup(PTS)
    assert m.num_semantic == 1 and got.labels.tolist() == [-1, 1]
    np.testing.assert_allclose(got.probabilities[1], q[0], atol=1e-3)


def test_label_uses_the_sensor_pose_and_max_range():
    m = _map(max_range=3.0)
    T = np.eye(4)
    T[0, 3] = 1.0  # sensor 1 m along x: the points below land in PTS's voxels
    q = np.array([[0.1, 0.1, 0.8], [0.1, 0.1, 0.8]], np.float32)
    far = np.array([[1.05, 0.05, 0.05], [1.05 + 3.5, 0.45, 0.05]])  # 2nd beyond max_range
    m.label(far, T, q)
    _, got = m.lookup(PTS)
    np.testing.assert_allclose(got.probabilities[0], np.array([0.07, 0.02, 0.08]) / 0.17, atol=1e-3)
    np.testing.assert_allclose(got.probabilities[1], P[1], atol=1e-3)


def test_label_without_class_probabilities_changes_nothing_and_checks_its_input():
    m = _map()
    before = m.lookup(PTS)[1].probabilities.copy()
    m.label(PTS, np.eye(4), None)
    np.testing.assert_array_equal(m.lookup(PTS)[1].probabilities, before)
    with pytest.raises(InputError, match="class probabilities"):
        m.label(PTS, np.eye(4), np.ones((2, 4), np.float32) / 4)


def test_submap_collection_label_goes_into_the_keyframes_frame():
    sc = SubmapCollection(voxel_size=0.2, num_classes=3)
    T_kf = np.eye(4)
    T_kf[1, 3] = 10.0
    sc.add(0, T_kf)
    sc.integrate(0, PTS, T_kf, P)  # sensor at the keyframe: PTS in the keyframe frame
    sc.label(0, PTS, T_kf, np.array([[0.7, 0.2, 0.1], [0.7, 0.2, 0.1]], np.float32))
    _, got = sc.submaps[0].lookup(PTS)
    np.testing.assert_allclose(got.probabilities[0], np.array([0.49, 0.04, 0.01]) / 0.54, atol=1e-3)
    np.testing.assert_allclose(got.probabilities[1], np.array([0.07, 0.04, 0.07]) / 0.18, atol=1e-3)
    with pytest.raises(InputError, match="no submap"):
        sc.label(3, PTS, T_kf, P)
