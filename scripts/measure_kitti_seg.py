"""Per-class IoU of a LiDAR segmentation model on real SemanticKITTI scans (Cityscapes-19 names).

    python scripts/measure_kitti_seg.py MODEL [MODEL ...] [--data ../shared/data/semantickitti]
        [--sequence 00] [--no-intensity] [--json out.json]

MODEL: a shipped name (``urban``, ``urban_hdl64``) or a path to an ``.onnx`` with its ``.json``.
Every labelled scan of the sequence is segmented with
:class:`mapweave.perception.point_segmenter.PointSegmenter`; ground truth is the SemanticKITTI raw
ids mapped to the model's Cityscapes-19 classes by :data:`RAW_TO_CITYSCAPES` (the semantic-kitti
learning map's classes under their Cityscapes names; trunk -> vegetation; parking, other-ground,
other-structure, other-object, outliers and unlabelled are ignored). Prints per-class IoU over the
classes present in the ground truth, mIoU over those, and point accuracy. ``--no-intensity``
feeds zeros instead of the scan's remission. The scans are only measured, never trained on.
:func:`measure` is the reusable part (arrays in, scores out).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: SemanticKITTI raw id -> Cityscapes-19 class name (None: ignored)
RAW_TO_CITYSCAPES = {
    10: "car", 11: "bicycle", 13: "bus", 15: "motorcycle", 16: "train", 18: "truck",
    20: "truck", 30: "person", 31: "rider", 32: "rider", 40: "road", 60: "road",
    48: "sidewalk", 50: "building", 51: "fence", 70: "vegetation", 71: "vegetation",
    72: "terrain", 80: "pole", 81: "traffic sign",
    252: "car", 253: "rider", 254: "person", 255: "rider", 256: "train", 257: "bus",
    258: "truck", 259: "truck",
}  # fmt: skip


def gt_ids(raw: np.ndarray, class_names: list[str], class_ids: list[int]) -> np.ndarray:
    """Label-set ids of the model's classes for SemanticKITTI raw ids; -1 = ignored."""
    by_name = dict(zip(class_names, class_ids, strict=True))
    lut = np.full(260, -1, np.int64)
    for r, name in RAW_TO_CITYSCAPES.items():
        lut[r] = by_name.get(name, -1)
    sem = np.asarray(raw).astype(np.int64) & 0xFFFF
    return np.where(sem < len(lut), lut[np.minimum(sem, len(lut) - 1)], -1)


def measure(segmenter, scans, *, intensity: bool = True) -> dict:
    """``scans``: iterable of (points, remission, raw labels). Returns per-class IoU (classes
    present in the ground truth), mIoU over them, point accuracy and the points scored."""
    names, ids = list(segmenter.meta["class_names"]), list(segmenter.class_ids)
    inter, union, gt_n = {}, {}, {}
    right = total = 0
    for pts, rem, raw in scans:
        gt = gt_ids(raw, names, ids)
        pred = np.asarray(segmenter.predict(pts, rem if intensity else None))
        ok = gt >= 0
        g, p = gt[ok], pred[ok]
        right += int((g == p).sum())
        total += int(ok.sum())
        for cid, name in zip(ids, names, strict=True):
            gi, pi = g == cid, p == cid
            inter[name] = inter.get(name, 0) + int((gi & pi).sum())
            union[name] = union.get(name, 0) + int((gi | pi).sum())
            gt_n[name] = gt_n.get(name, 0) + int(gi.sum())
    iou = {n: inter[n] / union[n] for n in names if gt_n[n] > 0}
    return dict(
        iou=iou,
        miou=float(np.mean(list(iou.values()))) if iou else 0.0,
        accuracy=right / max(total, 1),
        points=total,
    )


def kitti_scans(root: Path, sequence: str):
    from mapweave.io.kitti import KittiSequenceReader

    reader = KittiSequenceReader(root / "sequences" / sequence)
    for i in range(len(reader)):
        scan = reader[i]
        if scan.labels is not None:
            yield scan.points, scan.intensity, scan.labels


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", nargs="+")
    ap.add_argument("--data", type=Path, default=Path("../shared/data/semantickitti"))
    ap.add_argument("--sequence", default="00")
    ap.add_argument("--no-intensity", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    from mapweave.perception.point_segmenter import PointSegmenter

    if not (a.data / "sequences" / a.sequence).is_dir():
        print(f"no SemanticKITTI sequence at {a.data}/sequences/{a.sequence}", file=sys.stderr)
        return 2
    out = {}
    for m in a.models:
        seg = PointSegmenter(m, threads=a.threads)
        r = measure(seg, kitti_scans(a.data, a.sequence), intensity=not a.no_intensity)
        out[m] = r
        per = " ".join(f"{n} {100 * v:.1f}" for n, v in r["iou"].items())
        print(f"{m}: mIoU {100 * r['miou']:.1f} %  acc {100 * r['accuracy']:.1f} %  | {per}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
