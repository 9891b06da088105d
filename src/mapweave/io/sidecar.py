"""Ground-truth files the simulator writes beside a recording (layout ``<agent>/bag``).

``label_images.npz`` holds one class image per camera frame (what a perfect image segmenter
would output: the input of the ``labels`` segmentation source's confusion model), and
``gt_lidar_origin.tum`` the true LiDAR poses in the agent's origin frame. Both are looked up in
the input folder itself, then beside it. The per-point ``labels.npz`` is never read here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.io.npzfile import load_npz
from mapweave.types import Trajectory


@dataclass
class LabelImages:
    """The simulator's label images (one class image per camera frame), looked up by stamp."""

    stamps: np.ndarray
    images: np.ndarray
    labelset: str | None

    def at(self, stamp: float, tol: float = 1e-3) -> np.ndarray | None:
        """The class image of the camera frame at ``stamp`` (within ``tol`` s), or None."""
        if not len(self.stamps):
            return None
        i = int(np.argmin(np.abs(self.stamps - stamp)))
        return self.images[i] if abs(self.stamps[i] - stamp) <= tol else None


def find_label_images(path: Path) -> LabelImages | None:
    """``label_images.npz`` in or beside the input ``path``, or None."""
    path = Path(path)
    for folder in (path, path.parent):
        f = folder / "label_images.npz"
        if f.is_file():
            z = load_npz(
                f, required=("stamps", "labels"), what="label images file", newest_version=1
            )
            ls = str(z["labelset"]) if "labelset" in z else None
            return LabelImages(np.asarray(z["stamps"], float), z["labels"], ls)
    return None


def find_origin_ground_truth(path: Path) -> Trajectory | None:
    """``gt_lidar_origin.tum`` (true LiDAR poses, origin frame) in or beside ``path``, or None."""
    from mapweave.io.trajectory import read_tum

    path = Path(path)
    for folder in (path, path.parent):
        p = folder / "gt_lidar_origin.tum"
        if p.is_file():
            return read_tum(p)
    return None
