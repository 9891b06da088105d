"""Object-detection frames from the simulator: camera images and one box per visible instance.

A frame is a camera image rendered along an agent's flight in the ``urban-canyon`` scenario
(the mission's 512 x 384 pinhole camera, auto-exposure and read noise as in
:class:`mapweave.sim.agent.AgentRecorder`), with boxes derived from the ray caster's per-pixel
primitive ids: ``world.instances`` maps them to instance ids, and every instance of a detector
class (:data:`CLASSES`, named in the world's ``cityscapes19`` label set) covering at least
``min_pixels`` pixels gets the tight box around its *visible* pixels (occluded parts are not
extrapolated, so a half-hidden car gets the box of its visible half). Instances with fewer
pixels (but at least ``min_pixels_difficult``) or a box under ``min_box_area`` square pixels
(e.g. a sign 8 x 16 px, 25 m away) are kept as ``difficult``: evaluation neither rewards nor
penalises detections of them (as PASCAL VOC's difficult flag), and training ignores them.

The canyon world has text signs (street names, house numbers, shop signs, stop/speed signs, all
``traffic sign``), parked cars, street-light and sign poles, and pedestrians; it has no doors or
windows as objects (façade windows are texture only), so they are not detector classes.

Different seeds give different scenes, so a train/validation split by seed never shares a
scene. A dataset file (``.npz``, format ``mapweave.detdata``) holds images already letterboxed
to the model input by :func:`mapweave.perception.detection.letterbox` (the same preprocessing
as inference) and boxes in model pixels. numpy only (no torch).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_npz
from mapweave.io.npzfile import load_npz
from mapweave.io.versions import check_format_version
from mapweave.learning.simflights import flights

log = logging.getLogger(__name__)
FORMAT = "mapweave.detdata"
FORMAT_VERSION = 1
CLASSES = ("traffic sign", "car", "pole", "person")
SCENARIO = "urban-canyon"
MIN_BOX_AREA = 160.0  # square pixels at the camera's 512 x 384: smaller boxes are difficult


@dataclass
class Frame:
    """One rendered image (H, W, 3) uint8 and its boxes (K, 4) xyxy pixels (x1, y1 exclusive),
    class indices into :data:`CLASSES` (K,), and the difficult flag (K,)."""

    image: np.ndarray
    boxes: np.ndarray
    classes: np.ndarray
    difficult: np.ndarray
    seed: int
    agent: int
    stamp: float


def instance_boxes(
    primitive: np.ndarray,
    instances: np.ndarray,
    prim_classes: np.ndarray,
    class_ids: Sequence[int],
    *,
    min_pixels: int = 40,
    min_pixels_difficult: int = 8,
    min_box_area: float = MIN_BOX_AREA,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (K, 4) float xyxy, class index (K,), difficult (K,)) from a primitive-id image.

    ``instances`` / ``prim_classes`` give each world primitive's instance id (0 = none) and
    label-set class id; ``class_ids[j]`` is the label-set id of detector class ``j``.
    """
    prim = np.asarray(primitive).ravel()
    h, w = primitive.shape
    lut = np.full(int(np.max(prim_classes, initial=0)) + 1, -1, np.int64)
    for j, cid in enumerate(class_ids):
        lut[cid] = j
    hit = prim >= 0
    det_cls = np.full(prim.shape, -1, np.int64)
    det_cls[hit] = lut[prim_classes[prim[hit]]]
    inst = np.zeros(prim.shape, np.int64)
    inst[hit] = instances[prim[hit]]
    sel = np.flatnonzero((det_cls >= 0) & (inst > 0))
    if sel.size == 0:
        return np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, bool)
    # one key per (instance, class): an instance mixing classes is never merged across them
    key = inst[sel] * len(class_ids) + det_cls[sel]
    uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    rows, cols = sel // w, sel % w
    n = len(uniq)
    box = np.zeros((n, 4), np.int64)
    box[:, 0], box[:, 1] = w, h
    np.minimum.at(box[:, 0], inv, cols)
    np.minimum.at(box[:, 1], inv, rows)
    np.maximum.at(box[:, 2], inv, cols + 1)
    np.maximum.at(box[:, 3], inv, rows + 1)
    keep = counts >= min_pixels_difficult
    area = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
    return (
        box[keep].astype(np.float64),
        (uniq % len(class_ids))[keep],
        ((counts < min_pixels) | (area < min_box_area))[keep],
    )


