"""Text recognition (OCR) behind one interface: ``TextRecognizer.read(image) -> [TextRecord]``.

Engines:

- ``rapidocr`` (default): PP-OCR text detection + line recognition run with onnxruntime. The
  three ONNX models ship inside the rapidocr wheel (``rapidocr/models``); this module passes
  their paths explicitly, so rapidocr never reaches its download code (it only downloads when
  no ``model_path`` is given). Its recogniser reads the character table from the model's own
  metadata, so no dictionary is fetched either.
- ``tesseract`` (optional): pytesseract and the ``tesseract`` binary, neither a dependency of
  mapweave; a clear :class:`MapweaveError` says so when either is missing.

Images are RGB (HxWx3 uint8) or grey, as in :class:`mapweave.types.CameraFrame`. Only lines read
with confidence >= ``min_confidence`` are returned. ``t_rel`` is the time since the start of the
recording: ``stamp - start``; ``start`` is passed to :meth:`TextRecognizer.read` or, when not
given, is the first stamp this recogniser saw.

``script="latin"`` keeps only lines written in Latin letters, digits, spaces and punctuation:
PP-OCR's recogniser also knows CJK characters and, on façade and asphalt texture, hallucinates
single ideographs with confidences up to ~0.8; for Latin-script signage a line containing one is
such a misreading. ``script="any"`` keeps everything.
"""

from __future__ import annotations

import logging
import unicodedata
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import MapweaveError
from mapweave.perception.preprocess import check_image

log = logging.getLogger(__name__)

SCRIPTS = ("any", "latin")
RAPIDOCR_MODELS = {  # Det / Cls / Rec models bundled in rapidocr 3.x wheels
    "Det": "PP-OCRv6_det_small.onnx",
    "Cls": "ch_ppocr_mobile_v2.0_cls_mobile.onnx",
    "Rec": "PP-OCRv6_rec_small.onnx",
}


@dataclass
class TextRecord:
    """One line of text read in an image.

    ``polygon`` is the (4, 2) float32 quadrilateral in pixels (x, y; clockwise from top-left as
    the engine gives it); ``box`` its axis-aligned bounds (x0, y0, x1, y1).
    """

    text: str
    confidence: float
    stamp: float
    t_rel: float
    polygon: np.ndarray
    box: tuple[float, float, float, float]

    def to_dict(self) -> dict:
        return {
            "text": self.text,
            "confidence": round(float(self.confidence), 4),
            "stamp": self.stamp,
            "t_rel": self.t_rel,
            "polygon": np.round(self.polygon, 1).tolist(),
            "box": [round(float(v), 1) for v in self.box],
        }


def is_latin(text: str) -> bool:
    """True when every character is a Latin letter (accents allowed), a digit, a space or
    punctuation/symbol of the Latin-1 range."""
    for c in text:
        if c.isspace() or c.isdigit() or ord(c) < 0x250 and not c.isalpha():
            continue
        if not (c.isalpha() and unicodedata.name(c, "").startswith("LATIN")):
            return False
    return True


#: ``known(polygon) -> (text, confidence) | None`` (see :meth:`TextRecognizer.read`)
Known = Callable[[np.ndarray], "tuple[str, float] | None"]


def polygon_box(polygon: np.ndarray) -> tuple[float, float, float, float]:
    p = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    return (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max()))


