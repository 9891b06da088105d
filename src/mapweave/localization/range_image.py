"""Semantic range images: range and class per pixel, by the spherical projection of eq. (1).

The projection (pixel of a point, row elevations, column azimuths, the z-buffer) is
:class:`mapweave.perception.range_projection.ProjectionSpec`, the same one the LiDAR
segmenter's network input is made with; localization uses it at the sensor's own width (16 x
1800 for a VLP-16, the spec's default). Here a pixel holds the range and the label of the
nearest point that falls into it; empty pixels hold range ``0`` and label ``-1``. Rendering
expected images from a prior map lives in :mod:`mapweave.localization.render`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.perception.range_projection import ProjectionSpec, check_points, nearest_points

EMPTY_LABEL = -1


@dataclass
class RangeImage:
    """``range`` (rows, cols) float32 metres (0 = empty); ``labels`` int16 (-1 = empty)."""

    range: np.ndarray
    labels: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.range > 0


def project_scan(points: np.ndarray, labels: np.ndarray | None, spec: ProjectionSpec) -> RangeImage:
    """The semantic range image of a scan (eq. 1), nearest point per pixel.

    ``labels`` (N,) are class ids (None gives an all-empty label channel where points exist
    as label 0).
    """
    pts = check_points(points)
    if labels is None:
        labels = np.zeros(len(pts), dtype=np.int64)
    labels = np.asarray(labels).reshape(-1)
    if len(labels) != len(pts):
        raise InputError(f"{len(labels)} labels for {len(pts)} points", field="labels")
    row, col, r = spec.pixel_of(pts)
    winner = nearest_points(row, col, r, spec)
    occ = winner >= 0
    rng_img = np.zeros((spec.rows, spec.cols), dtype=np.float32)
    lab_img = np.full((spec.rows, spec.cols), EMPTY_LABEL, dtype=np.int16)
    rng_img[occ] = r[winner[occ]]
    lab_img[occ] = labels[winner[occ]]
    return RangeImage(rng_img, lab_img)
