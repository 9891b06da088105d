"""Object detection behind one interface: ``Detector.detect(image) -> [Detection]``.

- :class:`OnnxYoloDetector` runs a user's YOLO-style ONNX model with onnxruntime: letterbox
  resize (aspect kept, grey 114 padding) to the model input, RGB scaled to [0, 1], NCHW; the
  output decoded in either standard layout -- YOLOv8-style ``(1, 4 + nc, N)`` rows
  ``cx, cy, w, h, class scores`` (or the transposed ``(1, N, 4 + nc)``), or YOLOv5-style
  ``(1, N, 5 + nc)`` rows ``cx, cy, w, h, objectness, class scores`` (score = objectness x class
  score) --, a score threshold, then class-wise non-maximum suppression; boxes are mapped back to
  the original image pixels.
- Fiducial markers (ArUco / AprilTag) are in :mod:`mapweave.perception.fiducials`.
- The detector the project trains on simulator images is looked up by name in
  :data:`DETECTORS` (``"builtin:<name>"``): it is an ONNX file plus a names file shipped in
  ``mapweave/models/``. Shipped: ``builtin:urban_detector`` (traffic sign, car, pole, person),
  trained on simulator frames by ``mapweave train-detector`` (``learn`` extra); its
  graph decodes to the YOLOv8 layout, so :class:`OnnxYoloDetector` runs it unchanged (metadata
  and training figures in ``urban_detector.json``). An unknown name raises a clear error.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError, MapweaveError
from mapweave.perception.preprocess import check_image

log = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"


@dataclass
class Detection:
    """An object in an image: ``box`` is (x0, y0, x1, y1) in pixels of the input image.

    ``polygon`` is an optional (4, 2) outline (fiducial corners); ``class_id`` the model's index.
    """

    class_name: str
    score: float
    box: tuple[float, float, float, float]
    class_id: int = -1
    polygon: np.ndarray | None = None

    def to_dict(self) -> dict:
        d = {
            "class": self.class_name,
            "class_id": self.class_id,
            "score": round(float(self.score), 4),
            "box": [round(float(v), 1) for v in self.box],
        }
        if self.polygon is not None:
            d["polygon"] = np.round(self.polygon, 1).tolist()
        return d


class Detector(ABC):
    @abstractmethod
    def detect(self, image: np.ndarray) -> list[Detection]:
        """Detections above the detector's score threshold in an RGB (or grey) image."""


def load_class_names(path: str | Path) -> list[str]:
    """Class names from a text file (one per line) or YAML (a list, ``names:`` list or dict)."""
    path = Path(path)
    try:
        raw = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot read class names ({e.strerror})", path=path) from None
    if path.suffix.lower() in (".yaml", ".yml"):
        names = _names_from_yaml(raw, path)
    else:
        names = [ln.strip() for ln in raw.splitlines() if ln.strip()]
    if not names:
        raise InputError("no class names found", path=path, field="names")
    return names


def _names_from_yaml(raw: str, path: Path) -> list[str]:
    import yaml

    try:
        data = yaml.safe_load(raw)
    except yaml.YAMLError as e:
        raise InputError(f"not valid YAML ({e})", path=path) from None
    if isinstance(data, dict):
        data = data.get("names")
    if isinstance(data, dict):
        try:
            return [str(data[k]) for k in sorted(data, key=int)]
        except (TypeError, ValueError):
            raise InputError(
                "names mapping keys must be class indices", path=path, field="names"
            ) from None
    if isinstance(data, list):
        return [str(n) for n in data]
    raise InputError(
        "expected a list of names or a 'names:' list/mapping", path=path, field="names"
    )


def letterbox(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float, float, float]:
    """Resize keeping the aspect into ``size`` = (height, width), pad with grey 114, centred.

    Returns (padded image, scale, pad_x, pad_y): model pixel = image pixel * scale + pad.
    """
    import cv2

    h, w = image.shape[:2]
    th, tw = size
    scale = min(th / h, tw / w)
    nh, nw = int(round(h * scale)), int(round(w * scale))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    pad_x, pad_y = (tw - nw) / 2.0, (th - nh) / 2.0
    top, left = int(round(pad_y - 0.1)), int(round(pad_x - 0.1))
    out = np.full((th, tw, 3), 114, dtype=np.uint8)
    out[top : top + nh, left : left + nw] = resized
    return out, scale, float(left), float(top)


