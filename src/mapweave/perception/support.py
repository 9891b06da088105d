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
in its box, widened by ``occluder_margin`` (0.5) box heights on each side, are nearer than the
sign's cluster by more than the depth gap (something in front of the line or just beside it).

**Facade fallback** (``facade``): a sensor that looks up (the Mid-360's field of view starts at
-7 deg) never returns from a house number 3-4 m below it on a facade, though it sees the wall
above. A house number (a line of digits only) whose box has no point cluster is then placed
where the camera ray through the box centre meets the wall: the largest depth cluster of the
points in the column above and beside the box (one box width to each side, down to two box
heights below), if a plane fits it
(vertical within ~17 deg, RMS residual under 0.1 m) and the meeting point lies within 1 m of the
cluster's horizontal extent. Right for plates mounted on a wall (a few cm off it); wrong -- by
the distance to the wall behind -- for a plate on a pole that no LiDAR return hit, which is why
it is kept to digits: on the simulated mission a STOP sign on a pole went 7 m onto the facade
behind it when letters were allowed (a speed-limit '30' on a pole still can). Off by default:
on the 1 MP mission it placed 5 house numbers right but a '16' 8 m off and two '30's 9-11 m off
and found no passed sign that the LiDAR window had not already found. Text lines left without
a position are handed back (:meth:`SupportBuffer.place`'s ``unplaced``) to the camera-ray
triangulation of :mod:`mapweave.perception.triangulation`, which is on by default.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mapweave.geometry import inv, transform_points
from mapweave.perception.landmarks import nearest_depth_cluster, points_in_box, unique_voxels
from mapweave.perception.projection import project_to_image

log = logging.getLogger(__name__)


def _house_number(text: str) -> bool:
    """Digits (and spaces/dashes) only: the wall-mounted plates the facade fallback is for."""
    chars = [c for c in text if not c.isspace() and c not in "-/"]
    return bool(chars) and all(c.isdigit() for c in chars)


def facade_point(points, uv, ok, box, camera, *, voxel=0.1, gap=0.6, min_points=12):
    """Where the camera ray through ``box``'s centre meets the wall plane around the box, in
    the points' (LiDAR) frame, or None (see the module doc: *Facade fallback*)."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = x1 - x0, y1 - y0
    idx = points_in_box(uv, ok, (x0 - w, -1e9, x1 + w, y1 + 2 * h), 0.0)
    idx = idx[unique_voxels(points[idx], voxel)]
    if len(idx) < min_points:
        return None
    rng = np.linalg.norm(points[idx], axis=1)
    order = np.argsort(rng)
    groups = np.split(order, np.flatnonzero(np.diff(rng[order]) > gap) + 1)
    wall = points[idx[max(groups, key=len)]]
    if len(wall) < min_points:
        return None
    centre = wall.mean(axis=0)
    _, sv, vt = np.linalg.svd(wall - centre, full_matrices=False)
    normal = vt[2]
    if abs(normal[2]) > 0.3 or sv[2] / np.sqrt(len(wall)) > 0.1:  # not a vertical plane
        return None
    T_lc = inv(camera.T_cam_lidar)
    ray = T_lc[:3, :3] @ np.linalg.solve(camera.K, [(x0 + x1) / 2, (y0 + y1) / 2, 1.0])
    o = T_lc[:3, 3]
    denom = float(normal @ ray)
    if abs(denom) < 1e-6 * np.linalg.norm(ray):
        return None
    t = float(normal @ (centre - o)) / denom
    p = o + ray * t
    lo, hi = wall.min(axis=0), wall.max(axis=0)
    if t <= 0 or not np.all((p[:2] >= lo[:2] - 1.0) & (p[:2] <= hi[:2] + 1.0)):
        return None
    return p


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
    #: while the image is still being read in the landmark stage's worker: the future that
    #: gives its reading (texts and detections are filled in from it before placing)
    job: object = None


@dataclass
class SupportBuffer:
    """Rolling map-frame point buffer and the keyframe images waiting for it (module doc)."""

    before: float = 2.0
    after: float = 6.0
    voxel: float = 0.1
    occluder_margin: float = 0.5
    facade: bool = False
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
            facade=cfg.facade_fallback,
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

    def place(self, item: PendingImage, builder, unplaced: list | None = None) -> list:
        """Landmarks (map frame) of ``item``'s boxes placed by ``builder`` (a
        :class:`~mapweave.perception.landmarks.LandmarkBuilder`) on the buffered points; with
        ``facade`` on, text lines without returns of their own are put on the wall around them.
        The text records left without a position (not occluded, no LiDAR support) are appended
        to ``unplaced`` when given (the triangulation fallback's sightings)."""
        pts = self.points_for(item)
        uv, ok, texts = self.supported(item, pts)
        out = builder.build(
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
        placed = {lm.box for lm in out if lm.kind == "text"}
        for t in texts:
            if tuple(float(v) for v in t.box) in placed:
                continue
            p = None
            if self.facade and _house_number(t.text):
                p = facade_point(pts, uv, ok, t.box, item.camera, voxel=self.voxel)
            if p is not None:
                lm = builder.landmark(
                    "text", "text", t.text, t.confidence, t.box, p, item.stamp, item.keyframe,
                    item.T_world_lidarcam, "map",
                )  # fmt: skip
                lm.source = "facade"
                out.append(lm)
            elif unplaced is not None:
                unplaced.append(t)
        return out

    def supported(self, item: PendingImage, points: np.ndarray):
        """(uv, in-view mask) of ``points`` for the builder, and the texts not occluded."""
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
