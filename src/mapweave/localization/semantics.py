"""Where the query scans' labels come from: a LiDAR segmenter, or ground truth on request.

Semantic localization compares the labels of each query scan with the prior map's (eq. 2 of
paper 003). A real robot's scans carry no labels, so ``mapweave localize`` labels them with the
LiDAR point segmenter (:class:`mapweave.perception.point_segmenter.PointSegmenter`, the most
probable class per point) before they are projected into semantic range images (eq. 1):

- ``auto`` (the default in the semantic modes): the shipped model that fits the input's LiDAR
  (its geometry estimated from the first scan, :mod:`mapweave.perception.sensor_geometry`) and
  the map's label set (:func:`mapweave.perception.point_segmenter.choose_model`);
- a shipped model's name (``garage``, ``urban``, ``urban_hdl64``, ...) or an ``.onnx`` path with
  its ``.json`` metadata beside it;
- ``labels``: the scans' own per-point labels (a SemanticKITTI folder's, a user's bag with a
  label field), else the ground truth shipped beside the input (the simulator's
  ``labels.npz``) -- ground truth, so every output of the run says "ground-truth semantics".

The model must label in the map's label set: a model whose ``labelset`` is not the map's, or a
map whose labels are not classes of the model's set, is refused with an :class:`InputError`
naming the model's metadata file (field ``labelset``) or the map file (field ``label``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import load_labelset
from mapweave.types import Scan

log = logging.getLogger(__name__)

#: ``--segmenter`` value that uses the scans' own labels (ground truth).
GROUND_TRUTH = "labels"
#: ``--segmenter`` value that picks the shipped model fitting the input (the default).
AUTO = "auto"
#: What every output says when the query labels are the ground truth.
ORACLE_BANNER = "ground-truth semantics"


@dataclass
class ScanLabeller:
    """Per-point labels of query scans: the segmenter's most probable class (``source`` the
    model's name or path), or with ``source == "labels"`` the scans' own labels."""

    source: str
    labelset: str | None
    point_source: object | None = None  # perception.point_segmenter.OnnxPointSource
    #: ground truth shipped beside the input (io.sidecar.PointLabels: the simulator's
    #: labels.npz) for scans without labels of their own; only with ``source == "labels"``
    truth: object | None = None

    @property
    def oracle(self) -> bool:
        """True when the labels are the scans' own (ground truth)."""
        return self.point_source is None

    def describe(self) -> str:
        if self.oracle:
            return f"{ORACLE_BANNER} (the query scans' labels are the ground truth)"
        return f"learned semantics (LiDAR segmenter {self.source}, {self.labelset})"

    def with_truth(self, scan: Scan) -> Scan:
        """``scan`` with the ground-truth labels shipped beside the input when it has none of
        its own (ground truth only; call it before odometry filters the points)."""
        if not self.oracle or scan.labels is not None or self.truth is None:
            return scan
        labels = self.truth.at(scan.stamp, len(scan.points))
        return scan if labels is None else replace(scan, labels=labels)

    def __call__(self, scan: Scan, *, path: Path | None = None) -> np.ndarray:
        """(N,) int64 labels of ``scan``'s points (label-set ids)."""
        if self.point_source is None:
            if scan.labels is None:
                raise InputError(
                    f"scan {scan.index} has no per-point labels (--segmenter labels uses the "
                    "scans' own; use --segmenter auto or a model to label them)",
                    path=path,
                    field="labels",
                )
            return np.asarray(scan.labels, np.int64)
        probs = self.point_source.probabilities(scan)
        ids = np.asarray(self.point_source.class_ids, np.int64)
        return ids[probs.argmax(axis=1)] if len(probs) else np.zeros(0, np.int64)


def scan_labeller(
    segmenter: str,
    first_scan: Scan,
    *,
    map_path: Path,
    map_labels: np.ndarray,
    map_labelset: str | None,
    threads: int = 2,
    truth=None,
) -> ScanLabeller:
    """The :class:`ScanLabeller` for ``segmenter`` (``auto``, ``labels``, a shipped name or an
    ``.onnx`` path), checked against the map (``map_labels``, its label set ``map_labelset``:
    None when unknown); ``first_scan`` gives the input's LiDAR geometry; ``truth``: the
    input's shipped ground truth (``Reader.point_labels()``) for ``labels``."""
    if segmenter == GROUND_TRUTH:
        return ScanLabeller(GROUND_TRUTH, map_labelset, truth=truth)
    from mapweave.perception.point_segmenter import (
        OnnxPointSource,
        PointSegmenter,
        choose_model,
        shipped_models,
    )
    from mapweave.perception.sensor_geometry import estimate_geometry

    known = [AUTO, GROUND_TRUTH, *shipped_models()]
    if segmenter not in known and not Path(segmenter).is_file():
        raise InputError(
            f"no such segmentation model: expected an .onnx file or one of {', '.join(known)}",
            path=Path(segmenter),
            field="--segmenter",
        )
    if segmenter == AUTO and map_labelset is None:
        raise InputError(
            "the map's label set is unknown (a PLY/PCD map without a run folder's summary.json "
            "beside it does not say it), so no shipped LiDAR segmenter can be picked: pass "
            "--labelset NAME or --segmenter NAME|MODEL.onnx",
            path=map_path,
            field="labelset",
        )
    geometry = estimate_geometry(first_scan.points, first_scan.ring)
    choice = choose_model(segmenter, geometry, map_labelset)
    if choice.model is None:
        raise InputError(choice.warning or choice.info, field="--segmenter")
    if choice.warning:
        log.warning("localize: %s", choice.warning)
    log.info("localize: %s", choice.info)
    seg = PointSegmenter(choice.model, threads=threads)
    _check_labels(seg, map_path, map_labels, map_labelset)
    source = OnnxPointSource(seg)
    source.use_sensor(geometry)
    return ScanLabeller(choice.model, seg.meta["labelset"], source)


def _check_labels(seg, map_path: Path, map_labels: np.ndarray, map_labelset: str | None) -> None:
    """The model labels in the map's label set, and every map label is one of its classes."""
    from mapweave.localization.mcl import noise_labels

    mine = load_labelset(seg.meta["labelset"])
    if map_labelset is not None and load_labelset(map_labelset).name != mine.name:
        raise InputError(
            f"the model labels points in {mine.name!r}, the map's labels are "
            f"{load_labelset(map_labelset).name!r} ({map_path}); pick a model of the map's "
            "label set",
            path=seg.path.with_suffix(".json"),
            field="labelset",
        )
    allowed = set(seg.class_ids) | set(noise_labels(mine))
    ids = np.unique(np.asarray(map_labels)[np.asarray(map_labels) >= 0])
    extra = [int(i) for i in ids if int(i) not in allowed]
    if extra:
        raise InputError(
            f"map labels {extra[:8]} are not classes of the model's label set {mine.name!r} "
            f"({seg.path.with_suffix('.json').name}: ids {min(seg.class_ids)}-"
            f"{max(seg.class_ids)}); the map and the model must share a label set",
            path=map_path,
            field="label",
        )