def decode_yolo(
    output: np.ndarray, num_classes: int, layout: str = "auto"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (M, 4) xyxy in model pixels, scores (M,), class ids (M,)) of every candidate."""
    out = np.asarray(output, dtype=np.float32)
    if out.ndim == 3:
        if out.shape[0] != 1:
            raise InputError(
                f"expected batch size 1, got output shape {out.shape}", field="model output"
            )
        out = out[0]
    if out.ndim != 2:
        raise InputError(
            f"expected a (1, C, N) or (1, N, C) output, got {output.shape}", field="model output"
        )
    rows, objectness = _rows_and_layout(out, num_classes, layout)
    cls_scores = rows[:, 5:] if objectness else rows[:, 4:]
    class_ids = np.argmax(cls_scores, axis=1)
    scores = cls_scores[np.arange(len(rows)), class_ids]
    if objectness:
        scores = scores * rows[:, 4]
    cx, cy, bw, bh = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]
    boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
    return boxes, scores, class_ids


def _rows_and_layout(out: np.ndarray, nc: int, layout: str) -> tuple[np.ndarray, bool]:
    """One candidate per row, and whether rows carry an objectness column."""
    if layout == "v8":
        rows = out.T if out.shape[0] == 4 + nc else out
        if rows.shape[1] != 4 + nc:
            raise InputError(
                f"YOLOv8 layout needs 4 + {nc} channels, got {out.shape}", field="model output"
            )
        return rows, False
    if layout == "v5":
        rows = out if out.shape[1] == 5 + nc else out.T
        if rows.shape[1] != 5 + nc:
            raise InputError(
                f"YOLOv5 layout needs 5 + {nc} columns, got {out.shape}", field="model output"
            )
        return rows, True
    if layout != "auto":
        raise InputError(f"unknown layout {layout!r}; expected auto, v5 or v8", field="layout")
    # auto: the feature axis is the smaller one (models have far more candidates than
    # classes); its size, 4 + nc or 5 + nc, tells whether there is an objectness column
    axis = 0 if out.shape[0] < out.shape[1] else 1
    rows = out.T if axis == 0 else out
    if out.shape[axis] in (4 + nc, 5 + nc):
        return rows, out.shape[axis] == 5 + nc
    raise InputError(
        f"output shape {out.shape} fits neither YOLOv8 (4 + {nc}) nor YOLOv5 "
        f"(5 + {nc}) for {nc} classes; check the class names file (or set the "
        "layout explicitly)",
        field="model output",
    )


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression (highest score first)."""
    order = np.argsort(-scores, kind="stable")
    x0, y0, x1, y1 = boxes.T
    area = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        iw = np.clip(np.minimum(x1[i], x1[rest]) - np.maximum(x0[i], x0[rest]), 0, None)
        ih = np.clip(np.minimum(y1[i], y1[rest]) - np.maximum(y0[i], y0[rest]), 0, None)
        inter = iw * ih
        iou = inter / np.maximum(area[i] + area[rest] - inter, 1e-12)
        order = rest[iou <= iou_threshold]
    return np.array(keep, dtype=np.int64)


def nms_per_class(boxes, scores, class_ids, iou_threshold: float) -> np.ndarray:
    """Class-wise NMS: boxes of different classes never suppress each other."""
    keep = [
        np.flatnonzero(class_ids == c)[
            nms(boxes[class_ids == c], scores[class_ids == c], iou_threshold)
        ]
        for c in np.unique(class_ids)
    ]
    if not keep:
        return np.zeros(0, dtype=np.int64)
    idx = np.concatenate(keep)
    return idx[np.argsort(-scores[idx], kind="stable")]


