"""learning/ with torch: ONNX export equals the torch model; train-seg end to end (tiny)."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is not installed")
ort = pytest.importorskip("onnxruntime")

from mapweave.learning.export import export_model  # noqa: E402
from mapweave.learning.model import RangeSegNet  # noqa: E402
from mapweave.perception.range_projection import ProjectionSpec  # noqa: E402


def test_onnx_matches_torch(tmp_path):
    torch.manual_seed(0)
    spec = ProjectionSpec(rows=16, cols=128)
    model = RangeSegNet(5, width=4)
    with torch.no_grad():  # non-trivial batch-norm statistics
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    model.eval()
    out = tmp_path / "m.onnx"
    meta = export_model(
        model,
        out,
        spec,
        labelset="garage8",
        class_ids=[0, 1, 2, 3, 4],
        class_names=list("abcde"),
        training={"command": "test"},
    )
    x = np.random.default_rng(1).normal(size=(2, 6, 16, 128)).astype(np.float32)
    with torch.no_grad():
        ref = torch.softmax(model(torch.from_numpy(x)), 1).numpy()
    got = ort.InferenceSession(str(out)).run(["probs"], {"input": x})[0]
    np.testing.assert_allclose(got, ref, atol=1e-5)
    m = json.loads(meta.read_text())
    assert m["format"] == "mapweave.segmodel" and m["input"]["projection"]["cols"] == 128


def test_train_seg_cli_tiny(tmp_path):
    from typer.testing import CliRunner

    from mapweave.cli import app
    from mapweave.perception.point_segmenter import PointSegmenter
    from test_learning import write_fake

    root = write_fake(tmp_path / "ds", n_seq=3, frames=4)
    out = tmp_path / "seg.onnx"
    res = CliRunner().invoke(
        app,
        [
            "train-seg",
            str(root),
            "--out",
            str(out),
            "--epochs",
            "2",
            "--width",
            "4",
            "--cols",
            "64",
            "--val",
            "02",
        ],
    )
    assert res.exit_code == 0, res.output
    meta = json.loads(out.with_suffix(".json").read_text())
    tr = meta["training"]
    assert tr["val_sequences"] == ["ds/02"] and tr["train_frames"] == 8
    assert len(tr["history"]) == 2 and 0 <= tr["val_miou"] <= 1
    seg = PointSegmenter(out)
    p = seg.probabilities(np.array([[5, 0, 0], [0, 5, -0.5]], np.float32))
    assert p.shape == (2, 7) and np.allclose(p.sum(1), 1, atol=1e-5)