class TextRecognizer(ABC):
    """Base: the confidence filter and the time bookkeeping; engines implement ``_read_lines``."""

    name = "base"

    def __init__(self, *, min_confidence: float = 0.6, script: str = "any"):
        if not 0.0 <= min_confidence <= 1.0:
            raise MapweaveError(f"min_confidence must be in [0, 1], got {min_confidence}")
        if script not in SCRIPTS:
            raise MapweaveError(f"script must be one of {SCRIPTS}, got {script!r}")
        self.min_confidence = float(min_confidence)
        self.script = script
        self.recording_start: float | None = None

    def read(
        self,
        image: np.ndarray,
        *,
        stamp: float = 0.0,
        start: float | None = None,
        known: Known | None = None,
    ) -> list[TextRecord]:
        """Text lines read in ``image`` (RGB or grey) above the confidence threshold.

        ``known(polygon)``: for a line the text detector found, a reading already made
        elsewhere, ``(text, confidence)``, which is used instead of recognising the line, or
        None (recognise it). Only engines that detect and recognise apart (rapidocr) ask; the
        others recognise every line."""
        img = check_image(image)
        if start is None:
            if self.recording_start is None:
                self.recording_start = float(stamp)
            start = self.recording_start
        out = []
        lines = self._read_lines(img) if known is None else self._read_lines(img, known)
        for text, conf, poly in lines:
            text = text.strip()
            if not text or conf < self.min_confidence:
                continue
            if self.script == "latin" and not is_latin(text):
                log.debug("%s: dropped non-Latin line %r (%.2f)", self.name, text, conf)
                continue
            poly = np.asarray(poly, dtype=np.float32).reshape(4, 2)
            out.append(
                TextRecord(
                    text, float(conf), float(stamp), float(stamp - start), poly, polygon_box(poly)
                )
            )
        log.debug("%s read %d lines", self.name, len(out))
        return out

    @abstractmethod
    def _read_lines(
        self, image: np.ndarray, known: Known | None = None
    ) -> list[tuple[str, float, np.ndarray]]:
        """(text, confidence in [0, 1], (4, 2) polygon) for every line the engine found."""


class RapidOcrRecognizer(TextRecognizer):
    """rapidocr with its bundled ONNX models, no downloads, ``threads`` onnxruntime threads.

    The text detector resizes an image so that its short side is at least ``det_min_side``
    pixels (rapidocr's default 736: small images are upsampled, which helps small text and
    costs time roughly in proportion to the resized area).
    """

    name = "rapidocr"

    def __init__(
        self,
        *,
        min_confidence: float = 0.6,
        script: str = "any",
        box_threshold: float = 0.5,
        threads: int = 2,
        use_angle_cls: bool = True,
        det_min_side: int = 736,
    ):
        super().__init__(min_confidence=min_confidence, script=script)
        try:
            import rapidocr
        except ImportError as e:
            raise MapweaveError(
                "the rapidocr engine needs the rapidocr package (pip install rapidocr)"
            ) from e
        model_dir = Path(rapidocr.__file__).parent / "models"
        params = {
            "Global.log_level": "error",
            "Global.text_score": 0.0,
            "Global.use_cls": bool(use_angle_cls),
            "Global.model_root_dir": str(model_dir),
            "Det.box_thresh": float(box_threshold),
            "Det.limit_type": "min",
            "Det.limit_side_len": int(det_min_side),
            "EngineConfig.onnxruntime.intra_op_num_threads": int(threads),
            "EngineConfig.onnxruntime.inter_op_num_threads": 1,
        }
        for stage, fname in RAPIDOCR_MODELS.items():
            path = model_dir / fname
            if not path.is_file():
                raise MapweaveError(
                    f"{path}: rapidocr's bundled {stage} model is missing; this "
                    "rapidocr build does not ship it (mapweave never downloads)"
                )
            params[f"{stage}.model_path"] = str(path)
        self._engine = rapidocr.RapidOCR(params=params)
        self.use_cls = bool(use_angle_cls)
        self.recognised = 0  # lines recognised / readings reused (detect_then_recognise)
        self.reused = 0
        # rapidocr loads its models on first use; load them now so the first read is not slower
        # than the others (private loaders: skipped if a future rapidocr renames them)
        for loader in ("_load_det_model", "_load_cls_model", "_load_rec_model"):
            getattr(self._engine, loader, lambda: None)()

    def _read_lines(self, image, known=None):
        import cv2

        bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if image.ndim == 2 else cv2.COLOR_RGB2BGR)
        if known is not None:
            return self._detect_then_recognise(bgr, known)
        # flags always explicit: rapidocr keeps the last call's flags as its defaults
        res = self._engine(bgr, use_det=True, use_cls=self.use_cls, use_rec=True)
        if getattr(res, "txts", None) is None or getattr(res, "boxes", None) is None:
            return []
        return [
            (t, float(s), np.asarray(b))
            for t, s, b in zip(res.txts, res.scores, res.boxes, strict=True)
        ]

    def _detect_then_recognise(self, bgr, known):
        """Text detection on the whole image, then recognition of each proposal that
        ``known`` has no reading for (cut out as rapidocr cuts it: the rotated box)."""
        from rapidocr.utils.process_img import get_rotate_crop_image

        det = self._engine(bgr, use_det=True, use_cls=False, use_rec=False)
        if getattr(det, "boxes", None) is None:
            return []
        out = []
        for box in det.boxes:
            poly = np.asarray(box, dtype=np.float32).reshape(4, 2)
            reading = known(poly)
            if reading is None:
                crop = get_rotate_crop_image(bgr, poly.copy())
                rec = self._engine(crop, use_det=False, use_cls=self.use_cls, use_rec=True)
                if getattr(rec, "txts", None) is None or not len(rec.txts):
                    continue
                reading = (rec.txts[0], float(rec.scores[0]))
                self.recognised += 1
            else:
                self.reused += 1
            out.append((reading[0], float(reading[1]), poly))
        return out


