"""One agent end to end: reader, sync, odometry, keyframes, semantics, submaps, landmarks.

:class:`AgentPipeline` reads as its steps (``run``): open the input, build the stages, then per
synchronised scan: odometry, keyframe decision, semantic point cloud (scan projected into the
synced camera frame, classes from the segmentation source), integration into the current
keyframe's submap, and landmarks (OCR / detections) on keyframe images. The run's product is
a :class:`~mapweave.pipeline.local_map.LocalMap`; the mission
(:class:`~mapweave.pipeline.mission.MissionPipeline`) runs one pipeline per agent. The reader
is used only through the interface :class:`mapweave.io.base.Reader` declares.

Figures against ground truth are not computed here (evaluation sits above the pipeline):
``evaluate``, when given (``mapweave map`` and ``odometry`` pass
:func:`mapweave.eval.local_map.add_ate`), is called on the finished map before it is written.

By default the classes come from models only (issue 16): the camera images through the
shipped image segmenter of the scene's label set (``mapping.segmentation``, ``model: auto``;
:mod:`mapweave.perception.image_segmenter`), and every integrated scan through the shipped
LiDAR segmenter that fits its sensor (``point_segmentation``, ``model: auto``;
:mod:`mapweave.perception.point_segmenter`), so points outside the camera's view are labelled
too. ``Scan.labels`` (ground truth) is dropped at the input. Without a camera or calibration
the camera adds no classes; without a LiDAR model that fits, the LiDAR adds none (noted).
Where the camera labels a point as well, the two distributions are multiplied and
renormalised (:func:`combine_point_evidence`; naive Bayes: the two sensors' errors treated as
independent given the class, an approximation); the other points keep the LiDAR distribution.
The only exceptions to "no ground truth" are the sources ``labels`` (``--image-seg labels``:
the simulator's label images; ``--point-seg labels``: the scans' label field, or the
simulator's ``labels.npz`` beside the input, which then ride on the scans through odometry),
asked for explicitly and recorded as an oracle in ``metrics.semantics``.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from mapweave.config import MapweaveConfig
from mapweave.errors import InputError
from mapweave.io.base import Reader
from mapweave.io.calibration_file import Calibration
from mapweave.io.sidecar import find_origin_ground_truth
from mapweave.perception.stage import LandmarkStage
from mapweave.pipeline.local_map import LocalMap
from mapweave.pipeline.session import semantics_entry
from mapweave.types import CameraFrame, Keyframe, Scan

log = logging.getLogger(__name__)

Progress = Callable[[int, int | None], None]  # (frames done, total frames or None)
#: Called on a finished local map before it is written: figures against the input's ground
#: truth (``ate``), or notes saying why there are none.
Evaluate = Callable[[LocalMap], None]


class _Timer(dict):
    """Seconds summed per stage name."""

    def add(self, name: str, t0: float) -> None:
        self[name] = self.get(name, 0.0) + time.perf_counter() - t0


class AgentPipeline:
    """Single-agent mapping. ``mapping=False`` runs odometry (+ keyframes) only;
    ``perception`` None = on when the input has a calibrated camera; ``every_frame`` integrates
    every scan into the submaps (default: keyframe scans only); ``label_every`` N > 0 adds the
    class evidence of every N-th other scan to the voxels its keyframe's submap already holds
    (no free-space rays, no occupancy update: :meth:`SubmapCollection.label`)."""

    def __init__(
        self,
        cfg: MapweaveConfig | None = None,
        *,
        agent: str | None = None,
        mapping: bool = True,
        perception: bool | None = None,
        every_frame: bool = False,
        label_every: int = 0,
        max_frames: int | None = None,
        reader_options: dict | None = None,
        evaluate: Evaluate | None = None,
        calibration: Calibration | None = None,
    ) -> None:
        from mapweave.fusion.messages import check_agent_name

        self.cfg = cfg or MapweaveConfig()
        self.agent = None if agent is None else check_agent_name(agent)
        self.mapping = mapping
        self.perception = perception
        self.every_frame = every_frame
        if int(label_every) < 0:
            raise InputError(f"label_every must be >= 0, got {label_every}", field="label_every")
        self.label_every = int(label_every)
        self.max_frames = max_frames
        self.reader_options = dict(reader_options or {})
        self.evaluate = evaluate
        self.calibration = calibration  # replaces the input's T_cam_lidar (mapweave calibrate)

    @classmethod
    def from_config(cls, cfg: MapweaveConfig, **kwargs) -> AgentPipeline:
        """``cfg.pipeline`` gives the options it holds unless passed here."""
        return cls(cfg, **pipeline_options(cfg, kwargs))

    # ----------------------------------------------------------------- the steps
    def run(
        self,
        input_path: str | Path,
        out: str | Path | None = None,
        *,
        progress: Progress | None = None,
        overwrite: bool = False,
    ) -> LocalMap:
        """Process ``input_path`` into a local map; write it as a session folder to ``out``
        when given."""
        t_start = time.perf_counter()
        if out is not None:  # fail before any work; never write into or over the input
            from mapweave.io.outputs import SESSION, check_output

            check_output(out, SESSION, inputs=[input_path], overwrite=overwrite)
        self._open(input_path)
        try:
            self._build_stages()
            for i, synced in enumerate(self._synced_scans()):
                frame = self._odometry(synced)
                is_kf = self._keyframe(frame, synced)
                if self.mapping and (is_kf or self.every_frame):
                    semantics = self._point_semantics(frame, self._semantics(frame, synced))
                    self._integrate(frame, synced, semantics)
                elif self.mapping and self.label_every and i % self.label_every == 0:
                    self._label(frame, self._point_semantics(frame, self._semantics(frame, synced)))
                if self._perceive:
                    self._support(frame)
                    self._recent_image(frame, synced)
                if is_kf and self._perceive:
                    self._landmarks(frame, synced)
                if progress:
                    progress(i + 1, self._total)
        finally:
            self.reader.close()
        result = self._result(time.perf_counter() - t_start)
        if self.evaluate is not None:
            self.evaluate(result)
        if out is not None:
            self._write(result, out, overwrite)
        return result

    # ----------------------------------------------------------------- input
    def _open(self, input_path: str | Path) -> None:
        from mapweave.io import open_input

        self.input_path = Path(input_path)
        self.reader: Reader = open_input(self.input_path, **self._reader_kwargs())
        self.reader.require_lidar()
        self.kind = self.reader.kind
        n = self.reader.frame_count()
        self._total = min(n, self.max_frames) if n and self.max_frames else (n or self.max_frames)
        self.notes: list[str] = []
        self.timer = _Timer()
        self.ground_truth = self.reader.ground_truth() or find_origin_ground_truth(self.input_path)

    def _reader_kwargs(self) -> dict:
        from mapweave.io.registry import detect

        opts = dict(self.reader_options)
        entry = detect(self.input_path)
        reader = entry.load()
        stamp_opts = {k: opts.pop(k) for k in STAMP_OPTIONS if opts.get(k) is not None}
        if stamp_opts and not reader.takes_stamps:
            raise InputError(
                f"{', '.join('--' + k for k in stamp_opts)}: only for a PCD/PLY folder "
                f"(this input is {entry.kind}, which carries its own stamps)",
                path=self.input_path,
                field="--" + next(iter(stamp_opts)),
            )
        opts = {k: v for k, v in opts.items() if k not in STAMP_OPTIONS}
        if reader.takes_stamps:
            if any(v is not None for v in opts.values()):
                log.warning("pipeline: topic options ignored: %s is not a bag", self.input_path)
            return stamp_opts
        if reader.takes_topics:
            io = self.cfg.io  # the configured topics, where no option names one
            configured = {
                "lidar_topic": io.lidar_topic,
                "imu_topic": io.imu_topic,
                "camera_topic": io.camera_topic,
            }
            for key, topic in configured.items():
                if opts.get(key) is None and topic is not None:
                    opts[key] = topic
            return {k: v for k, v in opts.items() if v is not None}
        if any(v is not None for v in opts.values()):
            log.warning("pipeline: topic options ignored: %s is not a bag", self.input_path)
        return {}

    def _camera(self):
        cam = self._calibrated(self.reader.camera_model())
        return cam if cam is not None and cam.T_cam_lidar is not None else None

    def _calibrated(self, cam):
        """``cam`` with the ``calibration``'s extrinsic in place of the input's, if given."""
        if cam is None or self.calibration is None:
            return cam
        return replace(cam, T_cam_lidar=self.calibration.T_cam_lidar.copy())

    def _T_imu_lidar(self) -> np.ndarray | None:
        try:
            return self.reader.static_transform("imu", "lidar")
        except Exception:  # noqa: BLE001 - absent frames: the config's extrinsic applies
            return None

    # ----------------------------------------------------------------- stages
    def _build_stages(self) -> None:
        from mapweave.odometry import LidarInertialOdometry
        from mapweave.sync import KeyframeSelector, Synchronizer

        self.sync = Synchronizer.from_config(self.cfg)
        self.odom = LidarInertialOdometry.from_config(self.cfg, T_imu_lidar=self._T_imu_lidar())
        self.selector = KeyframeSelector.from_config(self.cfg)
        self.keyframes: list[Keyframe] = []
        self.keyframe_frames: list[int] = []
        self.camera = self._camera()
        self.integrated = self.labelled = self.label_only = 0
        self.label_images = None
        self.labelset: str | None = None
        self.point_source = None
        self.semantics = {"image": "none", "lidar": "none"}  # what gave the classes
        if self.mapping:
            self._adopt_input_labelset()
            self._scene_labelset = self._find_scene_labelset()
        self.submaps = self._build_mapping() if self.mapping else None
        self.segmentation = self._build_segmentation() if self.mapping else None
        self.point_source = self._build_point_source() if self.mapping else None
        self._point_truth = False  # its labels.npz (False: not looked up yet)
        self._perceive = self._build_perception()

    def _adopt_input_labelset(self) -> None:
        """The ``labels`` point source with no configured label set takes the input's (a
        SemanticKITTI sequence: raw ids -> ``semantickitti`` through its learning_map), and
        ``mapping.num_classes`` grows to hold that set's class ids; both are noted and land in
        the session's config.yaml."""
        from mapweave.labels import load_labelset

        section = self.cfg.point_segmentation
        name = self.reader.point_labelset
        if section.source != "labels" or section.label_map is not None or name is None:
            return
        self.cfg = self.cfg.model_copy(deep=True)
        self.cfg.point_segmentation.label_map = name
        need = max(load_labelset(name).valid_ids) + 1
        grown = ""
        if self.cfg.mapping.num_classes < need:
            self.cfg.mapping.num_classes = need
            grown = f"; mapping.num_classes {need}"
        raw = " (raw ids through its learning_map)" if load_labelset(name).learning_map else ""
        self._note(f"point labels read with the input's label set {name!r}{raw}{grown}")

    def _find_scene_labelset(self) -> str:
        """The label set the shipped models are chosen for: ``point_segmentation.label_map``
        when set, else the one the simulator's files beside the input name (their label set's
        name only, never their labels), else cityscapes19 (noted)."""
        from mapweave.io.sidecar import find_labelset
        from mapweave.labels import load_labelset

        named = self.cfg.point_segmentation.label_map
        if named:
            return load_labelset(named).name
        found = find_labelset(self.input_path)
        if found:
            return found
        log.info("pipeline: the input names no label set: models for %s", DEFAULT_LABELSET)
        return DEFAULT_LABELSET

    def _build_mapping(self):
        from mapweave.mapping.submaps import SubmapCollection

        return SubmapCollection.from_config(self.cfg)

    def _build_segmentation(self):
        """Projector + source, or None (occupancy-only map) with a logged reason."""
        from mapweave.perception.projection import SemanticProjector
        from mapweave.perception.source_registry import source_from_config

        if not self._has_camera_stream():
            if self.cfg.point_segmentation.source == "none":
                self._note("no camera stream: the map gets occupancy only, no classes")
            else:
                log.info("pipeline: no camera stream: classes from the LiDAR point labels only")
            return None
        if not self._choose_image_model():
            return None
        source = source_from_config(self.cfg)
        if self.cfg.mapping.segmentation.source == "labels":
            self.label_images = self.reader.label_images()
            if self.label_images is None:
                self._note(
                    "segmentation source 'labels' needs label images (the simulator's "
                    "label_images.npz beside the bag); none found: occupancy only"
                )
                return None
            self.labelset = self.label_images.labelset
            self.semantics["image"] = "labels"
        else:
            ls = getattr(source, "labelset", None)  # an ONNX image segmenter knows its label set
            if ls is not None:
                self.labelset = getattr(ls, "name", ls)
            self.semantics["image"] = str(self.cfg.mapping.segmentation.model)
        return source, SemanticProjector.from_config(self.cfg)

    def _choose_image_model(self) -> bool:
        """The onnx source's ``auto`` model: the shipped image segmenter of the scene's label
        set (:func:`shipped_image_model_for`); False, noted, when none is shipped for it."""
        section = self.cfg.mapping.segmentation
        if section.source != "onnx" or section.model not in (None, AUTO):
            return True
        name = shipped_image_model_for(self._scene_labelset)
        if name is None:
            self._note(
                f"no shipped image segmenter for the label set {self._scene_labelset!r}: no "
                "camera classes (pass --image-seg MODEL.onnx)"
            )
            return False
        log.info("pipeline: image segmenter %r (label set %s)", name, self._scene_labelset)
        self.cfg = self.cfg.model_copy(deep=True)
        self.cfg.mapping.segmentation.model = name
        return True

    def _build_point_source(self):
        """The LiDAR segmentation source, or None; its classes checked against the map's."""
        from mapweave.perception.point_segmenter import point_source_from_config

        if not self._choose_point_model():
            return None
        section = self.cfg.point_segmentation
        if section.source == "labels" and section.label_map is None:  # the scene's classes
            self.cfg = self.cfg.model_copy(deep=True)
            self.cfg.point_segmentation.label_map = self.labelset or self._scene_labelset
        source = point_source_from_config(self.cfg)
        if source is None:
            return None
        ids, C = np.asarray(source.class_ids), self.cfg.mapping.num_classes
        name = _point_labelset(source, self.cfg.point_segmentation)
        cam = self.labelset
        if cam is not None and name is not None and cam != name:
            raise InputError(
                f"the point segmenter's label set {name!r} is not the camera labels' {cam!r} "
                "(pick a point_segmentation.model trained on the input's classes)",
                field="point_segmentation.model",
            )
        if ids.min() < 0 or ids.max() >= C:
            raise InputError(
                f"mapping.num_classes is {C}, the point segmenter's label set {name!r} has "
                f"class ids up to {int(ids.max())} (expected num_classes >= {int(ids.max()) + 1})",
                field="mapping.num_classes",
            )
        self.labelset = cam or name
        self._point_columns = ids
        section = self.cfg.point_segmentation
        self.semantics["lidar"] = "labels" if section.source == "labels" else str(section.model)
        return source

    def _choose_point_model(self) -> bool:
        """The onnx point source's model for the input's LiDAR (its geometry estimated from
        the first scan: :mod:`mapweave.perception.sensor_geometry`; the pick or the check:
        :func:`mapweave.perception.point_segmenter.choose_model`), noted when it does not
        fit; False when ``auto`` finds no shipped model that fits (camera classes only)."""
        from mapweave.labels import load_labelset
        from mapweave.perception.point_segmenter import choose_model
        from mapweave.perception.sensor_geometry import estimate_geometry

        section = self.cfg.point_segmentation
        if section.source != "onnx":
            return True
        messages = self.reader.messages(("lidar",))
        scan = next((m for m in messages if isinstance(m, Scan)), None)
        del messages  # closes the reader's generator
        if scan is None:
            return True  # no scans: the run fails on that later, with its own message
        labels = self.labelset or (section.label_map and load_labelset(section.label_map).name)
        labels = labels or self._scene_labelset
        choice = choose_model(section.model, estimate_geometry(scan.points, scan.ring), labels)
        if choice.warning:
            self._note(choice.warning)
        log.info("pipeline: %s", choice.info)
        if choice.model is None:
            return False
        if choice.model != section.model:
            self.cfg = self.cfg.model_copy(deep=True)
            self.cfg.point_segmentation.model = choice.model
        return True

    def _build_perception(self) -> bool:
        if self.perception is False or not self._has_camera_stream():
            return False
        if self.camera is None:
            self._note("camera frames without calibration (CameraInfo + T_cam_lidar): no landmarks")
            return False
        self.landmark_stage = LandmarkStage(self.cfg.landmarks)
        return True

    def _has_camera_stream(self) -> bool:
        return self.reader.has_camera()

    # ----------------------------------------------------------------- per frame
    def _synced_scans(self) -> Iterator:
        self.sync.expect_imu = self.cfg.odometry.use_imu and self.sync.expect_imu
        n = 0
        for s in self.sync.run(self._messages()):
            yield s
            n += 1
            if self.max_frames and n >= self.max_frames:
                return

    def _messages(self) -> Iterator:
        wanted = ("lidar", "imu") + (("camera",) if self.mapping or self._perceive else ())
        for msg in self.reader.messages(wanted):  # a bag reads only the topics needed
            if isinstance(msg, Scan):
                msg.instances = None  # never let ground truth into the pipeline, unless
                if self._wants_scan_labels():  # --point-seg labels asks for it: then the
                    # labels ride on the scan (odometry's filters select them with the points)
                    msg.labels = msg.labels if msg.labels is not None else self._truth_at(msg)
                else:
                    msg.labels = None
            elif isinstance(msg, CameraFrame):
                msg.labels = self.label_images.at(msg.stamp) if self.label_images else None
                if self.calibration is not None:  # the calibrated extrinsic and image time
                    msg.camera = self._calibrated(msg.camera)
                    msg.stamp += self.calibration.time_offset
            yield msg

    def _truth_at(self, scan: Scan):
        """The 'labels' point source's labels of a scan without a label field: the
        simulator's ``labels.npz`` beside the input (:meth:`Reader.point_labels`), or None."""
        if self._point_truth is False:
            self._point_truth = self.reader.point_labels()
            if self._point_truth is None:
                self._note(
                    "--point-seg labels: the scans have no label field and no "
                    "labels.npz is beside the input: those scans get no LiDAR classes"
                )
        return None if self._point_truth is None else self._point_truth.at(scan.stamp, len(scan))

    def _wants_scan_labels(self) -> bool:
        from mapweave.perception.point_segmenter import LabelPointSource

        return isinstance(self.point_source, LabelPointSource)

    def _point_semantics(self, frame, semantics):
        """Camera ``(probs (M, C), mask)`` fused with the LiDAR source's (N, C), or unchanged
        when no point source is configured."""
        if self.point_source is None:
            return semantics
        t0 = time.perf_counter()
        scan = frame.scan
        if self._wants_scan_labels() and scan.labels is None:  # no ground truth for this scan
            return semantics  # camera classes only
        lidar = np.zeros((len(scan), self.cfg.mapping.num_classes), np.float32)
        lidar[:, self._point_columns] = self.point_source.probabilities(scan)
        out = combine_point_evidence(*semantics, lidar)
        self.timer.add("point_semantics", t0)
        return out

    def _odometry(self, synced):
        t0 = time.perf_counter()
        frame = self.odom.process(synced)
        self.timer.add("odometry", t0)
        return frame

    def _keyframe(self, frame, synced) -> bool:
        if not self.selector.is_keyframe(frame.stamp, frame.T_world_lidar):
            return False
        i = len(self.odom.diagnostics) - 1
        kf = Keyframe(
            index=len(self.keyframes),
            stamp=frame.stamp,
            T_world_lidar=frame.T_world_lidar.copy(),
            scan=frame.scan,
            image=synced.image,
        )
        self.keyframes.append(kf)
        self.keyframe_frames.append(i)
        if self.submaps is not None:
            self.submaps.add(kf.index, kf.T_world_lidar)
        return True

    def _semantics(self, frame, synced):
        """(probabilities (M, C) of the labelled points, mask (N,)), or (None, None)."""
        if self.segmentation is None or synced.image is None:
            return None, None
        cam = synced.image.camera or self.camera
        if cam is None or cam.T_cam_lidar is None:
            self._note("camera frame without calibration: mapped without labels", once=True)
            return None, None
        if synced.image.labels is None and self.label_images is not None:
            self._note(
                f"no label image for the camera frame at {synced.image.stamp:.3f}", once=True
            )
            return None, None
        t0 = time.perf_counter()
        source, projector = self.segmentation
        pts = _points_at_camera(frame.scan.points, self._relative_pose(frame, synced.image.stamp))
        cloud = projector.label(pts, cam, source.probabilities(synced.image))
        self.timer.add("semantics", t0)
        return cloud.labelled_probabilities, cloud.mask

    def _relative_pose(self, frame, t_cam: float) -> np.ndarray:
        """``T_lidar(t_cam)^-1 T_lidar(t_scan)``: scan points into the LiDAR frame at the
        camera time (constant-velocity extrapolation from the last two poses; approximate)."""
        from mapweave.geometry import inv, se3_exp, se3_log

        st, ps = self.odom.stamps, self.odom.poses
        if len(st) < 2 or st[-1] <= st[-2]:
            return np.eye(4)
        twist = se3_log(inv(ps[-2]) @ ps[-1]) / (st[-1] - st[-2])
        return inv(se3_exp(twist * (t_cam - st[-1])))

    def _integrate(self, frame, synced, semantics) -> None:
        if frame.diagnostics.lost or not self.keyframes:
            return
        t0 = time.perf_counter()
        probs, mask = semantics
        self.submaps.integrate(
            self.keyframes[-1].index, frame.scan.points, frame.T_world_lidar, probs, mask
        )
        self.integrated += 1
        self.labelled += 0 if mask is None else int(mask.sum())
        self.timer.add("mapping", t0)

    def _label(self, frame, semantics) -> None:
        """Class evidence only (``label_every``): the scan's labelled points into the voxels
        the current keyframe's submap already holds."""
        probs, mask = semantics
        if probs is None or frame.diagnostics.lost or not self.keyframes:
            return
        t0 = time.perf_counter()
        self.submaps.label(
            self.keyframes[-1].index, frame.scan.points, frame.T_world_lidar, probs, mask
        )
        self.label_only += 1
        self.labelled += 0 if mask is None else int(mask.sum())
        self.timer.add("labels", t0)

    def _support(self, frame) -> None:
        """Every scan feeds the landmark stage's LiDAR buffer (boxes wait for later scans)."""
        if frame.diagnostics.lost:
            return
        t0 = time.perf_counter()
        self.landmark_stage.add_scan(frame.scan.stamp, frame.scan.points, frame.T_world_lidar)
        self.timer.add("landmarks", t0)

    def _recent_image(self, frame, synced) -> None:
        """Every synced image is kept a moment for second views of keyframe text lines."""
        if synced.image is None or frame.diagnostics.lost:
            return
        t0 = time.perf_counter()
        self.landmark_stage.add_image(synced.image, *self._image_pose(frame, synced.image))
        self.timer.add("landmarks", t0)

    def _landmarks(self, frame, synced) -> None:
        if synced.image is None:
            return
        t0 = time.perf_counter()
        kf = self.keyframes[-1]
        cam, T_world_lidarcam = self._image_pose(frame, synced.image)
        self.landmark_stage.detect(synced.image, cam, kf.index, T_world_lidarcam, kf.landmarks)
        self.timer.add("landmarks", t0)

    def _image_pose(self, frame, image):
        """(camera model, LiDAR frame in the map at the image's time) of a synced image."""
        from mapweave.geometry import inv

        rel = self._relative_pose(frame, image.stamp)
        return image.camera or self.camera, frame.T_world_lidar @ inv(rel)

    # ----------------------------------------------------------------- results
    def _note(self, msg: str, once: bool = False) -> None:
        if once and msg in self.notes:
            return
        log.warning("pipeline: %s", msg)
        self.notes.append(msg)

    def _result(self, wall_s: float) -> LocalMap:
        res = self.odom.result()
        if len(res.trajectory) == 0:
            raise InputError("no scans in the input", path=self.input_path)
        lms = self.landmark_stage.merged() if self._perceive else []
        return LocalMap(
            agent=self.agent or agent_name(self.input_path),
            input_path=self.input_path,
            kind=self.kind,
            trajectory=res.trajectory,
            keyframes=self.keyframes,
            keyframe_frames=self.keyframe_frames,
            submaps=self.submaps,
            landmarks=lms,
            diagnostics=res.diagnostics,
            timings=dict(self.timer),
            notes=self.notes,
            ground_truth=self.ground_truth,
            labelset=self.labelset,
            image_topic=self.reader.image_topic(),
            integrated_frames=self.integrated,
            label_only_frames=self.label_only,
            labelled_points=self.labelled,
            wall_s=wall_s,
            semantics=semantics_entry(self.semantics) if self.mapping else None,
        )

    def _write(self, result: LocalMap, out, overwrite: bool) -> None:
        from mapweave.pipeline.session import write_session

        t0 = time.perf_counter()
        write_session(out, result, self.cfg, overwrite=overwrite)
        result.timings["write"] = time.perf_counter() - t0


