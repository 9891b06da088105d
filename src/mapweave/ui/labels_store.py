"""Per-point labels of every frame, and the aggregated map they are edited on.

Labels live with the frames' own points (``labels[i][j]`` is the class of point ``j`` of frame
``i``; -1 = unlabelled), never with the aggregated map: the map is rebuilt from the current
poses (``world = pose_i @ p_ij``), and a label set on a map point is written back to the frame
point it came from, so labelling on a corrected map propagates to every scan, and a later pose
correction moves the labelled points with their frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.fusion.lattice import cell_index, encode

UNLABELLED = -1


@dataclass
class LabelChange:
    """What :meth:`LabelStore.assign` overwrote (global point indices, previous classes)."""

    indices: np.ndarray
    previous: np.ndarray
    value: int


class LabelStore:
    """Labels of all frames as one flat int32 array with per-frame offsets."""

    def __init__(self, sizes: np.ndarray, labels: list[np.ndarray] | None = None) -> None:
        self.sizes = np.asarray(sizes, dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)])
        self.flat = np.full(int(self.offsets[-1]), UNLABELLED, dtype=np.int32)
        if labels is not None:
            if len(labels) != len(self.sizes):
                raise InputError(
                    f"{len(labels)} label arrays for {len(self.sizes)} frames", field="labels"
                )
            for i, lab in enumerate(labels):
                self.set_frame(i, lab)

    def __len__(self) -> int:
        return len(self.flat)

    def frame(self, i: int) -> np.ndarray:
        """Labels of frame ``i`` (a view)."""
        return self.flat[self.offsets[i] : self.offsets[i + 1]]

    def set_frame(self, i: int, labels: np.ndarray) -> None:
        lab = np.asarray(labels).reshape(-1)
        if len(lab) != self.sizes[i]:
            raise InputError(
                f"frame {i}: {len(lab)} labels for {self.sizes[i]} points", field="labels"
            )
        self.frame(i)[:] = lab

    def frame_of(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(frame, point-in-frame) of global point indices."""
        idx = np.asarray(indices, dtype=np.int64)
        f = np.searchsorted(self.offsets, idx, side="right") - 1
        return f, idx - self.offsets[f]

    def assign(self, indices: np.ndarray, value: int) -> LabelChange:
        """Sets class ``value`` on global point ``indices``; returns the change for undo."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if len(idx) > 1 and not np.all(idx[1:] > idx[:-1]):
            idx = np.unique(idx)
        if len(idx) and (idx[0] < 0 or idx[-1] >= len(self.flat)):
            raise InputError("point index out of range", field="indices")
        change = LabelChange(idx, self.flat[idx].copy(), int(value))
        self.flat[idx] = value
        return change

    def revert(self, change: LabelChange) -> None:
        self.flat[change.indices] = change.previous

    def reapply(self, change: LabelChange) -> None:
        self.flat[change.indices] = change.value


def world_points(points: list[np.ndarray], poses: np.ndarray) -> np.ndarray:
    """All frames' points in the world frame (float32, frame order = LabelStore order).

    Computed per axis in float32 (sub-millimetre for maps within a few km of the origin).
    """
    n = sum(len(p) for p in points)
    out = np.empty((n, 3), np.float32)
    k = 0
    for p, T in zip(points, poses, strict=True):
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        q = np.asarray(p, np.float32)
        for j in range(3):
            out[k : k + len(q), j] = (
                q[:, 0] * R[j, 0] + q[:, 1] * R[j, 1] + q[:, 2] * R[j, 2] + t[j]
            )
        k += len(q)
    return out


def voxel_representatives(xyz: np.ndarray, voxel: float, budget: int | None = None) -> np.ndarray:
    """Indices of one point per occupied voxel (the first), for the decimated display.

    ``budget`` caps the count (level of detail for large maps): a map of more than 2x
    ``budget`` points is first thinned by a regular stride, and the voxel grows (by the
    square root of the excess, maps being mostly surfaces, at least 1.3x a step) until at
    most ``budget`` remain.
    Approximate by design: the display shows the map's shape; labels stay per full-res point.
    """
    n = len(xyz)
    if n == 0:
        return np.zeros(0, np.int64)
    stride = max(1, -(-n // (2 * budget))) if budget else 1
    base = np.arange(0, n, stride)
    pts, v = xyz[base], float(voxel)
    while True:
        first = _first_per_key(encode(cell_index(pts, v)))
        if budget is None or len(first) <= budget:
            return base[first]
        v *= max(1.3, 1.05 * np.sqrt(len(first) / budget))


def _first_per_key(keys: np.ndarray) -> np.ndarray:
    """Sorted indices of one element per distinct key (an unstable sort: any one of them)."""
    order = np.argsort(keys)
    k = keys[order]
    start = np.ones(len(k), dtype=bool)
    start[1:] = k[1:] != k[:-1]
    return np.sort(order[start])
