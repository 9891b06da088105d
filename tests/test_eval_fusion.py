"""Fusion statistics on hand-made voxel arrays (values from paper 004's Tables I-II)."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.eval.fusion import (
    example_rows,
    exchange_summary,
    fusion_stats,
    label_accuracy,
    match_voxels,
)

ROAD, CAR = 0, 1


def test_match_voxels_by_keys():
    a = np.array([[0, 0, 0], [1, 2, 3], [5, 5, 5], [-1, 0, 2]])
    b = np.array([[5, 5, 5], [9, 9, 9], [-1, 0, 2]])
    ia, ib = match_voxels(a, b)
    pairs = sorted(zip(ia.tolist(), ib.tolist(), strict=True))
    assert pairs == [(2, 0), (3, 2)]


def test_accuracy_and_corrected_strengthened_counts():
    gt = np.array([CAR, CAR, CAR, ROAD, ROAD, ROAD, 7])
    before_l = np.array([ROAD, ROAD, CAR, ROAD, ROAD, CAR, ROAD])
    before_p = np.array([0.638, 0.711, 0.9, 0.695, 0.810, 0.6, 0.5])
    after_l = np.array([CAR, CAR, CAR, ROAD, ROAD, ROAD, ROAD])
    after_p = np.array([0.894, 0.969, 0.8, 0.784, 0.886, 0.7, 0.5])
    assert label_accuracy(before_l, gt, ignore=[7]) == pytest.approx(3 / 6)
    s = fusion_stats(before_l, before_p, after_l, after_p, gt, ignore=[7])
    assert s.voxels == 6
    assert s.accuracy_before == pytest.approx(3 / 6)
    assert s.accuracy_after == pytest.approx(1.0)
    assert s.corrected == 3 and s.broken == 0
    assert s.strengthened == 2 and s.weakened == 1
    assert s.mean_gain_true == pytest.approx(((0.8 - 0.9) + (0.784 - 0.695) + (0.886 - 0.810)) / 3)


def test_changes_within_the_tolerance_are_neither_strengthened_nor_weakened():
    """Right before and after, moved by -0.002 (rounding), -0.05 and +0.003, +0.2."""
    gt = np.array([CAR, CAR, CAR, CAR])
    lab = np.array([CAR, CAR, CAR, CAR])
    before = np.array([0.900, 0.900, 0.700, 0.700])
    after = np.array([0.898, 0.850, 0.703, 0.900])
    plain = fusion_stats(lab, before, lab, after, gt)
    assert (plain.strengthened, plain.weakened) == (2, 2)
    s = fusion_stats(lab, before, lab, after, gt, tolerance=1 / 255)
    assert (s.strengthened, s.weakened) == (1, 1)
    assert s.mean_gain_true == pytest.approx(plain.mean_gain_true)  # the mean is unchanged
    with pytest.raises(InputError, match="tolerance"):
        fusion_stats(lab, before, lab, after, gt, tolerance=-0.1)


def test_example_rows_like_tables_1_and_2():
    gt = np.array([CAR, CAR, ROAD, ROAD])
    r1 = (np.array([ROAD, ROAD, ROAD, ROAD]), np.array([0.638, 0.711, 0.695, 0.810]))
    r2 = (np.array([CAR, CAR, ROAD, ROAD]), np.array([0.973, 0.985, 0.773, 0.855]))
    fused = (np.array([CAR, CAR, ROAD, ROAD]), np.array([0.894, 0.969, 0.784, 0.886]))
    t1 = example_rows([r1, r2], fused, gt, "corrected")
    assert [r["voxel"] for r in t1] == [0, 1]
    assert t1[0]["robot1"] == (ROAD, 0.638) and t1[0]["global"] == (CAR, 0.894)
    t2 = example_rows([r1, r2], fused, gt, "strengthened")
    assert [r["voxel"] for r in t2] == [2, 3]
    with pytest.raises(InputError):
        example_rows([r1, r2], fused, gt, "other")


def test_exchange_summary():
    s = exchange_summary({"uav1": 1000, "uav2": 3000}, {"uav1": 40000, "uav2": 60000})
    assert s["total_bytes"] == 4000
    assert s["ratio_to_raw"] == pytest.approx(0.04)