#: The label set the shipped models are chosen for when neither the configuration nor the
#: input names one (mapping.num_classes defaults to its 19 classes).
DEFAULT_LABELSET = "cityscapes19"
#: The ``model`` value that picks a shipped model (as point_segmentation's).
AUTO = "auto"


def shipped_image_model_for(labelset: str) -> str | None:
    """The shipped image segmenter (:data:`mapweave.perception.image_segmenter.SHIPPED`) whose
    metadata names ``labelset``, or None."""
    from mapweave.perception.image_segmenter import (
        SHIPPED,
        read_model_metadata,
        shipped_image_model,
    )

    for name in SHIPPED:
        spec = read_model_metadata(shipped_image_model(name))
        if spec is not None and spec.labelset.name == labelset:
            return name
    return None


#: Reader options for inputs without stamps of their own (io.base.Reader.takes_stamps).
STAMP_OPTIONS = ("rate", "poses")


def pipeline_options(cfg: MapweaveConfig, kwargs: dict) -> dict:
    """``kwargs`` completed from ``cfg.pipeline``: ``perception`` (its ``True`` is None here:
    on when the input has a calibrated camera), ``every_frame`` and ``label_every``; given
    kwargs win."""
    out = dict(kwargs)
    out.setdefault("perception", None if cfg.pipeline.perception else False)
    out.setdefault("every_frame", cfg.pipeline.every_frame)
    out.setdefault("label_every", cfg.pipeline.label_every)
    return out


