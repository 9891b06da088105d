"""``mapweave segment``: a recording's LiDAR segmentation drawn into its camera images.

:func:`segment_to_images` reads an input with LiDAR and camera (KITTI object frames:
velodyne/ + image_2/ + calib/ with P2, R0_rect, Tr_velo_to_cam; a ROS bag or the simulator's
bag with its camera info), pairs each scan with the camera frame nearest its mid-time
(:class:`mapweave.sync.Synchronizer`, 0.05 s), segments the scan as ``map`` does (an
:class:`~mapweave.perception.point_segmenter.OnnxPointSource` told the sensor geometry of the
first scan: image rows from the sensor's beams when the model has their number), paints the
classes of the points the camera sees into the image
(:func:`mapweave.perception.lidar_overlay.overlay_classes`) with a legend of the classes drawn,
and writes ``OUT/NNNNNN.png`` (NNNNNN = the scan's index) and
``OUT/overlay.json`` (format ``mapweave.segment_overlay``: the model, its label set, per frame
the counts of points in view, drawn, per class) atomically: the folder is complete or absent.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError

log = logging.getLogger(__name__)
FORMAT = "mapweave.segment_overlay"
FORMAT_VERSION = 1


@dataclass
class FrameOverlay:
    """One written picture: the scan's index and stamp, its file, and what was drawn."""

    frame: int
    stamp: float
    file: str
    points: int
    in_view: int
    drawn: int
    classes: dict[str, int] = field(default_factory=dict)


@dataclass
class SegmentRun:
    """What :func:`segment_to_images` wrote."""

    out: Path
    model: str
    labelset: str
    frames: list[FrameOverlay]
    seconds: float
    skipped_without_image: int = 0


def segment_to_images(
    input: str | Path,
    out: str | Path,
    *,
    model: str | Path = "auto",
    every: int = 1,
    max_frames: int | None = None,
    threads: int = 2,
    radius: int = 1,
    alpha: float = 0.8,
    occlusion: bool = True,
    overwrite: bool = False,
) -> SegmentRun:
    """Segment every ``every``-th scan that has a camera frame (at most ``max_frames``) with
    ``model`` (``auto``: the shipped model that fits the first such scan's sensor,
    :func:`pick_model`) and write the pictures into the folder ``out`` (see the module
    docstring)."""
    from mapweave.io.atomic import atomic_dir, atomic_write_bytes, atomic_write_text
    from mapweave.io.outputs import FOLDER, check_output
    from mapweave.io.registry import open_input
    from mapweave.perception.point_segmenter import OnnxPointSource, PointSegmenter
    from mapweave.perception.sensor_geometry import estimate_geometry

    if every < 1 or (max_frames is not None and max_frames < 1):
        raise InputError(f"every and max_frames must be >= 1 (got {every}, {max_frames})")
    check_output(out, FOLDER, inputs=[input], overwrite=overwrite)  # before any work
    t0 = time.perf_counter()
    reader = open_input(input)
    reader.require_lidar()
    seg = None
    frames: list[FrameOverlay] = []
    skipped = 0
    with atomic_dir(out, kind=FOLDER, overwrite=overwrite) as tmp:
        for n, (scan, image) in enumerate(_scans_with_images(reader)):
            if image is None:
                skipped += 1
                continue
            if n % every or (max_frames is not None and len(frames) >= max_frames):
                continue
            if seg is None:  # the model, and the image rows from the sensor's beams
                geometry = estimate_geometry(scan.points, scan.ring)
                model = pick_model(model, geometry)
                src = OnnxPointSource(PointSegmenter(model, threads=threads))
                src.use_sensor(geometry)
                seg, ids_of = src.segmenter, np.asarray(src.class_ids)
                lut = seg.labelset.color_lut()
            camera = image.camera if image.camera is not None else reader.camera_model()
            if camera is None or camera.T_cam_lidar is None:
                raise InputError(
                    "no camera calibration (intrinsics and LiDAR -> camera transform) "
                    "for the camera frames",
                    path=reader.path,
                    field="camera",
                )
            ids = ids_of[src.probabilities(scan).argmax(1)]
            over = _overlay(image.image, camera, scan.points, ids, lut, radius, alpha, occlusion)
            painted = _with_legend(over.image, over.ids, seg.labelset)
            index = scan.index if scan.index >= 0 else n
            name = f"{index:06d}.png"
            atomic_write_bytes(tmp / name, _png(painted))
            cls, counts = np.unique(over.ids, return_counts=True)
            frames.append(
                FrameOverlay(
                    frame=index,
                    stamp=float(scan.stamp),
                    file=name,
                    points=len(scan.points),
                    in_view=over.in_view,
                    drawn=len(over.ids),
                    classes={
                        seg.labelset.name_of(int(i)): int(c)
                        for i, c in zip(cls, counts, strict=True)
                    },
                )
            )
        if not frames:
            raise InputError(
                "no scan has a camera frame within 0.05 s of its mid-time (the input needs "
                "LiDAR scans and camera images)",
                path=reader.path,
            )
        run = SegmentRun(
            Path(out), str(model), seg.labelset.name, frames, time.perf_counter() - t0, skipped
        )  # seg is set: frames is not empty
        doc = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "input": str(Path(input).resolve()),
            "model": str(model),
            "labelset": seg.labelset.name,
            "frames": [asdict(f) for f in frames],
        }
        atomic_write_text(tmp / "overlay.json", json.dumps(doc, indent=1) + "\n")
    return run


