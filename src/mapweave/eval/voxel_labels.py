"""Voxel-label agreement: a semantic voxel map's classes against labelled scans.

Each labelled truth point (world frame, placed with the map's own trajectory, so geometry
errors of the map do not count against its labels) falls into the map voxel whose centre is
nearest, if it lies within ``voxel_size * sqrt(3) / 2`` of that centre (the voxel's
circumsphere: exact for the voxel's own cube except near its corners, where a point may go
to a neighbour; submaps rendered at rotated anchors have rotated grids, so cubes are not
used). A voxel's truth is the majority class of its points (ties: the smaller id), ignored
truth left out. Then:

* ``agreement``: of the map voxels that have a class and a truth, the fraction whose class is
  the truth — the figure reported as the map's voxel-label agreement;
* ``point_agreement``: of the truth points in a voxel that has a class, the fraction whose
  voxel says their class (weights big flat classes by their points);
* ``coverage``: of the voxels that have a truth, the fraction that have a class;
* per-class voxel IoU over ``classes`` (:func:`mapweave.eval.kitti_labels.score_classes`
  rules: a voxel of a listed truth class labelled with any other class is a miss).

Map labels below 0 mean "no class observed" (``map.npz``, :class:`RenderedMap`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mapweave.errors import InputError
from mapweave.eval.kitti_labels import ClassScores, score_classes


@dataclass
class VoxelAgreement:
    """Result of :func:`voxel_label_agreement` (see the module docstring)."""

    agreement: float
    point_agreement: float
    coverage: float
    voxels_compared: int
    voxels_with_truth: int
    points_in_map: int
    points_total: int
    classes: ClassScores | None = None
    per_class_agreement: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {
            "agreement": self.agreement,
            "point_agreement": self.point_agreement,
            "coverage": self.coverage,
            "voxels_compared": self.voxels_compared,
            "voxels_with_truth": self.voxels_with_truth,
            "points_in_map": self.points_in_map,
            "points_total": self.points_total,
            "per_class_agreement": self.per_class_agreement,
        }
        if self.classes is not None:
            out["voxel_iou"] = self.classes.iou
            out["voxel_miou"] = self.classes.miou
        return out


def voxel_label_agreement(
    centres: np.ndarray,
    labels: np.ndarray,
    voxel_size: float,
    points: np.ndarray,
    truth: np.ndarray,
    *,
    ignore: Sequence[int] = (255,),
    classes: Sequence[str] | None = None,
    labelset: str = "cityscapes19",
) -> VoxelAgreement:
    """Agreement of map voxels (``centres`` (M, 3), ``labels`` (M,), -1 = none) with truth
    points (``points`` (N, 3) world frame, ``truth`` (N,) ids of the same label set)."""
    centres = _xyz(centres, "centres")
    points = _xyz(points, "points")
    labels = np.asarray(labels, np.int64).reshape(-1)
    truth = np.asarray(truth, np.int64).reshape(-1)
    if len(labels) != len(centres) or len(truth) != len(points):
        raise InputError(
            f"{len(centres)} centres / {len(labels)} labels, {len(points)} points / "
            f"{len(truth)} truth labels: lengths differ",
            field="labels",
        )
    if not np.isfinite(voxel_size) or voxel_size <= 0:
        raise InputError(f"voxel_size must be > 0, got {voxel_size}", field="voxel_size")
    valid = ~np.isin(truth, list(ignore)) & (truth >= 0)
    vox = _nearest_voxel(centres, points[valid], voxel_size)
    t = truth[valid]
    inside = vox >= 0
    vox, t = vox[inside], t[inside]
    major, has_truth = _majority(vox, t, len(centres))
    mapped = labels >= 0
    both = has_truth & mapped
    on_labelled = mapped[vox]
    pt_ok = labels[vox[on_labelled]] == t[on_labelled]
    agree = labels[both] == major[both]
    res = VoxelAgreement(
        agreement=_frac(agree.sum(), both.sum()),
        point_agreement=_frac(pt_ok.sum(), on_labelled.sum()),
        coverage=_frac(both.sum(), has_truth.sum()),
        voxels_compared=int(both.sum()),
        voxels_with_truth=int(has_truth.sum()),
        points_in_map=int(inside.sum()),
        points_total=int(valid.sum()),
    )
    from mapweave.labels import builtin

    ls = builtin(labelset)
    for c in np.unique(major[both]):
        sel = major[both] == c
        res.per_class_agreement[ls.name_of(int(c))] = float(agree[sel].mean())
    if classes is not None and both.any():
        res.classes = score_classes(major[both], labels[both], classes, labelset)
    return res


def _xyz(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a, np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"expected an (N, 3) array, got shape {a.shape}", field=name)
    return a


def _nearest_voxel(centres: np.ndarray, points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Index of the nearest centre within the voxel's circumsphere, -1 where none."""
    if len(centres) == 0 or len(points) == 0:
        return np.full(len(points), -1, np.int64)
    reach = voxel_size * np.sqrt(3.0) / 2.0 * (1 + 1e-9)
    d, i = cKDTree(centres).query(points, distance_upper_bound=reach)
    return np.where(np.isfinite(d), i, -1).astype(np.int64)


