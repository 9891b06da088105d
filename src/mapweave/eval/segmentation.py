"""Semantic segmentation scores: confusion matrix, per-class IoU and mIoU (paper 003, eq. 3).

``mIoU = 1/C sum_c TP_c / (TP_c + FP_c + FN_c)`` over the classes that count. Conventions
(those of the semantic-kitti-api): points whose ground truth is an ignored class are dropped,
and predictions *of* an ignored class are dropped too (neither FP nor FN); a class that appears
neither in the ground truth nor in the prediction has no IoU (0/0) and is left out of the mean
(reported as NaN), so C counts the classes present.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import LabelSet


def confusion_matrix(gt: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """(C, C) int64 counts; row = ground-truth class, column = predicted class."""
    g = np.asarray(gt).reshape(-1).astype(np.int64)
    p = np.asarray(pred).reshape(-1).astype(np.int64)
    if g.shape != p.shape:
        raise InputError(f"{g.size} ground-truth labels but {p.size} predictions", field="labels")
    for name, a in (("ground truth", g), ("prediction", p)):
        if a.size and (a.min() < 0 or a.max() >= num_classes):
            raise InputError(
                f"{name} holds class ids outside 0..{num_classes - 1} "
                f"(min {a.min()}, max {a.max()})",
                field="labels",
            )
    return np.bincount(g * num_classes + p, minlength=num_classes**2).reshape(
        num_classes, num_classes
    )


@dataclass
class SegmentationResult:
    """Scores of one evaluation. ``iou[c]`` is NaN for ignored and absent classes."""

    confusion: np.ndarray
    iou: np.ndarray
    miou: float
    accuracy: float
    class_names: tuple[str, ...]
    ignore: tuple[int, ...]

    def per_class(self) -> dict[str, float]:
        return {
            n: float(v)
            for n, v, k in zip(self.class_names, self.iou, range(len(self.iou)), strict=True)
            if k not in self.ignore
        }

    def to_dict(self) -> dict:
        return {
            "miou": self.miou,
            "accuracy": self.accuracy,
            "iou": {k: (None if np.isnan(v) else v) for k, v in self.per_class().items()},
            "points": int(self.confusion.sum()),
        }


def scores_from_confusion(
    confusion: np.ndarray,
    ignore: Iterable[int] = (),
    class_names: Sequence[str] | None = None,
) -> SegmentationResult:
    """Per-class IoU, mIoU and overall accuracy of a confusion matrix (rows = ground truth)."""
    cm = np.array(confusion, dtype=np.int64)
    if cm.ndim != 2 or cm.shape[0] != cm.shape[1]:
        raise InputError(f"a confusion matrix must be square, got shape {cm.shape}")
    c = cm.shape[0]
    ign = tuple(sorted({int(i) for i in ignore if 0 <= int(i) < c}))
    cm[list(ign), :] = 0
    cm[:, list(ign)] = 0
    tp = np.diag(cm).astype(np.float64)
    fp = cm.sum(axis=0) - tp
    fn = cm.sum(axis=1) - tp
    denom = tp + fp + fn
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(denom > 0, tp / denom, np.nan)
    iou[list(ign)] = np.nan
    total = cm.sum()
    names = tuple(class_names) if class_names is not None else tuple(str(i) for i in range(c))
    valid = ~np.isnan(iou)
    return SegmentationResult(
        confusion=cm,
        iou=iou,
        miou=float(iou[valid].mean()) if valid.any() else float("nan"),
        accuracy=float(tp.sum() / total) if total else float("nan"),
        class_names=names,
        ignore=ign,
    )


def evaluate(
    gt: np.ndarray,
    pred: np.ndarray,
    num_classes: int,
    ignore: Iterable[int] = (),
    class_names: Sequence[str] | None = None,
) -> SegmentationResult:
    """Scores of predicted class ids against ground-truth ids (both 0..num_classes-1)."""
    return scores_from_confusion(confusion_matrix(gt, pred, num_classes), ignore, class_names)


def evaluate_labelset(
    gt: np.ndarray, pred: np.ndarray, labelset: LabelSet, *, raw: bool = False
) -> SegmentationResult:
    """Scores in a label set's training ids; ``raw`` maps raw ids (SemanticKITTI) first.

    Class ids are assumed dense (0..len-1), which holds for the built-in label sets.
    """
    if raw:
        gt, pred = labelset.map_raw(gt), labelset.map_raw(pred)
    n = max(labelset.ids) + 1
    names = [labelset.name_of(i) for i in range(n)]
    return evaluate(gt, pred, n, labelset.ignore, names)


def semantic_part(label_words: np.ndarray) -> np.ndarray:
    """Semantic ids of SemanticKITTI ``.label`` words (lower 16 bits; upper 16 = instance)."""
    return (np.asarray(label_words).astype(np.uint32) & 0xFFFF).astype(np.int64)
