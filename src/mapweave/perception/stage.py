"""The landmark stage of one agent's pipeline (issue 5): preprocessing, OCR and detectors on
keyframe images, boxes placed in 3D with the LiDAR scans around each image, sightings merged
per agent. :class:`mapweave.pipeline.agent.AgentPipeline` feeds it every scan and keyframe image."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from mapweave.types import CameraFrame, Landmark


@dataclass
class Reading:
    """What one keyframe image gave: text lines, detections, the neighbour crops of each text
    line (by box), and the wall seconds per stage."""

    texts: list
    detections: list
    crops: dict = field(default_factory=dict)
    wall: dict = field(default_factory=dict)
    cpu: dict = field(default_factory=dict)  # CPU seconds (worker thread's, or process in line)


class LandmarkStage:
    """Preprocessing, OCR and detectors on keyframe images; 3D landmarks merged per agent.

    Text lines cut by the image border (``landmarks.text_border_px``) or read with less than
    ``landmarks.text_min_confidence`` are dropped: a landmark needs more certainty than the
    ``ocr.min_confidence`` that ``mapweave perceive`` shows (on the simulated mission, 0.6-0.8
    held mostly misreadings of facade texture, 0.9-1.0 mostly correct reads). A keyframe's boxes
    are placed once the LiDAR scans ``landmarks.support_after`` seconds past its image have
    arrived, with the scans around it (:mod:`mapweave.perception.support`); :meth:`merged`
    places what still waits at the end. Text lines left without LiDAR support are kept as
    sightings (``unsupported``: text, descriptor, the camera ray of their keyframe) and, with
    ``landmarks.triangulation.enabled``, :meth:`merged` triangulates those seen from several
    keyframes (:mod:`mapweave.perception.text_triangulator`). Wall and process-CPU seconds are
    summed per stage (preprocess, ocr, each detector's stage name, support: buffering every
    scan, localize, merge, triangulate) in ``stage_wall`` / ``stage_cpu``; ``images`` counts
    the keyframe images.

    **Worker** (``worker=True``, the default): preprocessing, OCR, the neighbour crops and the
    detectors of a keyframe image run in one worker thread beside mapping (onnxruntime and
    OpenCV release the GIL), and their result is taken when the image's LiDAR support window
    closes, ``support_after`` seconds of scans later, so mapping waits for OCR only where OCR
    is slower than the sensor (``stage_wall["wait"]``). The result is the same as in line (the
    worker reads the same images with the same engines, one image at a time, in order). The
    stages then count their own thread's CPU seconds (``time.thread_time``): all of their CPU
    when onnxruntime runs on the calling thread (``landmarks.ocr.threads`` 1, the demo's),
    less than all with more threads; in line (``worker=False``) they count process CPU."""

    def __init__(self, cfg, *, worker: bool = True, track_radius: float = 0.3) -> None:
        from mapweave.perception.descriptor import DescriptorEncoder
        from mapweave.perception.detectors import detectors_from_config
        from mapweave.perception.landmarks import LandmarkBuilder, LandmarkMerger
        from mapweave.perception.neighbours import NeighbourViews
        from mapweave.perception.ocr import recognizer_from_config
        from mapweave.perception.preprocess import Preprocessor
        from mapweave.perception.support import SupportBuffer
        from mapweave.perception.text_tracks import TextTracks
        from mapweave.perception.text_triangulator import TextTriangulator

        self.pre = Preprocessor.from_config(cfg.preprocess)
        self.ocr = recognizer_from_config(cfg.ocr)
        self.detectors = detectors_from_config(cfg.detector)  # (stage name, detector)
        self.encoder = DescriptorEncoder.from_config(cfg)
        self.builder = LandmarkBuilder.from_config(cfg)
        self.merger = LandmarkMerger.from_config(cfg)
        self.support = SupportBuffer.from_config(cfg)
        self.triangulator = TextTriangulator.from_config(cfg) if cfg.triangulation.enabled else None
        self.unsupported: list = []  # TextSighting of every text line without LiDAR support
        self.neighbours = NeighbourViews.from_config(cfg)  # earlier frames: second views
        self._crops: dict = {}  # (keyframe, box) -> crops of the frames before the keyframe
        self._ocr_cfg = cfg.ocr
        self._crop_ocr = None  # made on first use: crops are upsampled, not the detector
        self.text_min_similarity = cfg.merge_similarity
        self.text_border = cfg.text_border_px
        self.text_min_confidence = cfg.text_min_confidence
        self.sightings = 0
        self.images = 0
        self.stage_wall: dict[str, float] = {}  # seconds summed per stage over all images
        self.stage_cpu: dict[str, float] = {}  # CPU seconds per stage (the clock: _cpu)
        #: readings per landmark track (:mod:`mapweave.perception.text_tracks`); None = off
        self.tracks = TextTracks(radius=track_radius) if track_radius > 0 else None
        self._worker = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="mapweave-ocr") if worker else None
        )

    def _cpu(self) -> float:
        """The CPU clock of the stage times: this thread's with a worker (process CPU would
        count the other thread's work), the process's in line (all onnxruntime threads)."""
        return time.process_time() if self._worker is None else time.thread_time()

    def _lap(self, stage: str, t: tuple[float, float]) -> tuple[float, float]:
        now = (time.perf_counter(), self._cpu())
        self.stage_wall[stage] = self.stage_wall.get(stage, 0.0) + now[0] - t[0]
        self.stage_cpu[stage] = self.stage_cpu.get(stage, 0.0) + now[1] - t[1]
        return now

    def add_scan(self, stamp: float, points, T_world_lidar: np.ndarray) -> None:
        """Buffer a scan; place the keyframe images whose support window it completes."""
        t = (time.perf_counter(), self._cpu())
        self.support.add_scan(stamp, points, T_world_lidar)
        self._lap("support", t)
        for item in self.support.ready(stamp):
            self._place(item)

    def add_image(self, frame: CameraFrame, camera, T_world_lidarcam: np.ndarray) -> None:
        """Keep a camera frame (any, keyframe or not) for the second views of later keyframes'
        text lines (:mod:`mapweave.perception.neighbours`)."""
        if self.neighbours is not None:
            self.neighbours.add_image(frame.stamp, frame.image, camera, T_world_lidarcam)

    def detect(
        self, frame: CameraFrame, camera, keyframe: int, T_world_lidarcam: np.ndarray, sink: list
    ) -> None:
        """Read one keyframe image (in the worker, or in line); its landmarks go to ``sink``
        (the keyframe's list) when placed. ``T_world_lidarcam``: the LiDAR frame at the image
        time in the map."""
        from mapweave.perception.support import PendingImage

        self.images += 1
        frames = self.neighbours.snapshot() if self.neighbours is not None else ()
        scans = tuple(self.support.scans) if self.tracks is not None else ()
        item = PendingImage(frame.stamp, T_world_lidarcam, camera, [], [], keyframe, sink)
        if self._worker is not None:
            item.job = self._worker.submit(
                self._read, frame, camera, keyframe, T_world_lidarcam, frames, scans
            )
        else:
            reading = self._read(frame, camera, keyframe, T_world_lidarcam, frames, scans)
            self._take(item, reading)
        self.support.defer(item)

    def _read(self, frame, camera, keyframe: int, T_world_lidarcam, frames, scans) -> Reading:
        """Preprocessing, OCR (text lines filtered; a line of a known track takes its
        reading), neighbour crops and detectors of one image; touches nothing the main thread
        uses (``frames`` and ``scans`` are snapshots; the tracks are the worker's alone)."""
        from mapweave.perception.landmarks import complete_texts, meaningful_texts

        out = Reading([], [])

        def lap(stage: str, t0: tuple[float, float]) -> tuple[float, float]:
            now = (time.perf_counter(), self._cpu())
            out.wall[stage] = out.wall.get(stage, 0.0) + now[0] - t0[0]
            out.cpu[stage] = out.cpu.get(stage, 0.0) + now[1] - t0[1]
            return now

        t = (time.perf_counter(), self._cpu())
        img = self.pre(frame.image)
        t = lap("preprocess", t)
        where = self._track_positions(frame.stamp, camera, T_world_lidarcam, scans)
        texts = self.ocr.read(img, stamp=frame.stamp, known=where and where.known)
        texts = complete_texts(texts, img.shape[1], img.shape[0], self.text_border)
        texts = [r for r in meaningful_texts(texts) if r.confidence >= self.text_min_confidence]
        if where:
            where.remember(texts)
        t = lap("ocr", t)
        out.texts = texts
        if self.neighbours is not None:
            for r in texts:
                out.crops[_box_key(r.box)] = self.neighbours.crops_for(
                    r.box, frame.stamp, camera, T_world_lidarcam, frames
                )
            t = lap("neighbours", t)
        for stage, det in self.detectors:
            out.detections += det.detect(img)
            t = lap(stage, t)
        return out

    def _track_positions(self, stamp, camera, T_world_lidarcam, scans) -> _TrackLookup | None:
        """The track lookup of one image on the points of the scans before it (None when
        tracks are off or no scan is buffered)."""
        if self.tracks is None or not scans:
            return None
        from mapweave.geometry import inv, transform_points
        from mapweave.perception.projection import project_to_image

        lo = stamp - self.support.before
        pts = [p for ts, p in scans if lo <= ts <= stamp + 1e-6]
        if not pts:
            return None
        local = transform_points(inv(T_world_lidarcam), np.concatenate(pts)).astype(np.float32)
        uv, _, ok = project_to_image(local, camera)
        return _TrackLookup(self.tracks, self.builder, local, uv, ok, T_world_lidarcam)

    def _take(self, item, reading: Reading) -> None:
        """Fill ``item`` from its reading; its crops and stage times are kept."""
        item.texts, item.detections, item.job = reading.texts, reading.detections, None
        for key, crops in reading.crops.items():
            self._crops[(item.keyframe, key)] = crops
        for stage, w in reading.wall.items():
            self.stage_wall[stage] = self.stage_wall.get(stage, 0.0) + w
            self.stage_cpu[stage] = self.stage_cpu.get(stage, 0.0) + reading.cpu[stage]

    def _place(self, item) -> None:
        from mapweave.perception.triangulation import sighting_from_box

        if item.job is not None:  # waits only if the worker is behind (wall time only)
            t0 = time.perf_counter()
            self._take(item, item.job.result())
            self.stage_wall["wait"] = self.stage_wall.get("wait", 0.0) + time.perf_counter() - t0
        if not item.texts and not item.detections:
            return
        t = (time.perf_counter(), self._cpu())
        unplaced: list = []
        found = self.support.place(item, self.builder, unplaced)
        t = self._lap("localize", t)
        self.sightings += len(found)
        self.merger.add_all(found)
        item.sink.extend(found)
        t = self._lap("merge", t)
        for r in unplaced:
            desc = self.encoder.encode("text", r.text)
            s = sighting_from_box(
                r, desc, item.keyframe, item.stamp, item.camera, item.T_world_lidarcam, item.sink
            )
            crops = self._crops.pop((item.keyframe, _box_key(r.box)), [])
            if crops and self._known(s):
                crops = []  # its ray meets a LiDAR landmark of its text: no second view needed
            if not crops:
                self.unsupported.append(s)
            else:
                self.unsupported += self.neighbours.read(
                    crops, s, self._crop_reader(), self.pre, self.encoder,
                    min_similarity=self.text_min_similarity,
                    min_confidence=self.text_min_confidence,
                )  # fmt: skip
        for key in [k for k in self._crops if k[0] == item.keyframe]:
            del self._crops[key]
        self._lap("neighbours", t)

    def _known(self, sighting) -> bool:
        """True when the sighting's ray passes a placed landmark of its text (it will only add
        an observation there: :meth:`TextTriangulator.attach_target`)."""
        if self.triangulator is None:
            return False
        return self.triangulator.attach_target([sighting], self.merger.landmarks) is not None

    def _crop_reader(self):
        """The OCR engine for upsampled crops (its detector does not upsample them again)."""
        if self._crop_ocr is None:
            from mapweave.perception.ocr import recognizer_from_config

            self._crop_ocr = recognizer_from_config(
                self._ocr_cfg.model_copy(update={"det_min_side": 32})
            )
        return self._crop_ocr

    def merged(self) -> list[Landmark]:
        """The agent's landmarks (what still waited is placed first, then the unsupported text
        sightings are triangulated; short words seen once are left out:
        :func:`mapweave.perception.landmarks.confirmed`)."""
        from mapweave.perception.landmarks import confirmed

        for item in self.support.flush():
            self._place(item)
        self.close()
        if self.triangulator is not None and self.unsupported:
            self._triangulate()
        return confirmed(self.merger.landmarks)

    def close(self) -> None:
        """Stop the worker (images not yet read are dropped); the stage reads no more."""
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None

    def _triangulate(self) -> None:
        """Unsupported sightings: extra observations of LiDAR landmarks, or new landmarks."""
        t = (time.perf_counter(), self._cpu())
        attach, new = self.triangulator.resolve(self.unsupported, self.merger.landmarks)
        for j, n in attach.items():
            self.merger.landmarks[j].observations += n
        for lm, views in new:
            self.merger.add(lm)
            if views[0].sink is not None:
                views[0].sink.append(lm)
        self.unsupported = []
        self._lap("triangulate", t)


def _box_key(box) -> tuple[float, ...]:
    return tuple(float(v) for v in box)


class _TrackLookup:
    """One image's link to the text tracks: the 3-D position of a proposal box (LiDAR points
    before the image) and its track's reading (:mod:`mapweave.perception.text_tracks`)."""

    def __init__(self, tracks, builder, points, uv, ok, T_world_lidarcam) -> None:
        self.tracks, self.builder = tracks, builder
        self.points, self.uv, self.ok, self.T = points, uv, ok, T_world_lidarcam
        self._where: dict = {}  # box -> map-frame position (or None)
        self._reused: set = set()  # boxes that took their track's reading

    def position(self, box) -> np.ndarray | None:
        key = _box_key(box)
        if key not in self._where:
            from mapweave.perception.landmarks import locate_box

            b = self.builder
            found = locate_box(
                self.points, self.uv, self.ok, box, depth_gap=b.depth_gap,
                min_points=b.min_points, box_shrink=b.box_shrink, voxel=b.voxel,
            )  # fmt: skip
            self._where[key] = None if found is None else self.T[:3, :3] @ found[0] + self.T[:3, 3]
        return self._where[key]

    def known(self, polygon: np.ndarray) -> tuple[str, float] | None:
        from mapweave.perception.ocr import polygon_box

        box = polygon_box(polygon)
        p = self.position(box)
        reading = None if p is None else self.tracks.reading(p, box[3] - box[1])
        if reading is not None:
            self._reused.add(_box_key(box))
        return reading

    def remember(self, texts) -> None:
        """The kept lines recognised here start or renew their tracks."""
        for r in texts:
            if _box_key(r.box) in self._reused:
                continue
            p = self.position(r.box)
            if p is not None:
                self.tracks.add(p, r.text, r.confidence, r.box[3] - r.box[1])