class OnnxYoloDetector(Detector):
    """A YOLO-style ONNX model (see the module doc); ``class_names`` index the model's classes."""

    def __init__(
        self,
        model_path: str | Path,
        class_names: list[str],
        *,
        min_score: float = 0.5,
        nms_iou: float = 0.45,
        layout: str = "auto",
        input_size: int = 640,
        threads: int = 2,
    ):
        from mapweave.perception.onnx_session import open_onnx

        self.model_path = Path(model_path)
        if not self.model_path.is_file():
            raise InputError("ONNX model file not found", path=self.model_path)
        if not class_names:
            raise InputError("no class names given", field="classes")
        self.class_names = list(class_names)
        self.min_score, self.nms_iou, self.layout = float(min_score), float(nms_iou), layout
        self._session = open_onnx(self.model_path, threads)
        inp = self._session.get_inputs()[0]
        self._input_name = inp.name
        self.input_hw = self._input_hw(inp.shape, int(input_size))

    @staticmethod
    def _input_hw(shape, default: int) -> tuple[int, int]:
        if len(shape) != 4:
            raise InputError(f"expected an NCHW image input, got shape {shape}", field="input")
        h, w = shape[2], shape[3]
        return (h if isinstance(h, int) else default, w if isinstance(w, int) else default)

    @classmethod
    def from_config(cls, cfg) -> OnnxYoloDetector:
        """From a :class:`mapweave.config.DetectorConfig` with ``model`` and ``classes`` set."""
        if not cfg.model or not cfg.classes:
            raise MapweaveError("an ONNX detector needs both a model and a class names file")
        return cls(
            cfg.model,
            load_class_names(cfg.classes),
            min_score=cfg.min_score,
            nms_iou=cfg.nms_iou,
            layout=cfg.layout,
            input_size=cfg.input_size,
            threads=cfg.threads,
        )

    def detect(self, image: np.ndarray) -> list[Detection]:
        img = check_image(image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        padded, scale, pad_x, pad_y = letterbox(img, self.input_hw)
        blob = (padded.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        output = self._session.run(None, {self._input_name: blob})[0]
        boxes, scores, class_ids = decode_yolo(output, len(self.class_names), self.layout)
        m = scores >= self.min_score
        boxes, scores, class_ids = boxes[m], scores[m], class_ids[m]
        keep = nms_per_class(boxes, scores, class_ids, self.nms_iou)
        h, w = img.shape[:2]
        boxes = (boxes[keep] - [pad_x, pad_y, pad_x, pad_y]) / scale
        boxes = np.clip(boxes, 0, [w, h, w, h])
        return [
            Detection(self.class_names[c], float(s), tuple(float(v) for v in b), int(c))
            for b, s, c in zip(boxes, scores[keep], class_ids[keep], strict=True)
        ]


def _builtin_detector(name: str, **kwargs) -> Detector:
    """The project-trained detector ``name``: ``models/<name>.onnx`` + ``models/<name>.names``."""
    model, names = MODELS_DIR / f"{name}.onnx", MODELS_DIR / f"{name}.names"
    if not model.is_file() or not names.is_file():
        raise MapweaveError(
            f"the built-in detector {name!r} is not shipped in this build of mapweave (expected "
            f"{model.name} and {names.name} in {MODELS_DIR}); pass your own model with "
            "--detector MODEL.onnx --classes NAMES.txt"
        )
    return OnnxYoloDetector(model, load_class_names(names), **kwargs)


DETECTORS: dict[str, Callable[..., Detector]] = {
    "onnx": OnnxYoloDetector,
    "builtin": _builtin_detector,
}


def make_detector(spec: str, classes: str | Path | None = None, **kwargs) -> Detector:
    """``spec`` = ``builtin:<name>`` or a path to a YOLO-style ``.onnx`` (with ``classes``)."""
    if spec.startswith("builtin:"):
        if classes is not None:  # ignoring it would hide a mistaken model or names file
            raise InputError(
                f"{spec} has its own class names; --classes is for an ONNX model",
                path=classes,
                field="--classes",
            )
        return DETECTORS["builtin"](spec.split(":", 1)[1], **kwargs)
    if classes is None:
        raise MapweaveError(f"{spec}: an ONNX detector needs a class names file (--classes)")
    return DETECTORS["onnx"](spec, load_class_names(classes), **kwargs)
