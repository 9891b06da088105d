"""PointSegmenter (onnxruntime only): shipped models, held-out simulator mIoU, bad inputs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mapweave.config import MapweaveConfig
from mapweave.errors import ConfigError, InputError
from mapweave.perception.point_segmenter import (
    LabelPointSource,
    PointSegmenter,
    point_source_from_config,
    shipped_model,
)
from mapweave.types import Scan


def test_inference_imports_without_torch():
    code = (
        "import sys; sys.modules['torch'] = None\n"  # any 'import torch' now fails
        "import numpy as np\n"
        "from mapweave.perception.point_segmenter import PointSegmenter\n"
        "s = PointSegmenter('garage', threads=1)\n"
        "p = s.probabilities(np.array([[4, 1, -1], [-3, 2, 0.5]], np.float32))\n"
        "assert p.shape == (2, 7) and abs(p.sum() - 2) < 1e-4\n"
        "print('ok', s.num_classes)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok 7"


@pytest.mark.parametrize("name,n", [("garage", 7), ("urban", 19)])
def test_shipped_models_have_metadata(name, n):
    path = shipped_model(name)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert path.stat().st_size < 5e6 and len(meta["class_ids"]) == n
    assert meta["training"]["command"].startswith("mapweave train-seg")
    assert meta["input"]["projection"]["rows"] == 16


def test_garage_model_on_held_out_sequence():
    """A garage seed never used in training (1-4) or validation (5); labels from the
    simulator's ray caster (ground truth the model did not produce)."""
    from mapweave.eval.segmentation import evaluate
    from mapweave.learning.dataset import IGNORE, to_training
    from mapweave.learning.simdata import simulate_sequence

    seg = PointSegmenter("garage", threads=2)
    d = simulate_sequence("garage", 23, 1, duration=6.0, stride=6)
    gts, preds = [], []
    for pts, inten, lab in zip(d["points"], d["intensity"], d["labels"], strict=True):
        p = seg.probabilities(pts, inten)
        np.testing.assert_allclose(p.sum(1), 1, atol=1e-4)
        preds.append(p.argmax(1))
        t = to_training(lab, seg.labelset)
        gts.append(np.where(t == IGNORE, 7, t))
    res = evaluate(np.concatenate(gts), np.concatenate(preds), 8, ignore=[7])
    assert res.miou > 0.7, res.per_class()


def test_not_onnx_is_input_error(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"this is not a protobuf")
    shutil.copy(shipped_model("garage").with_suffix(".json"), bad.with_suffix(".json"))
    with pytest.raises(InputError, match="not a loadable ONNX model") as e:
        PointSegmenter(bad)
    assert e.value.path == bad


def test_missing_or_wrong_metadata(tmp_path):
    m = tmp_path / "m.onnx"
    shutil.copy(shipped_model("garage"), m)
    with pytest.raises(InputError, match="no metadata"):
        PointSegmenter(m)
    m.with_suffix(".json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(InputError, match="format"):
        PointSegmenter(m)
    meta = json.loads(shipped_model("garage").with_suffix(".json").read_text())
    meta["class_ids"] = meta["class_ids"][:5]  # 5 named, the network gives 7
    m.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="outputs 7 classes"):
        PointSegmenter(m)
    with pytest.raises(InputError, match="not found"):
        PointSegmenter(tmp_path / "absent.onnx")


def test_label_map_mismatch():
    with pytest.raises(InputError, match="does not match"):
        PointSegmenter("garage", labelset="cityscapes19")
    assert PointSegmenter("garage", labelset="garage8").num_classes == 7


def test_bad_points():
    seg = PointSegmenter("garage", threads=1)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        seg.probabilities(np.zeros((5, 2)))
    assert seg.probabilities(np.zeros((0, 3), np.float32)).shape == (0, 7)


def test_point_sources():
    cfg = MapweaveConfig()
    assert point_source_from_config(cfg) is None
    cfg.point_segmentation.source = "onnx"
    cfg.point_segmentation.model = "garage"  # 'auto' needs the pipeline's scans
    src = point_source_from_config(cfg)
    scan = Scan(0.0, np.array([[3, 0, -1], [0, 5, 1]], np.float32), intensity=np.ones(2))
    assert src.probabilities(scan).shape == (2, 7) and src.class_ids == list(range(7))
    cfg.point_segmentation.source = "nope"
    with pytest.raises(ConfigError, match="unknown source"):
        point_source_from_config(cfg)
    lab = LabelPointSource([0, 1, 2], confidence=0.8)
    p = lab.probabilities(Scan(0.0, np.zeros((3, 3)), labels=np.array([2, 0, 9])))
    np.testing.assert_allclose(p, [[0.1, 0.1, 0.8], [0.8, 0.1, 0.1], [1 / 3] * 3], atol=1e-6)
