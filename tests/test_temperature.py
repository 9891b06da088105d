"""Temperature scaling, reliability and ECE (mapweave.perception.temperature), the shipped
models' calibration entries and the segmenters applying them (issue 16 item 4)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.perception.temperature import (
    apply_temperature,
    expected_calibration_error,
    fit_temperature,
    nll,
    reliability,
    temperature_of,
)


def _softmax(z):
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def test_temperature_keeps_argmax_and_one_is_identity():
    rng = np.random.default_rng(0)
    p = _softmax(rng.normal(0, 3, (500, 7))).astype(np.float32)
    assert apply_temperature(p, 1.0) is p
    for t in (0.3, 2.5):
        q = apply_temperature(p, t)
        np.testing.assert_array_equal(q.argmax(1), p.argmax(1))
        np.testing.assert_allclose(q.sum(1), 1.0, atol=1e-5)
    # T > 1 flattens, T < 1 sharpens the top class
    assert np.all(apply_temperature(p, 2.5).max(1) <= p.max(1) + 1e-6)
    assert np.all(apply_temperature(p, 0.3).max(1) >= p.max(1) - 1e-6)
    # softmax(log p / T) is softmax(logits / T) for a model that ends in a softmax
    z = rng.normal(0, 2, (50, 4))
    np.testing.assert_allclose(
        apply_temperature(_softmax(z).astype(np.float32), 1.7), _softmax(z / 1.7), atol=1e-5
    )


def test_zero_columns_stay_zero():
    p = np.array([[0.7, 0.3, 0.0], [0.2, 0.8, 0.0]], np.float32)
    q = apply_temperature(p, 3.0)
    assert np.all(q[:, 2] == 0)
    np.testing.assert_allclose(q.sum(1), 1.0, atol=1e-6)


@pytest.mark.parametrize("true_t", [0.5, 2.0])
def test_fit_recovers_the_temperature_labels_were_drawn_with(true_t):
    # labels drawn from softmax(z / T0): the model's softmax(z) is miscalibrated by exactly T0
    rng = np.random.default_rng(1)
    z = rng.normal(0, 2.5, (40_000, 6))
    truth = _softmax(z / true_t)
    y = (rng.random((len(z), 1)) > truth.cumsum(1)).sum(1)
    p = _softmax(z).astype(np.float32)
    t = fit_temperature(p, y)
    assert abs(t - true_t) / true_t < 0.08
    assert nll(p, y, t) < nll(p, y)
    assert expected_calibration_error(apply_temperature(p, t), y) < 0.02
    assert expected_calibration_error(p, y) > 0.04


def test_reliability_by_hand():
    # 4 samples: confidences 0.95, 0.95 (one right), 0.55, 0.55 (both right); 10 bins
    p = np.array([[0.95, 0.05], [0.95, 0.05], [0.55, 0.45], [0.45, 0.55]], np.float32)
    y = np.array([0, 1, 0, 1])
    r = reliability(p, y, bins=10)
    assert r.count[9] == 2 and r.count[5] == 2 and r.count.sum() == 4
    assert r.accuracy[9] == pytest.approx(0.5) and r.accuracy[5] == pytest.approx(1.0)
    # ECE = 2/4 * |0.5 - 0.95| + 2/4 * |1 - 0.55| = 0.45
    assert r.ece == pytest.approx(0.45, abs=1e-6)
    d = r.to_dict()
    assert d["accuracy"][0] is None and d["count"][9] == 2


def test_bad_inputs():
    with pytest.raises(InputError, match="labels"):
        reliability(np.full((3, 2), 0.5), np.array([0, 1, 2]))
    with pytest.raises(InputError, match="100"):
        fit_temperature(np.full((10, 2), 0.5), np.zeros(10, int))
    with pytest.raises(InputError, match="temperature"):
        apply_temperature(np.full((3, 2), 0.5), 0.0)
    assert temperature_of({}) == 1.0
    for bad in ({"temperature": "hot"}, {"temperature": -1}, {}, {"temperature": 1e3}):
        with pytest.raises(InputError, match="calibration.temperature"):
            temperature_of({"calibration": bad}, "m.json")


def _shipped():
    from importlib import resources

    folder = resources.files("mapweave") / "models"
    return sorted(
        p for p in (folder.iterdir()) if p.name.endswith(("_imageseg.json", "_rangenet.json"))
    )


def test_shipped_models_are_calibrated_on_worlds_they_never_saw():
    from mapweave.learning.seg_calibration import RESERVED_SEEDS, training_seeds

    paths = _shipped()
    assert paths
    for path in paths:
        meta = json.loads(path.read_text())
        cal = meta.get("calibration")
        assert cal is not None, f"{path.name} has no calibration"
        seeds = set(cal["world_seeds"])
        assert seeds and not seeds & training_seeds(meta), path.name
        assert not seeds & set(RESERVED_SEEDS), path.name
        assert 0.05 <= cal["temperature"] <= 20
        # the fit minimises the held-out NLL, so it never raises it
        assert cal["nll_after"] <= cal["nll_before"] + 1e-4, path.name
        assert cal["ece_after"] <= cal["ece_before"] + 0.01, path.name


def test_calibration_refuses_training_and_reserved_seeds():
    from mapweave.learning.seg_calibration import check_seeds

    meta = {"training": {"train_seeds": [1, 2], "val_seeds": [9]}}
    with pytest.raises(InputError, match="trained on"):
        check_seeds(meta, [2, 13])
    with pytest.raises(InputError, match="the tests"):
        check_seeds(meta, [13, 23])
    check_seeds(meta, [13, 14])


def test_image_segmenter_applies_the_metadata_temperature(tmp_path):
    from mapweave.perception.image_segmenter import OnnxImageSegmenter, shipped_image_model

    src = shipped_image_model("urban")
    img = np.random.default_rng(2).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    raw = OnnxImageSegmenter("urban", temperature=1.0, threads=1).segment(img)
    shutil.copy(src, tmp_path / "m.onnx")
    meta = json.loads(src.with_suffix(".json").read_text())
    meta["calibration"] = {"temperature": 2.0}
    (tmp_path / "m.json").write_text(json.dumps(meta))
    hot = OnnxImageSegmenter(tmp_path / "m.onnx", threads=1).segment(img)
    np.testing.assert_allclose(hot, apply_temperature(raw, 2.0, axis=2), atol=2e-4)
    meta["calibration"] = {"temperature": "x"}
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match=r"m\.json.*calibration\.temperature|calibration"):
        OnnxImageSegmenter(tmp_path / "m.onnx", threads=1)


def test_point_segmenter_applies_the_metadata_temperature(tmp_path):
    from mapweave.perception.point_segmenter import PointSegmenter, shipped_model

    src = shipped_model("urban")
    rng = np.random.default_rng(3)
    az, el = rng.uniform(-np.pi, np.pi, 3000), rng.uniform(-0.25, 0.25, 3000)
    r = rng.uniform(3, 30, 3000)
    pts = np.column_stack(
        [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]
    ).astype(np.float32)
    raw = PointSegmenter("urban", temperature=1.0, threads=1).probabilities(pts)
    shutil.copy(src, tmp_path / "m.onnx")
    meta = json.loads(src.with_suffix(".json").read_text())
    meta["calibration"] = {"temperature": 0.5}
    (tmp_path / "m.json").write_text(json.dumps(meta))
    sharp = PointSegmenter(tmp_path / "m.onnx", threads=1).probabilities(pts)
    np.testing.assert_allclose(sharp, apply_temperature(raw, 0.5, axis=1), atol=2e-4)
    np.testing.assert_array_equal(sharp.argmax(1), raw.argmax(1))


def test_report_section_shows_the_models_used():
    from mapweave.report.calibration_section import calibration_section

    html = calibration_section({"image": "urban", "lidar": "urban_mid360", "oracle": False})
    assert "Segmenter calibration" in html and "image:urban" in html
    assert "point:urban_mid360" in html and "data:image/png;base64," in html
    assert "point:garage" not in html
    assert calibration_section({"image": "labels", "lidar": "none", "oracle": True}) == ""


def test_soft_confusion_and_likelihood_by_hand():
    from mapweave.perception.temperature import confusion_likelihood, soft_confusion

    # a segmenter that calls every true class-0 sample "1" with 0.9, and class 1 "1" with 0.6
    p = np.array([[0.1, 0.9]] * 3 + [[0.4, 0.6]] * 2, np.float32)
    y = np.array([0, 0, 0, 1, 1])
    m = soft_confusion(p, y, prior=0.0)
    np.testing.assert_allclose(m, [[0.1, 0.9], [0.4, 0.6]], atol=1e-6)
    m1 = soft_confusion(p, y, prior=1.0)  # one uniform pseudo-sample per row
    np.testing.assert_allclose(m1[0], [(0.3 + 0.5) / 4, (2.7 + 0.5) / 4], atol=1e-6)
    # output "1 at 0.9": L(0) = 0.1*0.1 + 0.9*0.9 = 0.82, L(1) = 0.1*0.4 + 0.9*0.6 = 0.58
    lik = confusion_likelihood(np.array([[0.1, 0.9]], np.float32), m)
    np.testing.assert_allclose(lik, [[0.82 / 1.4, 0.58 / 1.4]], atol=1e-6)
    # the confident "1" now reads as class 0, which is what it meant on the held-out data
    assert lik.argmax() == 0


def test_point_segmenter_applies_the_metadata_confusion(tmp_path):
    from mapweave.perception.point_segmenter import PointSegmenter, shipped_model
    from mapweave.perception.temperature import confusion_likelihood

    src = shipped_model("urban")
    rng = np.random.default_rng(4)
    pts = rng.uniform(-20, 20, (2000, 3)).astype(np.float32)
    pts[:, 2] *= 0.1
    raw = PointSegmenter("urban", temperature=1.0, threads=1).probabilities(pts)
    C = raw.shape[1]
    m = rng.random((C, C))
    m /= m.sum(1, keepdims=True)
    shutil.copy(src, tmp_path / "m.onnx")
    meta = json.loads(src.with_suffix(".json").read_text())
    meta["calibration"] = {"temperature": 1.0, "confusion": m.tolist()}
    (tmp_path / "m.json").write_text(json.dumps(meta))
    got = PointSegmenter(tmp_path / "m.onnx", threads=1).probabilities(pts)
    np.testing.assert_allclose(got, confusion_likelihood(raw, m), atol=2e-5)
    meta["calibration"]["confusion"] = m[:3].tolist()
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="calibration.confusion"):
        PointSegmenter(tmp_path / "m.onnx", threads=1)
