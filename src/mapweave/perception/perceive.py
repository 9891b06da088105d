"""Landmark perception on single images: text, detections and the time of each stage.

Two layers (as in evo): :func:`perceive_image` runs the stages on one array and returns a plain
:class:`ImagePerception`; :func:`perceive_files` reads files and builds the stages from the
configuration (``mapweave perceive`` prints what it returns).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class ImagePerception:
    """What the stages found in one image; ``timings`` are seconds per stage."""

    path: str
    size: tuple[int, int]
    texts: list = field(default_factory=list)
    detections: list = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "image": self.path,
            "width": self.size[0],
            "height": self.size[1],
            "texts": [t.to_dict() for t in self.texts],
            "detections": [d.to_dict() for d in self.detections],
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }


def perceive_image(
    image, *, preprocessor=None, recognizer=None, detectors=(), stamp=0.0, path: str = ""
) -> ImagePerception:
    """Preprocess (optional), OCR (optional), then every detector; each stage timed."""
    res = ImagePerception(path, (int(image.shape[1]), int(image.shape[0])))
    if preprocessor is not None:
        t = time.perf_counter()
        image = preprocessor(image)
        res.timings["preprocess"] = time.perf_counter() - t
    if recognizer is not None:
        t = time.perf_counter()
        res.texts = recognizer.read(image, stamp=stamp)
        res.timings["ocr"] = time.perf_counter() - t
    for name, det in detectors:
        t = time.perf_counter()
        res.detections.extend(det.detect(image))
        res.timings[name] = time.perf_counter() - t
    res.timings["total"] = sum(res.timings.values())
    return res


def build_stages(cfg, *, preprocess: bool = True, ocr: bool = True):
    """(preprocessor or None, recognizer or None, [(name, detector)]) from a LandmarksConfig."""
    from mapweave.perception.detectors import detectors_from_config
    from mapweave.perception.ocr import recognizer_from_config
    from mapweave.perception.preprocess import Preprocessor

    pre = Preprocessor.from_config(cfg.preprocess) if preprocess else None
    rec = recognizer_from_config(cfg.ocr) if ocr else None
    dets = detectors_from_config(cfg.detector)
    return pre, rec, dets


def perceive_files(
    paths: list[Path],
    cfg,
    *,
    preprocess: bool = True,
    ocr: bool = True,
    progress: Callable[[], None] | None = None,
) -> list[ImagePerception]:
    """Every image through the stages; each file is read with
    :func:`mapweave.io.images.read_image_rgb` (size limit checked before decoding)."""
    from mapweave.io.images import read_image_rgb

    pre, rec, dets = build_stages(cfg, preprocess=preprocess, ocr=ocr)
    out = []
    for p in paths:
        out.append(
            perceive_image(
                read_image_rgb(p), preprocessor=pre, recognizer=rec, detectors=dets, path=str(p)
            )
        )
        if progress is not None:
            progress()
    return out