def agent_name(path: Path) -> str:
    """The simulator's ``<agent>/bag`` gives the agent's name; else the input's stem (made a
    valid agent name: :func:`mapweave.fusion.messages.agent_name_like`)."""
    from mapweave.fusion.messages import agent_name_like

    path = Path(os.path.abspath(path))
    return agent_name_like(path.parent.name if path.name == "bag" else path.stem)


def _point_labelset(source, section) -> str | None:
    """Name of the point source's label set (onnx: the model's; labels: the configured)."""
    seg = getattr(source, "segmenter", None)
    if seg is not None:
        return seg.labelset.name
    return section.label_map or ("garage8" if section.source == "labels" else None)


def combine_point_evidence(
    camera: np.ndarray | None, mask: np.ndarray | None, lidar: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One scan's class evidence per point for eq. (9): ``(probs (N, C), all-true mask)``.

    ``camera`` holds the (M, C) distributions of the ``mask``-ed points the camera labelled
    (None: no camera evidence), ``lidar`` the LiDAR segmenter's (N, C) of every point. The two
    are independent evidence (naive Bayes, the sensors' errors independent given the class, an
    approximation): where the camera sees a point its distribution is multiplied into the
    LiDAR's and renormalised (:func:`_fuse`), elsewhere the LiDAR's stands. With the uniform
    prior of eq. (9), integrating the product is integrating each sensor's evidence in turn."""
    out = np.asarray(lidar, np.float32).copy()
    if camera is not None and mask is not None and mask.any():
        out[mask] = _fuse(camera, out[mask])
    return out, np.ones(len(out), bool)


def _fuse(camera: np.ndarray, lidar: np.ndarray) -> np.ndarray:
    """Row-wise product of two (M, C) distributions, renormalised; rows whose product is
    (numerically) zero — the sensors fully disagree — keep the camera's row."""
    prod = camera.astype(np.float64) * lidar
    s = prod.sum(axis=1, keepdims=True)
    ok = s[:, 0] > 1e-12
    out = camera.astype(np.float32).copy()
    out[ok] = (prod[ok] / s[ok]).astype(np.float32)
    return out


def _points_at_camera(points: np.ndarray, T_lidarcam_lidar: np.ndarray) -> np.ndarray:
    """Scan points moved into the LiDAR frame at the camera's time."""
    from mapweave.geometry import transform_points

    if np.allclose(T_lidarcam_lidar, np.eye(4)):
        return points
    return transform_points(T_lidarcam_lidar, points).astype(np.float32)