def flight_frames(
    seed: int,
    *,
    agents: int = 6,
    duration: float = 60.0,
    every: float = 1.5,
    min_pixels: int = 40,
) -> Iterator[Frame]:
    """Frames every ``every`` seconds along each agent's flight in the canyon of ``seed``
    (``agents`` > 3 flies the three routes again in reverse, see :func:`mission.agent_plans`)."""
    from mapweave.geometry import inv
    from mapweave.labels import builtin
    from mapweave.sim.camera import AutoExposure, pixel_rays

    for fl in flights(SCENARIO, [seed], agents=agents, duration=duration):
        if fl.agent == 0:  # what the seed's agents share: the world's arrays, the camera rays
            world = fl.scene.world
            arrays = world.finalize()
            ls = builtin(world.labelset)
            class_ids = [ls.id_of(c) for c in CLASSES]
            rays = pixel_rays(fl.sensors.camera)
            T_lidar_cam = inv(fl.sensors.camera.T_cam_lidar)
            instances = np.asarray(world.instances, np.int64)
        rec, exposure = fl.rec, AutoExposure()
        for k, t in enumerate(np.arange(0.5, fl.traj.duration, every)):
            img, r = rec.render_camera(
                float(t), rays, T_lidar_cam, exposure, rec.rng(2, k), primitives=True
            )
            boxes, cls, diff = instance_boxes(
                r["primitive"], instances, arrays["classes"], class_ids, min_pixels=min_pixels
            )
            yield Frame(img, boxes, cls, diff, seed, fl.agent, float(t))


def write_dataset(
    out: str | Path,
    seeds: Sequence[int],
    input_hw: tuple[int, int],
    *,
    progress: Callable[[int], None] | None = None,
    **frame_kwargs,
) -> dict:
    """Render the frames of ``seeds`` letterboxed to ``input_hw`` into ``out`` (.npz)."""
    from mapweave.perception.detection import letterbox

    images, boxes, meta = [], [], []
    for seed in seeds:
        for f in flight_frames(int(seed), **frame_kwargs):
            img, scale, px, py = letterbox(f.image, input_hw)
            images.append(img)
            b = f.boxes * scale + [px, py, px, py]
            boxes.append(np.column_stack([b, f.classes, f.difficult]).astype(np.float32))
            meta.append((f.seed, f.agent, f.stamp))
            if progress:
                progress(len(images))
        log.info("seed %d: %d frames so far", seed, len(images))
    counts = np.array([len(b) for b in boxes], np.int64)
    header = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        scenario=SCENARIO,
        classes=list(CLASSES),
        seeds=[int(s) for s in seeds],
        input_hw=list(input_hw),
        frame_kwargs=frame_kwargs,
    )
    atomic_write_npz(
        out,
        compresslevel=6,
        header=np.array(json.dumps(header)),
        images=np.asarray(images, np.uint8),
        boxes=np.concatenate(boxes) if boxes else np.zeros((0, 6), np.float32),
        counts=counts,
        frames=np.asarray(meta, np.float64).reshape(-1, 3),
    )
    return header


_ARRAYS = ("header", "images", "boxes", "counts", "frames")


def read_dataset(path: str | Path) -> dict:
    """A dataset file as dict(header, images (N, H, W, 3), boxes [list of (K, 6)], frames)."""
    path = Path(path)
    z = load_npz(path, required=_ARRAYS, what="detector dataset file")
    images, flat, counts, frames = z["images"], z["boxes"], z["counts"], z["frames"]
    try:
        header = json.loads(str(z["header"]))
    except ValueError as e:
        raise InputError(f"corrupt dataset header ({e})", path=path, field="header") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise InputError(f"expected format {FORMAT}", path=path, field="header")
    check_format_version(header.get("format_version"), FORMAT_VERSION, path=path)
    if counts.sum() != len(flat) or len(counts) != len(images):
        raise InputError("box counts do not match the boxes/images", path=path, field="counts")
    boxes = np.split(flat, np.cumsum(counts)[:-1]) if len(counts) else []
    return dict(header=header, images=images, boxes=boxes, frames=frames)