def pick_model(model: str | Path, geometry) -> str | Path:
    """``model``, or for ``auto`` the shipped model that fits the sensor ``geometry``
    (:func:`mapweave.perception.point_segmenter.choose_model`); a named model that does not
    fit is kept with a warning; ``auto`` with no fitting model is an InputError."""
    from mapweave.perception.point_segmenter import AUTO, choose_model

    choice = choose_model(str(model), geometry)
    if choice.model is None:
        raise InputError(f"{choice.info}: pass --segmenter NAME or MODEL.onnx", field="--segmenter")
    if choice.warning:
        log.warning("segment: %s", choice.warning)
    else:
        log.info("segment: %s", choice.info)
    return choice.model if str(model) == AUTO else model


def _scans_with_images(reader):
    """(scan, camera frame or None) in time order, LiDAR-only synchronisation."""
    from mapweave.sync import Synchronizer

    sync = Synchronizer(expect_imu=False)
    for s in sync.run(reader.messages(("lidar", "camera"))):
        yield s.scan, s.image


def _overlay(image, camera, points, ids, lut, radius, alpha, occlusion):
    from mapweave.perception.lidar_overlay import overlay_classes

    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return overlay_classes(
        img, camera, points, ids, lut, radius=radius, alpha=alpha, occlusion=occlusion
    )


def _with_legend(image: np.ndarray, ids: np.ndarray, labelset) -> np.ndarray:
    """The image with a strip below naming the drawn classes in their colours (as many rows
    as the names need)."""
    import cv2

    present = [int(i) for i in np.unique(ids) if int(i) in labelset.ids]
    if not present:
        return image
    lut = labelset.color_lut()
    w = image.shape[1]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, max(0.4, w / 1600)
    step = int(22 * scale / 0.5)
    items, x, y = [], 6, 0
    for i in present:
        text = labelset.name_of(i)
        tw = cv2.getTextSize(text, font, scale, 1)[0][0]
        if x > 6 and x + step + tw > w:
            x, y = 6, y + step + 4
        items.append((x, y, text, tuple(int(v) for v in lut[i])))
        x += step + tw + 14
    strip = np.full((y + step + 8, w, 3), 255, np.uint8)
    for x, y, text, c in items:
        cv2.rectangle(strip, (x, y + 4), (x + step - 6, y + step), c, -1)
        cv2.putText(strip, text, (x + step, y + step - 2), font, scale, (0, 0, 0), 1)
    return np.vstack([image, strip])


def _png(rgb: np.ndarray) -> bytes:
    import cv2

    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise InputError("could not encode the picture as PNG", field="image")
    return buf.tobytes()
