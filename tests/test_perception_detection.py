"""Object detection: YOLO output decoding, letterbox, class-wise NMS, names files, fiducials.

The ONNX models here are built in the test with the ``onnx`` helper API: they output a fixed
tensor (plus 0 x the input, so the graph depends on it), whose decoded boxes are computed by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError, MapweaveError
from mapweave.perception.detection import (
    OnnxYoloDetector,
    decode_yolo,
    letterbox,
    load_class_names,
    make_detector,
    nms,
)

NAMES = ["sign", "car"]
# candidates in model pixels (640 x 640 input): cx, cy, w, h, score(sign), score(car)
CANDIDATES = np.array(
    [
        [200, 280, 100, 60, 0.90, 0.10],  # A: sign -> kept
        [205, 282, 100, 60, 0.80, 0.05],  # B: sign overlapping A (IoU 0.85) -> suppressed
        [205, 282, 100, 60, 0.02, 0.70],  # C: a car at B's place -> kept (class-wise NMS)
        [500, 400, 80, 80, 0.30, 0.20],  # D: below the 0.5 threshold -> dropped
        [600, 600, 100, 100, 0.00, 0.95],  # E: car partly outside the image -> clipped
        [0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0],
    ],
    dtype=np.float32,
)
# the image is 320 x 240: scale 2, the 640 x 480 resize is padded by 80 rows top and bottom
EXPECTED = [  # (class, score, box in image pixels) sorted by score
    ("car", 0.95, (275.0, 235.0, 320.0, 240.0)),
    ("sign", 0.90, (75.0, 85.0, 125.0, 115.0)),
    ("car", 0.70, (77.5, 86.0, 127.5, 116.0)),
]


def const_model(path, output: np.ndarray, input_shape=(1, 3, 640, 640)):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    nodes = [
        helper.make_node("Constant", [], ["c"], value=numpy_helper.from_array(output, "c")),
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node(
            "Constant", [], ["zero"], value=numpy_helper.from_array(np.float32(0.0), "zero")
        ),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["c", "z"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "const_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, list(input_shape))],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _check(dets):
    assert len(dets) == len(EXPECTED)
    for d, (name, score, box) in zip(dets, EXPECTED, strict=True):
        assert d.class_name == name and d.class_id == NAMES.index(name)
        assert d.score == pytest.approx(score, abs=1e-6)
        np.testing.assert_allclose(d.box, box, atol=1e-4)


def test_yolov8_layout_decoded_against_hand_computed_boxes(tmp_path):
    model = const_model(tmp_path / "v8.onnx", CANDIDATES.T[None].copy())  # (1, 4 + nc, N)
    det = OnnxYoloDetector(model, NAMES, min_score=0.5, nms_iou=0.45)
    _check(det.detect(np.zeros((240, 320, 3), np.uint8)))


def test_yolov5_layout_multiplies_objectness(tmp_path):
    obj = np.array([1, 1, 1, 1, 1, 1, 1, 1], np.float32)[:, None]
    rows = np.concatenate([CANDIDATES[:, :4], obj, CANDIDATES[:, 4:]], axis=1)
    rows = np.concatenate([rows, [[300, 300, 50, 50, 0.5, 0.9, 0.0]]]).astype(np.float32)
    model = const_model(tmp_path / "v5.onnx", rows[None])  # (1, N, 5 + nc)
    # the extra row scores 0.5 * 0.9 = 0.45 < 0.5: dropped, so the result is unchanged
    _check(
        OnnxYoloDetector(model, NAMES, min_score=0.5, layout="v5").detect(
            np.zeros((240, 320, 3), np.uint8)
        )
    )


def test_dynamic_input_uses_configured_size_and_grey_images(tmp_path):
    model = const_model(
        tmp_path / "dyn.onnx", CANDIDATES.T[None].copy(), input_shape=("batch", 3, "h", "w")
    )
    det = OnnxYoloDetector(model, NAMES, input_size=640)
    assert det.input_hw == (640, 640)
    _check(det.detect(np.zeros((240, 320), np.uint8)))


def test_letterbox_geometry():
    img = np.full((240, 320, 3), 200, np.uint8)
    out, scale, px, py = letterbox(img, (640, 640))
    assert out.shape == (640, 640, 3) and scale == 2.0 and (px, py) == (0.0, 80.0)
    assert (out[:80] == 114).all() and (out[80:560] == 200).all() and (out[560:] == 114).all()


def test_nms_hand_computed():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 5]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    # IoU(0,1) = 90/110 = 0.82 -> drop 1; IoU(0,3) = 50/100 = 0.5 -> kept at 0.55, not at 0.45
    assert nms(boxes, scores, 0.55).tolist() == [0, 2, 3]
    assert nms(boxes, scores, 0.45).tolist() == [0, 2]


def test_decode_rejects_shapes_that_fit_no_layout():
    with pytest.raises(InputError, match="neither"):
        decode_yolo(np.zeros((1, 9, 100)), num_classes=2)
    boxes, scores, ids = decode_yolo(CANDIDATES.T[None], num_classes=2)
    assert boxes.shape == (8, 4) and ids[0] == 0 and scores[4] == pytest.approx(0.95)


def test_class_names_files(tmp_path):
    (tmp_path / "n.txt").write_text("sign\n\ncar\n")
    (tmp_path / "a.yaml").write_text("names:\n  0: sign\n  1: car\n")
    (tmp_path / "b.yaml").write_text("[sign, car]\n")
    (tmp_path / "bad.yaml").write_text("names: 3\n")
    for f in ("n.txt", "a.yaml", "b.yaml"):
        assert load_class_names(tmp_path / f) == NAMES
    with pytest.raises(InputError, match="bad.yaml"):
        load_class_names(tmp_path / "bad.yaml")
    with pytest.raises(InputError, match="cannot read"):
        load_class_names(tmp_path / "missing.txt")


def test_model_and_class_count_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        OnnxYoloDetector(tmp_path / "none.onnx", NAMES)
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(InputError, match="cannot load"):
        OnnxYoloDetector(tmp_path / "junk.onnx", NAMES)
    model = const_model(tmp_path / "v8.onnx", CANDIDATES.T[None].copy())
    det = OnnxYoloDetector(model, ["a", "b", "c", "d"])  # wrong names file for this model
    with pytest.raises(InputError, match="class names"):
        det.detect(np.zeros((240, 320, 3), np.uint8))


def test_builtin_detector_is_a_documented_entry_point_not_a_fake():
    with pytest.raises(MapweaveError, match="not shipped"):
        make_detector("builtin:sim")
    with pytest.raises(MapweaveError, match="class names"):
        make_detector("model.onnx")
