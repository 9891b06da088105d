"""Landmark merging of paper 000 eq. (3)-(4), checked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.fusion.landmarks import merge_landmarks
from mapweave.fusion.registration import LandmarkSet
from mapweave.geometry import make_pose, so3_exp


def test_merge_by_hand():
    g = LandmarkSet([[10.0, 0, 0], [0, 5, 0]], [[1.0, 0], [0, 1.0]], ["text", "object:car"])
    # incoming frame: rotated 90 degrees about z and shifted by (10, 0, 0)
    T = make_pose(so3_exp([0, 0, np.pi / 2]), [10.0, 0, 0])
    inc = LandmarkSet(
        [[0.2, 0, 0], [1, 1, 0], [5, 0, 0]],
        [[0.8, 0.6], [0, 1.0], [0.0, 1.0]],
        ["text", "text", "object:car"],
    )
    merged, obs, pairs = merge_landmarks(g, inc, T, radius=1.0, min_similarity=0.5)
    # eq. (3): incoming 0 -> (10, 0.2, 0), matches global 0 (cos = 0.8)
    # incoming 2 -> (10, 5, 0): no global car within 1 m -> appended; incoming 1 -> (9, 1, 0)
    assert pairs.tolist() == [[0, 0]]
    assert merged.positions[0] == pytest.approx([10.0, 0.1, 0.0])
    d = np.array([1.8, 0.6]) / 2
    assert merged.descriptors[0] == pytest.approx(d / np.linalg.norm(d))  # eq. (4), unit length
    assert len(merged) == 4 and obs.tolist() == [2, 1, 1, 1]
    assert merged.positions[2] == pytest.approx([9.0, 1.0, 0.0])
    assert merged.positions[3] == pytest.approx([10.0, 5.0, 0.0])
    assert list(merged.classes) == ["text", "object:car", "text", "object:car"]


def test_no_match_across_classes_or_low_similarity():
    g = LandmarkSet([[0.0, 0, 0]], [[1.0, 0]], ["text"])
    inc = LandmarkSet([[0.0, 0, 0], [0.1, 0, 0]], [[1.0, 0], [0.0, 1.0]], ["object:car", "text"])
    merged, obs, pairs = merge_landmarks(g, inc, np.eye(4))
    assert len(pairs) == 0 and len(merged) == 3
