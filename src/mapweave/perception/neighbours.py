"""Second views of a keyframe's text lines from the camera frames just before it (issue 5).

Perception reads only keyframe images (one every ~5 m), so a small sign passed at the edge of
the view is often read at one keyframe only: the keyframe before saw it too small, the one after
no longer sees it. Triangulation (:mod:`mapweave.perception.triangulation`) needs two views.
:class:`NeighbourViews` keeps the camera frames of the last ``horizon`` seconds (every synced
image, with its odometry pose); when a keyframe's text line is read, the frames about
``offsets`` seconds before the keyframe image give one *crop* each: the bounding box of the
line's epipolar segment (the keyframe ray through the box centre between ``min_depth`` and
``max_depth``, projected into the earlier camera), widened by ``margin`` box sizes. Crops are
cut at once (the frames are not kept) and read only if the line ends up without LiDAR support,
upsampled by ``scale`` (2) before OCR: rapidocr's detector otherwise reads small text at the
image's own scale, and an earlier frame sees the sign smaller (on the simulated mission a 0.4 m
house number 14-15 m away, 16 px tall, is read in a 2x crop but not in the full frame).

A read in a crop is a second sighting when its descriptor matches the keyframe line's (cosine
>= ``min_similarity``), its confidence reaches ``min_confidence`` and it is not cut by the crop
border; of several, the most confident. Cost: one OCR of a crop (~0.3 CPU-s for 600 x 240 px
after upsampling, against ~1.1 s for a full 1024 x 768 frame) per offset per unsupported line.

Approximate: the earlier frame's pose is the odometry's (plus its constant-velocity
extrapolation to the image time, as for keyframes), so drift between the two frames enters the
triangulation; a crop clipped at ``max_crop`` pixels may miss a sign at an unusual depth.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from mapweave.geometry import project_points
from mapweave.perception.descriptor import cosine_similarity
from mapweave.perception.triangulation import TextSighting, camera_pose, pixel_ray

log = logging.getLogger(__name__)


@dataclass
class Crop:
    """A piece of an earlier camera frame around a keyframe text line's epipolar segment."""

    stamp: float
    T_world_cam: np.ndarray
    camera: object
    image: np.ndarray
    x0: int
    y0: int


