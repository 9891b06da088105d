"""OCR: rapidocr with its bundled models (no network), the record fields, the confidence filter,
the optional Tesseract engine, and the real sign photos (loosely: the obvious words are found)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from conftest import shared_path
from mapweave.config import OcrConfig
from mapweave.errors import MapweaveError
from mapweave.perception.descriptor import normalize_text
from mapweave.perception.ocr import (
    RapidOcrRecognizer,
    TextRecognizer,
    make_recognizer,
    recognizer_from_config,
)


class _NoNetwork(RuntimeError):
    pass


def _refuse(*args, **kwargs):
    raise _NoNetwork("network access attempted")


@pytest.fixture(scope="module")
def offline():
    """Any socket connection or rapidocr download while active fails the test."""
    from rapidocr.utils.download_file import DownloadFile

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(socket.socket, "connect", _refuse)
        mp.setattr(socket, "create_connection", _refuse)
        mp.setattr(DownloadFile, "run", classmethod(lambda cls, *a, **k: _refuse()))
        yield


@pytest.fixture(scope="module")
def ocr(offline) -> RapidOcrRecognizer:
    """One engine per module, built offline. Its detector works at a short side of 320 px
    (default 736) so the small rendered test images are not upsampled 4x: ~5x faster."""
    return RapidOcrRecognizer(min_confidence=0.5, det_min_side=320)


@pytest.fixture(scope="module")
def ocr_default(offline) -> RapidOcrRecognizer:
    """The engine as configured by default, for the real photos."""
    return recognizer_from_config(OcrConfig(min_confidence=0.5))


def _sign(text: str, scale: float = 1.6, fg=20, bg=235) -> np.ndarray:
    import cv2

    img = np.full((160, 520, 3), bg, np.uint8)
    cv2.putText(img, text, (20, 100), cv2.FONT_HERSHEY_SIMPLEX, scale, (fg, fg, fg), 4, cv2.LINE_AA)
    return img


def test_reads_a_rendered_sign_offline_with_all_record_fields(ocr):
    recs = ocr.read(_sign("ROOM B-214"), stamp=105.0, start=100.0)
    assert len(recs) == 1
    r = recs[0]
    assert normalize_text(r.text) == normalize_text("ROOM B-214")
    assert 0.5 <= r.confidence <= 1.0
    assert r.stamp == 105.0 and r.t_rel == pytest.approx(5.0)
    assert r.polygon.shape == (4, 2)
    x0, y0, x1, y1 = r.box
    # the text is drawn from x = 20 with its baseline at y = 100 (cap height ~ 45 px)
    assert 0 <= x0 < 40 and 40 < y0 < 70 and 250 < x1 < 520 and 95 < y1 < 130
    assert r.to_dict()["box"] == [round(v, 1) for v in r.box]


class _ScriptedEngine(TextRecognizer):
    """An engine returning fixed lines, to check the base class's filtering exactly."""

    name = "scripted"

    def _read_lines(self, image):
        quad = np.array([[10, 20], [50, 22], [49, 40], [9, 38]], np.float32)
        return [("EXIT", 0.9, quad), ("  ", 0.99, quad), ("EXlT", 0.55, quad), ("E", 0.3, quad)]


def test_confidence_threshold_and_box_from_polygon():
    recs = _ScriptedEngine(min_confidence=0.6).read(np.zeros((60, 60), np.uint8), stamp=3.0)
    assert [(r.text, r.confidence) for r in recs] == [("EXIT", 0.9)]  # blank text dropped too
    assert recs[0].box == (9.0, 20.0, 50.0, 40.0)
    assert len(_ScriptedEngine(min_confidence=0.5).read(np.zeros((60, 60), np.uint8))) == 2


def test_time_since_start_defaults_to_the_first_stamp_seen():
    rec = _ScriptedEngine()
    rec.read(np.zeros((8, 8), np.uint8), stamp=50.0)
    assert rec.recording_start == 50.0
    assert [r.t_rel for r in rec.read(np.zeros((8, 8), np.uint8), stamp=52.5)] == [2.5]
    assert rec.read(np.zeros((8, 8), np.uint8), stamp=52.5, start=52.0)[0].t_rel == 0.5


def test_real_engine_applies_its_threshold(ocr):
    recs = ocr.read(_sign("PLATFORM 9"))
    assert recs and all(r.confidence >= ocr.min_confidence for r in recs)


def test_a_blank_image_gives_no_text(ocr):
    assert ocr.read(np.full((200, 300, 3), 128, np.uint8)) == []


def test_engine_choice_and_errors(ocr_default):
    assert isinstance(ocr_default, RapidOcrRecognizer)
    with pytest.raises(MapweaveError, match="unknown OCR engine"):
        make_recognizer("easyocr")
    with pytest.raises(MapweaveError, match="min_confidence"):
        RapidOcrRecognizer(min_confidence=2.0)
    assert issubclass(RapidOcrRecognizer, TextRecognizer)


def test_tesseract_is_optional_with_a_clear_error():
    import shutil

    try:
        import pytesseract  # noqa: F401

        have = shutil.which("tesseract") is not None
    except ImportError:
        have = False
    if have:
        pytest.skip("tesseract is installed here; the missing-engine error cannot be shown")
    with pytest.raises(MapweaveError, match="tesseract"):
        make_recognizer("tesseract")


SIGN_WORDS = {  # words a person reads at a glance in each photo (looked at by eye)
    "demo_text_det.jpg": ["OCTAVIA", "HILL", "SOCIAL", "REFORMER", "ARMY", "CADETS"],
    "demo_text_ocr.jpg": ["ROUND", "SALE", "OCBC"],
    "french.jpg": ["LOUVRE", "PALAIS", "MUSEE", "DECORATIFS", "THEATRE"],
}


@pytest.mark.realdata
@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SIGN_WORDS))
def test_obvious_words_of_real_sign_photos_are_read(ocr_default, name):
    import cv2

    path = shared_path("text_photos", "signs", name)
    img = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    found = normalize_text(" ".join(r.text for r in ocr_default.read(img)))
    missing = [w for w in SIGN_WORDS[name] if normalize_text(w) not in found]
    assert not missing, f"{name}: not read: {missing}"
