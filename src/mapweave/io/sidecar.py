"""Ground-truth files the simulator writes beside a recording (layout ``<agent>/bag``).

``label_images.npz`` holds one class image per camera frame (what a perfect image segmenter
would output: the input of the ``labels`` segmentation source's confusion model), and
``gt_lidar_origin.tum`` the true LiDAR poses in the agent's origin frame, ``labels.npz`` the
class of every scan point (the simulator's PointCloud2 carries no ``label`` field, like a real
sensor's; :func:`find_point_labels` reads it for ``--point-seg labels`` only). All are looked up
in the input folder itself, then beside it.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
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


@dataclass
class PointLabels:
    """The simulator's per-point class ids of every scan (``labels.npz``), looked up by stamp."""

    stamps: np.ndarray
    starts: np.ndarray  # (S + 1,) offsets of each scan's labels in ``labels``
    labels: np.ndarray
    labelset: str | None

    def at(self, stamp: float, n: int, tol: float = 1e-4) -> np.ndarray | None:
        """The (n,) int32 labels of the scan at ``stamp`` (within ``tol`` s), or None when
        there is no such scan or it has another point count (the points are not the same)."""
        if not len(self.stamps):
            return None
        i = int(np.argmin(np.abs(self.stamps - stamp)))
        if abs(self.stamps[i] - stamp) > tol or self.starts[i + 1] - self.starts[i] != n:
            return None
        return self.labels[self.starts[i] : self.starts[i + 1]].astype(np.int32)


def find_point_labels(path: Path) -> PointLabels | None:
    """``labels.npz`` (per-point ground truth, :mod:`mapweave.sim.agent`) in or beside the
    input ``path``, or None."""
    path = Path(path)
    for folder in (path, path.parent):
        f = folder / "labels.npz"
        if f.is_file():
            z = load_npz(
                f,
                required=("stamps", "counts", "labels"),
                what="point labels file",
                newest_version=1,
            )
            counts = np.asarray(z["counts"], np.int64)
            starts = np.concatenate([[0], np.cumsum(counts)])
            if starts[-1] != len(z["labels"]) or len(counts) != len(z["stamps"]):
                raise InputError(
                    f"counts sum to {int(starts[-1])} labels for {len(z['stamps'])} scans, the "
                    f"file has {len(z['labels'])} labels and {len(counts)} counts",
                    path=f,
                    field="counts",
                )
            ls = str(z["labelset"]) if "labelset" in z else None
            return PointLabels(np.asarray(z["stamps"], float), starts, z["labels"], ls)
    return None


def find_labelset(path: Path) -> str | None:
    """The label set the simulator's files in or beside ``path`` name (``label_images.npz``,
    ``labels.npz``: the name of the scene's classes, not their content), or None."""
    path = Path(path)
    for folder in (path, path.parent):
        for name in ("label_images.npz", "labels.npz"):
            f = folder / name
            if not f.is_file():
                continue
            try:
                with np.load(f, allow_pickle=False) as z:  # reads the one small array only
                    if "labelset" in z.files:
                        return str(z["labelset"])
            except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
                raise InputError(f"not a readable .npz file ({e})", path=f) from None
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