class TesseractRecognizer(TextRecognizer):
    """Tesseract through pytesseract: words grouped into lines; confidence = mean word conf/100."""

    name = "tesseract"

    def __init__(
        self, *, min_confidence: float = 0.6, script: str = "any", lang: str = "eng", psm: int = 11
    ):
        super().__init__(min_confidence=min_confidence, script=script)
        try:
            import pytesseract
        except ImportError as e:
            raise MapweaveError(
                "the tesseract engine needs pytesseract and the tesseract "
                "binary (pip install pytesseract; apt install tesseract-ocr)"
            ) from e
        try:
            pytesseract.get_tesseract_version()
        except pytesseract.TesseractNotFoundError as e:
            raise MapweaveError(
                "the tesseract engine needs the tesseract binary on PATH "
                "(apt install tesseract-ocr)"
            ) from e
        self._tess = pytesseract
        self.lang = lang
        self.config = f"--psm {int(psm)}"

    def _read_lines(self, image, known=None):
        d = self._tess.image_to_data(
            image, lang=self.lang, config=self.config, output_type=self._tess.Output.DICT
        )
        lines: dict[tuple, list[int]] = {}
        for i, word in enumerate(d["text"]):
            if word.strip() and float(d["conf"][i]) >= 0:
                key = (d["block_num"][i], d["par_num"][i], d["line_num"][i])
                lines.setdefault(key, []).append(i)
        out = []
        for idx in lines.values():
            x0 = min(d["left"][i] for i in idx)
            y0 = min(d["top"][i] for i in idx)
            x1 = max(d["left"][i] + d["width"][i] for i in idx)
            y1 = max(d["top"][i] + d["height"][i] for i in idx)
            conf = float(np.mean([float(d["conf"][i]) for i in idx])) / 100.0
            poly = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float32)
            out.append((" ".join(d["text"][i] for i in idx), conf, poly))
        return out


ENGINES = {"rapidocr": RapidOcrRecognizer, "tesseract": TesseractRecognizer}


def make_recognizer(engine: str = "rapidocr", **kwargs) -> TextRecognizer:
    """The recogniser for ``engine`` (one of :data:`ENGINES`) built with ``kwargs``."""
    if engine not in ENGINES:
        raise MapweaveError(f"unknown OCR engine {engine!r}; expected one of {sorted(ENGINES)}")
    return ENGINES[engine](**kwargs)


def recognizer_from_config(cfg) -> TextRecognizer:
    """From a :class:`mapweave.config.OcrConfig`."""
    if cfg.engine == "tesseract":
        return TesseractRecognizer(
            min_confidence=cfg.min_confidence, script=cfg.script, lang=cfg.tesseract_lang
        )
    return RapidOcrRecognizer(
        min_confidence=cfg.min_confidence,
        script=cfg.script,
        box_threshold=cfg.box_threshold,
        threads=cfg.threads,
        det_min_side=cfg.det_min_side,
    )