def _majority(vox: np.ndarray, t: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(majority truth id per voxel, whether the voxel has any truth point)."""
    major = np.full(m, -1, np.int64)
    if len(vox) == 0:
        return major, np.zeros(m, bool)
    ids, tk = np.unique(t, return_inverse=True)
    counts = np.zeros((m, len(ids)), np.int64)
    np.add.at(counts, (vox, tk), 1)
    has = counts.sum(1) > 0
    major[has] = ids[counts[has].argmax(1)]  # argmax: the first (smallest id) of a tie
    return major, has


def _frac(num, den) -> float:
    return float(num) / float(den) if den else float("nan")


def truth_ids(labels: np.ndarray, source: str, target: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Scan labels of label set ``source`` (``semantickitti`` = raw ids) as ids of the map's
    label set ``target``, and the ids to ignore there."""
    from mapweave.eval.kitti_labels import CITYSCAPES_IGNORE, to_cityscapes
    from mapweave.labels import load_labelset

    tgt = load_labelset(target)
    if source == "semantickitti" and target == "cityscapes19":
        return to_cityscapes(labels, "raw"), (CITYSCAPES_IGNORE,)
    if source == target:
        src = load_labelset(source)
        ids = src.map_raw(np.asarray(labels) & 0xFFFF) if src.learning_map else labels
        return np.asarray(ids, np.int64), tuple(sorted(tgt.ignore))
    raise InputError(
        f"scan labels of label set {source!r} cannot be compared with a {target!r} map "
        "(known: the same set, or semantickitti raw ids against cityscapes19)",
        field="labelset",
    )


def map_label_agreement(
    session: str | Path,
    labelled: str | Path | None = None,
    *,
    classes: Sequence[str] | None = None,
    max_dt: float = 1e-3,
) -> VoxelAgreement:
    """Voxel-label agreement of a session folder's map (its submaps rendered at their
    anchors) with the labelled scans of ``labelled`` (a SemanticKITTI-layout sequence;
    default: the session's input), each placed with the session trajectory's pose at its
    stamp (a scan without a pose within ``max_dt`` s is skipped)."""
    from mapweave.io.registry import open_input
    from mapweave.pipeline.session import Session

    s = Session.load(session)
    target = s.manifest.get("labelset")
    if not target:
        raise InputError(
            "the session's map has no classes (no segmentation ran)",
            path=s.path / "manifest.json",
            field="labelset",
        )
    sub = s.submaps()
    rendered = sub.render()
    reader = open_input(labelled if labelled is not None else s.input_path())
    source = getattr(reader, "point_labelset", None)
    if not source:
        raise InputError("the scans carry no labels", path=reader.path, field="labels")
    pts, tru, ignore = [], [], ()
    stamps = s.trajectory.stamps
    for scan in reader.scans():
        if scan.labels is None:
            continue
        k = int(np.argmin(np.abs(stamps - scan.stamp))) if len(stamps) else -1
        if k < 0 or abs(stamps[k] - scan.stamp) > max_dt:
            continue
        T = s.trajectory.poses[k]
        pts.append(scan.points.astype(np.float64) @ T[:3, :3].T + T[:3, 3])
        ids, ignore = truth_ids(scan.labels, source, target)
        tru.append(ids)
    if not pts:
        raise InputError(
            "no labelled scan has a pose in the session's trajectory",
            path=s.path / "trajectory.tum",
        )
    return voxel_label_agreement(
        rendered.points,
        rendered.labels,
        sub.voxel_size,
        np.concatenate(pts),
        np.concatenate(tru),
        ignore=ignore,
        classes=classes,
        labelset=target,
    )
