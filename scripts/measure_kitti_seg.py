"""Per-class IoU of a LiDAR segmentation model on real SemanticKITTI scans (Cityscapes-19 names).

    python scripts/measure_kitti_seg.py MODEL [MODEL ...] [--data ../shared/data/semantickitti]
        [--sequence 00] [--no-intensity] [--json out.json]

MODEL: a shipped name (``urban``, ``urban_hdl64``) or a path to an ``.onnx`` with its ``.json``.
Every labelled scan of the sequence is segmented with
:class:`mapweave.perception.point_segmenter.PointSegmenter`; ground truth is the SemanticKITTI raw
ids in Cityscapes-19 terms (:mod:`mapweave.eval.kitti_labels`: trunk -> vegetation, parking and
other-ground ignored). Prints per-class IoU over the sample's nine classes, their mIoU and the
point accuracy. ``--no-intensity``
feeds zeros instead of the scan's remission; ``--beam-rows`` puts each beam on its own row
(what the pipeline's ONNX point source does when the scan's beams match the model's rows)
instead of eq. (1)'s elevation rows. The scans are only measured, never trained on.
:func:`measure` is the reusable part (arrays in, scores out).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def measure(segmenter, scans, *, intensity: bool = True, beam_rows: bool = False) -> dict:
    """``scans``: iterable of (points, remission, raw labels). Scores of
    :func:`mapweave.eval.kitti_labels.score_classes` over the nine classes of the sample (per-class
    IoU, mIoU, point accuracy, points scored), all scans pooled."""
    from mapweave.eval.kitti_labels import score_classes, to_cityscapes

    truth, pred = [], []
    for pts, rem, raw in scans:
        truth.append(to_cityscapes(raw, "raw"))
        rows = _beam_rows(segmenter, pts) if beam_rows else None
        probs = segmenter.probabilities(pts, rem if intensity else None, rows)
        pred.append(np.asarray(segmenter.class_ids)[probs.argmax(1)])
    return score_classes(np.concatenate(truth), np.concatenate(pred)).to_dict()


def _beam_rows(segmenter, pts):
    """Image rows from the scan's own beams (as the pipeline's ONNX point source takes them
    when the beam count is the model's), else None (eq. 1)."""
    from mapweave.perception.sensor_geometry import estimate_geometry

    g = estimate_geometry(pts)
    ok = g.rows == segmenter.spec.rows and g.ring_rows
    return g.rows_of(pts, None) if ok else None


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
    ap.add_argument("--beam-rows", action="store_true", help="rows from the scan's beams")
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
        r = measure(
            seg,
            kitti_scans(a.data, a.sequence),
            intensity=not a.no_intensity,
            beam_rows=a.beam_rows,
        )
        out[m] = r
        per = " ".join(f"{n} {100 * v:.1f}" for n, v in r["iou"].items())
        print(f"{m}: mIoU {100 * r['miou']:.1f} %  acc {100 * r['accuracy']:.1f} %  | {per}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
