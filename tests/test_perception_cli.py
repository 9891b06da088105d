"""``mapweave perceive`` end to end on small images written here."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.perception.descriptor import normalize_text


def _write(path, rgb):
    import cv2

    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def _sign_with_marker():
    import cv2

    img = np.full((240, 480, 3), 235, np.uint8)
    cv2.putText(
        img, "EXIT 12", (150, 90), cv2.FONT_HERSHEY_SIMPLEX, 1.6, (20, 20, 20), 4, cv2.LINE_AA
    )
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img[130:210, 20:100] = cv2.aruco.generateImageMarker(d, 5, 80)[:, :, None]
    return img


def test_perceive_json_reports_text_markers_and_timings(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MAPWEAVE__LANDMARKS__OCR__DET_MIN_SIDE", "320")  # no 3x upsampling
    img = _write(tmp_path / "sign.png", _sign_with_marker())
    assert main(["perceive", str(img), "--json", "--fiducials", "DICT_4X4_50"]) == 0
    [res] = json.loads(capsys.readouterr().out)
    assert (res["width"], res["height"]) == (480, 240)
    assert any(normalize_text(t["text"]) == normalize_text("EXIT 12") for t in res["texts"])
    [marker] = res["detections"]
    assert marker["class"] == "4x450:5" and marker["box"][0] == pytest.approx(19.5, abs=1)
    assert set(res["timings_s"]) == {"preprocess", "ocr", "fiducials", "total"}


def test_perceive_table_with_a_user_onnx_detector(tmp_path, capsys):
    from test_perception_detection import CANDIDATES, const_model

    model = const_model(tmp_path / "m.onnx", CANDIDATES.T[None].copy())
    (tmp_path / "names.txt").write_text("sign\ncar\n")
    img = _write(tmp_path / "blank.png", np.zeros((240, 320, 3), np.uint8))
    rc = main(
        [
            "perceive",
            str(img),
            "--no-ocr",
            "--no-preprocess",
            "--detector",
            str(model),
            "--classes",
            str(tmp_path / "names.txt"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "detector" in out and out.count("car") == 2 and out.count("sign") == 1


def test_perceive_errors_are_clean(tmp_path, capsys):
    assert main(["perceive", str(tmp_path / "none.png"), "--no-ocr"]) == 2
    assert "image file not found" in capsys.readouterr().err
    (tmp_path / "x.png").write_bytes(b"junk")
    assert main(["perceive", str(tmp_path / "x.png"), "--no-ocr"]) == 2
    assert main(["perceive", str(tmp_path / "x.png"), "--engine", "easyocr"]) == 2
    assert "engine" in capsys.readouterr().err
