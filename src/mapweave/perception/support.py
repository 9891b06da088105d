"""LiDAR support for image boxes from the scans around a keyframe, not only its own scan.

One LiDAR sweep is sparse where signs are: a 0.4 m plate at 14 m gets no Mid-360 return when it
lies below the sensor's field of view (-7 deg) and one VLP-16 ring at best, yet the camera reads
it there. :class:`SupportBuffer` keeps the points of every scan of the last
``before + after`` seconds in the map frame (each scan moved with its odometry pose). A
keyframe's boxes (text lines, detections) wait in :meth:`defer` until scans up to ``after``
seconds past the image have arrived (or :meth:`flush` at the end of the input), and are then
placed with all buffered points from ``[stamp - before, stamp + after]`` projected into that
image (the camera pose at the image time). Points from one ``voxel`` (m) cell count once, so a
sign seen by many sweeps does not outweigh nor is outweighed by the wall behind it merely
through the number of returns.

Approximate: the buffered points carry the odometry's drift over the window (centimetres on the
simulated missions) and moving objects leave trails; a surface seen only from other viewpoints
(hidden from the camera) can project into a box, which the nearest-cluster rule of
:func:`mapweave.perception.landmarks.locate_box` resolves only when that surface is farther than
the object.

**Occluded text** (``occluder_margin``): OCR reads a sign partly hidden by a pole or a tree as a
fragment ('CE' + 'RALHALL' of 'CENTRAL HALL' split by a pole, 'EE' of 'COFFEE' beside a tree)
with full confidence. A text line is dropped when at least ``min_points`` distinct-voxel points
in its box, widened by ``occluder_margin`` box heights on each side, are nearer than the sign's
cluster by more than the depth gap (something in front of the line or just beside it).
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mapweave.geometry import inv, transform_points
from mapweave.perception.landmarks import nearest_depth_cluster, points_in_box
from mapweave.perception.projection import project_to_image

log = logging.getLogger(__name__)


def unique_voxels(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per ``voxel`` cell (the first in order); all points if voxel <= 0."""
    if voxel <= 0 or len(points) == 0:
        return np.arange(len(points))
    keys = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


@dataclass
class PendingImage:
    """A keyframe image's boxes waiting for the scans after it."""

    stamp: float
    T_world_lidarcam: np.ndarray  # LiDAR frame at the image time -> map
    camera: object
    texts: list
    detections: list
    keyframe: int
    sink: list  # the keyframe's landmark list, extended when placed


@dataclass
class SupportBuffer:
    """Rolling map-frame point buffer and the keyframe images waiting for it (module doc)."""

    before: float = 2.0
    after: float = 6.0
    voxel: float = 0.1
    occluder_margin: float = 1.0
    scans: deque = field(default_factory=deque)  # (stamp, (N, 3) float32 map-frame points)
    pending: deque = field(default_factory=deque)

    @classmethod
    def from_config(cls, cfg) -> SupportBuffer:
        """From a :class:`mapweave.config.LandmarksConfig`."""
        return cls(
            before=cfg.support_before,
            after=cfg.support_after,
            voxel=cfg.support_voxel,
            occluder_margin=cfg.occluder_margin,
        )

    def add_scan(self, stamp: float, points_lidar: np.ndarray, T_world_lidar: np.ndarray) -> None:
        """Buffer one scan (LiDAR frame, deskewed to ``stamp``) at its odometry pose."""
        pts = transform_points(np.asarray(T_world_lidar, np.float64), points_lidar)
        self.scans.append((float(stamp), pts.astype(np.float32)))
        horizon = float(stamp) - self.before  # what an image at or after now still needs
        oldest = self.pending[0].stamp - self.before if self.pending else float(stamp)
        while self.scans and self.scans[0][0] < min(horizon, oldest):
            self.scans.popleft()

    def defer(self, item: PendingImage) -> None:
        self.pending.append(item)

    def ready(self, now: float) -> list[PendingImage]:
        """Pending images whose ``after`` window has passed at scan time ``now``."""
        out = []
        while self.pending and self.pending[0].stamp + self.after <= now:
            out.append(self.pending.popleft())
        return out

    def flush(self) -> list[PendingImage]:
        out = list(self.pending)
        self.pending.clear()
        return out

    def points_for(self, item: PendingImage) -> np.ndarray:
        """(N, 3) buffered points of the item's window in its LiDAR-at-image-time frame."""
        lo, hi = item.stamp - self.before, item.stamp + self.after
        chunks = [p for t, p in self.scans if lo <= t <= hi]
        if not chunks:
            return np.zeros((0, 3), np.float32)
        pts = np.concatenate(chunks)
        return transform_points(inv(item.T_world_lidarcam), pts).astype(np.float32)

    def place(self, item: PendingImage, builder) -> list:
        """Landmarks (map frame) of ``item``'s boxes placed by ``builder`` (a
        :class:`~mapweave.perception.landmarks.LandmarkBuilder`) on the buffered points."""
        pts = self.points_for(item)
        uv, ok, texts = self.supported(item, pts)
        return builder.build(
            pts,
            uv,
            ok,
            texts=texts,
            detections=item.detections,
            stamp=item.stamp,
            keyframe=item.keyframe,
            T_world_lidar=item.T_world_lidarcam,
            frame_id="map",
        )

    def supported(self, item: PendingImage, points: np.ndarray):
        """(points, uv, in-view mask) for the builder, and the texts not occluded."""
        uv, _, ok = project_to_image(points, item.camera)
        texts = [t for t in item.texts if not self.occluded(points, uv, ok, t.box)]
        if len(texts) < len(item.texts):
            dropped = [t.text for t in item.texts if t not in texts]
            log.debug("keyframe %d: occluded text lines dropped: %s", item.keyframe, dropped)
        return uv, ok, texts

    def occluded(self, points, uv, ok, box, *, gap: float = 0.6, min_points: int = 3) -> bool:
        """True when something stands in front of the text line in ``box`` or just beside it."""
        if self.occluder_margin < 0:
            return False
        x0, y0, x1, y1 = (float(v) for v in box)
        idx = points_in_box(uv, ok, (x0, y0, x1, y1), 0.1)
        if len(idx) == 0:
            return False
        idx = idx[unique_voxels(points[idx], self.voxel)]
        rng = np.linalg.norm(points[idx], axis=1)
        members = nearest_depth_cluster(rng, gap=gap, min_points=max(min_points, len(idx) // 4))
        if members is None:
            return False
        d_sign = float(rng[members].min())
        m = self.occluder_margin * (y1 - y0)
        wide = points_in_box(uv, ok, (x0 - m, y0, x1 + m, y1), 0.0)
        wide = wide[unique_voxels(points[wide], self.voxel)]
        nearer = np.linalg.norm(points[wide], axis=1) < d_sign - gap
        return int(nearer.sum()) >= min_points