@dataclass
class NeighbourViews:
    """Ring buffer of recent frames and the crops they give (see the module doc)."""

    offsets: tuple[float, ...] = (0.5, 1.0)
    horizon: float = 1.5
    scale: float = 2.0
    margin: float = 1.5
    max_crop: int = 640
    min_depth: float = 3.0
    max_depth: float = 30.0
    frames: deque = field(default_factory=deque)  # (stamp, image, camera, T_world_cam)

    @classmethod
    def from_config(cls, cfg) -> NeighbourViews | None:
        """From a :class:`mapweave.config.LandmarksConfig`; None when no offsets are set."""
        t = cfg.triangulation
        if not t.enabled or not t.neighbour_offsets:
            return None
        offsets = tuple(float(v) for v in t.neighbour_offsets)
        return cls(
            offsets=offsets,
            horizon=max(offsets) + 0.5,
            scale=t.crop_scale,
            min_depth=max(t.min_depth, 3.0),
            max_depth=t.max_depth,
        )

    def add_image(self, stamp: float, image: np.ndarray, camera, T_world_lidarcam) -> None:
        """Keep one frame (camera with ``T_cam_lidar``; LiDAR frame at the image time)."""
        if camera is None or camera.T_cam_lidar is None or image is None:
            return
        T_wc = camera_pose(camera, T_world_lidarcam)
        self.frames.append((float(stamp), image, camera, T_wc))
        while self.frames and self.frames[0][0] < float(stamp) - self.horizon:
            self.frames.popleft()

    def snapshot(self) -> tuple:
        """The buffered frames as they are now (for :meth:`crops_for` in another thread)."""
        return tuple(self.frames)

    def _frame_near(self, t: float, stamp: float, frames):
        cands = [f for f in frames if f[0] < stamp - 1e-6]
        if not cands:
            return None
        best = min(cands, key=lambda f: abs(f[0] - t))
        return best if abs(best[0] - t) <= 0.5 * min(self.offsets) else None

    def crops_for(
        self, box, stamp: float, camera, T_world_lidarcam, frames: tuple | None = None
    ) -> list[Crop]:
        """Crops of the frames ``offsets`` seconds before ``stamp`` around the epipolar segment
        of the keyframe line in ``box`` (none where the segment leaves the frame); first, when
        the keyframe image itself is buffered, its own crop around the box (see :meth:`read`).
        ``frames``: a :meth:`snapshot` to cut from (default: the buffer now)."""
        if camera is None or camera.T_cam_lidar is None:
            return []
        frames = self.snapshot() if frames is None else frames
        own = [f for f in frames if abs(f[0] - stamp) <= 1e-6]
        T_wc = camera_pose(camera, T_world_lidarcam)
        x0, y0, x1, y1 = (float(v) for v in box)
        if not np.all(np.isfinite([x0, y0, x1, y1])) or not np.all(np.isfinite(T_wc)):
            return []
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        ray = T_wc[:3, :3] @ pixel_ray(centre, camera.K, camera.dist)
        depths = np.geomspace(self.min_depth, self.max_depth, 24)
        pts = T_wc[:3, 3] + depths[:, None] * ray
        out, seen = [], set()
        if own:
            c = self._crop_px(own[0], centre[None], (x1 - x0, y1 - y0))
            out += [c] if c is not None else []
        for off in self.offsets:
            f = self._frame_near(stamp - off, stamp, frames)
            if f is None or f[0] in seen:
                continue
            seen.add(f[0])
            crop = self._crop(f, pts, (x1 - x0, y1 - y0))
            if crop is not None:
                out.append(crop)
        return out

    def _crop(self, frame, pts, size) -> Crop | None:
        t, image, cam, T_wc = frame
        pc = (pts - T_wc[:3, 3]) @ T_wc[:3, :3]
        uv, z = project_points(cam.K, pc, cam.dist)
        h, w = image.shape[:2]
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        if not inside.any():
            return None
        return self._crop_px(frame, uv[inside], size)

    def _crop_px(self, frame, uv, size) -> Crop | None:
        t, image, cam, T_wc = frame
        h, w = image.shape[:2]
        mx, my = self.margin * size[0] + 8, self.margin * size[1] + 8
        cx0, cx1 = uv[:, 0].min() - mx, uv[:, 0].max() + mx
        cy0, cy1 = uv[:, 1].min() - my, uv[:, 1].max() + my
        if cx1 - cx0 > self.max_crop:  # keep the part nearest the keyframe's depth range middle
            mid = float(np.median(uv[:, 0]))
            cx0, cx1 = mid - self.max_crop / 2, mid + self.max_crop / 2
        if cy1 - cy0 > self.max_crop:
            mid = float(np.median(uv[:, 1]))
            cy0, cy1 = mid - self.max_crop / 2, mid + self.max_crop / 2
        ix0, iy0 = max(0, int(cx0)), max(0, int(cy0))
        ix1, iy1 = min(w, int(np.ceil(cx1))), min(h, int(np.ceil(cy1)))
        if ix1 - ix0 < 8 or iy1 - iy0 < 8:
            return None
        return Crop(t, T_wc, cam, np.array(image[iy0:iy1, ix0:ix1]), ix0, iy0)

    def read(
        self,
        crops,
        sighting: TextSighting,
        ocr,
        pre,
        encoder,
        *,
        min_similarity: float = 0.8,
        min_confidence: float = 0.8,
    ) -> list[TextSighting]:
        """Sightings of ``sighting``'s text in ``crops`` (module doc), read by ``ocr`` (a
        :class:`~mapweave.perception.ocr.TextRecognizer`) after ``pre`` (preprocessing). The
        keyframe's own crop (same stamp), when read, gives the keyframe sighting again with the
        upsampled read's box, which is the tighter one (at the frame's scale a 20 px line's box
        is a few pixels off); the keyframe sighting itself is returned otherwise."""
        import cv2

        from mapweave.perception.landmarks import complete_texts, meaningful_texts

        out, own = [], sighting
        for c in crops:
            img = cv2.resize(pre(c.image), None, fx=self.scale, fy=self.scale,
                             interpolation=cv2.INTER_CUBIC)  # fmt: skip
            h, w = img.shape[:2]
            texts = meaningful_texts(complete_texts(ocr.read(img, stamp=c.stamp), w, h, 2.0))
            best = None
            for r in texts:
                desc = encoder.encode("text", r.text)
                cos = cosine_similarity(desc, sighting.descriptor)
                if cos >= min_similarity and r.confidence >= min_confidence:
                    if best is None or r.confidence > best[0].confidence:
                        best = (r, desc)
            if best is None:
                continue
            r, desc = best
            b = np.asarray(r.box, np.float64) / self.scale + [c.x0, c.y0, c.x0, c.y0]
            if c.stamp == sighting.stamp:
                own = replace(sighting, box=tuple(float(v) for v in b))
                continue
            out.append(
                TextSighting(
                    r.text, desc, float(r.confidence), sighting.keyframe, c.stamp,
                    tuple(float(v) for v in b), c.T_world_cam, c.camera.K, c.camera.dist,
                    sighting.sink,
                )
            )  # fmt: skip
        return [own, *out]
