"""mIoU / confusion matrix against hand-computed values and real SemanticKITTI labels."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.eval.segmentation import (
    confusion_matrix,
    evaluate,
    evaluate_labelset,
    scores_from_confusion,
    semantic_part,
)
from mapweave.labels import builtin

GT = np.array([0, 0, 0, 1, 1, 2])
PRED = np.array([0, 0, 1, 1, 2, 2])


def test_hand_made_confusion_matrix():
    cm = confusion_matrix(GT, PRED, 3)
    np.testing.assert_array_equal(cm, [[2, 1, 0], [0, 1, 1], [0, 0, 1]])
    res = scores_from_confusion(cm)
    np.testing.assert_allclose(res.iou, [2 / 3, 1 / 3, 1 / 2])
    assert res.miou == pytest.approx(0.5)
    assert res.accuracy == pytest.approx(4 / 6)


def test_ignored_class_dropped_from_rows_and_columns():
    res = evaluate(GT, PRED, 3, ignore=[2])
    # remaining matrix [[2, 1], [0, 1]]: IoU0 = 2/3, IoU1 = 1/2
    np.testing.assert_allclose(res.iou[:2], [2 / 3, 1 / 2])
    assert np.isnan(res.iou[2])
    assert res.miou == pytest.approx(7 / 12)
    assert res.accuracy == pytest.approx(3 / 4)


def test_absent_class_left_out_of_mean():
    res = evaluate(np.array([0, 1]), np.array([0, 1]), 4)
    assert res.miou == pytest.approx(1.0)
    assert np.isnan(res.iou[2]) and np.isnan(res.iou[3])


def test_bad_input_raises():
    with pytest.raises(InputError, match="outside"):
        confusion_matrix(np.array([0, 5]), np.array([0, 1]), 3)
    with pytest.raises(InputError, match="predictions"):
        confusion_matrix(np.array([0, 1, 2]), np.array([0, 1]), 3)


def _read_labels(seq, idx=0):
    return np.fromfile(seq / "labels" / f"{idx:06d}.label", dtype=np.uint32)


@pytest.mark.realdata
def test_real_semantickitti_labels_vs_themselves(semantickitti_seq):
    raw = semantic_part(_read_labels(semantickitti_seq))
    res = evaluate_labelset(raw, raw, builtin("semantickitti"), raw=True)
    assert res.miou == pytest.approx(1.0)
    assert res.accuracy == pytest.approx(1.0)


@pytest.mark.realdata
def test_real_semantickitti_cars_predicted_as_road(semantickitti_seq):
    ks = builtin("semantickitti")
    gt = ks.map_raw(semantic_part(_read_labels(semantickitti_seq)))
    car, road = ks.id_of("car"), ks.id_of("road")
    n_car, n_road = np.count_nonzero(gt == car), np.count_nonzero(gt == road)
    assert n_car > 0 and n_road > 0
    pred = np.where(gt == car, road, gt)
    res = evaluate_labelset(gt, pred, ks)
    assert res.iou[car] == 0.0
    assert res.iou[road] == pytest.approx(n_road / (n_road + n_car))
    present = {int(c) for c in np.unique(gt) if c not in ks.ignore}
    others = [res.iou[c] for c in present - {car, road}]
    assert all(v == 1.0 for v in others)
    assert res.miou == pytest.approx((sum(others) + n_road / (n_road + n_car)) / len(present))
