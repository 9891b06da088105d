"""SemanticKITTI labels in Cityscapes-19 terms, and scores over the classes a real scan holds.

The simulator-trained urban LiDAR models speak ``cityscapes19``; SemanticKITTI's truth is raw
ids (10 car, 40 road, ...). Raw ids go through the semantic-kitti-api ``learning_map``
(:meth:`mapweave.labels.LabelSet.map_raw` of the built-in ``semantickitti`` set) to its 19
training classes, then through :data:`SEMANTICKITTI_TO_CITYSCAPES` to Cityscapes ids. The
correspondence is the usual one (same class names) with three choices stated here:

* ``trunk`` -> ``vegetation`` (Cityscapes' vegetation includes trunks);
* ``bicyclist`` and ``motorcyclist`` -> ``rider``; ``other-vehicle`` (buses, trailers, trams)
  -> ``bus``;
* ``parking`` and ``other-ground`` -> ignored (255): Cityscapes has no evaluated class for
  either (its ``parking`` is a void class), and guessing road or terrain would score the
  model on a choice the data does not make. ``unlabeled``, ``outlier``, ``other-structure``
  and ``other-object`` are ignored by the learning map itself.

Scores (:func:`score_classes`) are per point over a fixed list of classes, by default
:data:`KITTI_SEQ00_CLASSES` (the nine classes with points in the SemanticKITTI sample of
sequence 00). Unlike :func:`mapweave.eval.segmentation.evaluate`, a prediction of a class
outside the list is *not* dropped: it is a miss of the point's true class (the model has no
way to know which classes a scene holds); truth outside the list (and ignored truth) is
dropped. ``mIoU`` is the mean over the listed classes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import builtin

#: SemanticKITTI training id (learning_map's output, 0 = ignored) -> cityscapes19 id.
SEMANTICKITTI_TO_CITYSCAPES: dict[int, int] = {
    0: 255,  # unlabeled / outlier / other-structure / other-object
    1: 13,  # car
    2: 18,  # bicycle
    3: 17,  # motorcycle
    4: 14,  # truck
    5: 15,  # other-vehicle -> bus
    6: 11,  # person
    7: 12,  # bicyclist -> rider
    8: 12,  # motorcyclist -> rider
    9: 0,  # road (incl. lane-marking)
    10: 255,  # parking: no evaluated Cityscapes class
    11: 1,  # sidewalk
    12: 255,  # other-ground: no Cityscapes class
    13: 2,  # building
    14: 4,  # fence
    15: 8,  # vegetation
    16: 8,  # trunk -> vegetation
    17: 9,  # terrain
    18: 5,  # pole
    19: 7,  # traffic-sign
}
CITYSCAPES_IGNORE = 255

#: The cityscapes19 classes present in ../shared/data/semantickitti/sequences/00 (scans 0-2).
KITTI_SEQ00_CLASSES: tuple[str, ...] = (
    "road",
    "sidewalk",
    "building",
    "fence",
    "pole",
    "traffic sign",
    "vegetation",
    "terrain",
    "car",
)

_LUT = np.full(20, CITYSCAPES_IGNORE, np.int64)
_LUT[list(SEMANTICKITTI_TO_CITYSCAPES)] = list(SEMANTICKITTI_TO_CITYSCAPES.values())


def to_cityscapes(ids: np.ndarray, space: str) -> np.ndarray:
    """Class ids of ``space`` as cityscapes19 ids (int64; 255 = ignored).

    ``space``: ``raw`` (SemanticKITTI raw ids, lower 16 bits of a .label word; higher bits
    are dropped), ``semantickitti`` (its training ids 0..19), ``cityscapes19`` (unchanged).
    """
    a = np.asarray(ids).astype(np.int64)
    if space == "cityscapes19":
        return a
    if space == "raw":
        a = builtin("semantickitti").map_raw(a & 0xFFFF).astype(np.int64)
    elif space != "semantickitti":
        raise InputError(
            f"unknown label space {space!r} (raw, semantickitti or cityscapes19)", field="space"
        )
    ok = (a >= 0) & (a < len(_LUT))
    return np.where(ok, _LUT[np.clip(a, 0, len(_LUT) - 1)], CITYSCAPES_IGNORE)


@dataclass
class ClassScores:
    """Per-class IoU over the listed classes, their mean, and the point accuracy."""

    iou: dict[str, float]
    miou: float
    accuracy: float
    points: int
    confusion: np.ndarray  # (K, max id + 2): rows the listed classes, columns every id + other

    def to_dict(self) -> dict:
        return {
            "miou": self.miou,
            "accuracy": self.accuracy,
            "iou": self.iou,
            "points": self.points,
        }


def score_classes(
    truth: np.ndarray,
    pred: np.ndarray,
    classes: Sequence[str] = KITTI_SEQ00_CLASSES,
    labelset: str = "cityscapes19",
) -> ClassScores:
    """IoU per listed class of ``pred`` against ``truth`` (ids of ``labelset``; see the
    module docstring for what counts). A listed class with no truth and no prediction is an
    InputError: the list says which classes the data holds."""
    ls = builtin(labelset)
    t = np.asarray(truth, np.int64).reshape(-1)
    p = np.asarray(pred, np.int64).reshape(-1)
    if t.shape != p.shape:
        raise InputError(f"{t.size} truth labels but {p.size} predictions", field="labels")
    want = np.array([ls.id_of(c) for c in classes], np.int64)
    n = max(ls.ids) + 2  # every id of the set, + one slot for "anything else"
    other = n - 1
    row = np.full(n, -1, np.int64)
    row[want] = np.arange(len(want))
    kt = np.where((t >= 0) & (t < other), row[np.clip(t, 0, other - 1)], -1)
    keep = kt >= 0
    pc = np.where((p >= 0) & (p < other), p, other)[keep]
    cm = np.zeros((len(want), n), np.int64)
    np.add.at(cm, (kt[keep], pc), 1)
    tp = cm[np.arange(len(want)), want].astype(float)
    fn = cm.sum(1) - tp
    fp = cm[:, want].sum(0) - tp
    denom = tp + fp + fn
    if np.any(denom == 0):
        absent = [c for c, d in zip(classes, denom, strict=True) if d == 0]
        raise InputError(f"classes {absent} have neither truth nor prediction", field="classes")
    iou = tp / denom
    total = int(keep.sum())
    return ClassScores(
        iou={c: float(v) for c, v in zip(classes, iou, strict=True)},
        miou=float(iou.mean()),
        accuracy=float(tp.sum() / total) if total else float("nan"),
        points=total,
        confusion=cm,
    )
