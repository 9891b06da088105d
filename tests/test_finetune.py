"""train-seg --init: ONNX weights back into torch (round trip), fine-tuning a shipped model on
the real SemanticKITTI sample's labels, and the inputs it refuses."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is not installed")
ort = pytest.importorskip("onnxruntime")

from mapweave.cli import main  # noqa: E402
from mapweave.learning.export import export_model, load_onnx_weights  # noqa: E402
from mapweave.learning.model import RangeSegNet  # noqa: E402
from mapweave.perception.point_segmenter import PointSegmenter, shipped_model  # noqa: E402
from mapweave.perception.range_projection import ProjectionSpec  # noqa: E402

SEQ = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "semantickitti"
SEQ = SEQ / "sequences" / "00"
needs_kitti = pytest.mark.skipif(not SEQ.is_dir(), reason="../shared/data absent")


def _eval(model, x):
    with torch.no_grad():
        return torch.softmax(model(torch.from_numpy(x)), 1).numpy()


def test_onnx_weights_round_trip(tmp_path):
    torch.manual_seed(0)
    model = RangeSegNet(5, width=4)
    with torch.no_grad():  # batch norms that are not the identity
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    model.eval()
    out = tmp_path / "m.onnx"
    spec = ProjectionSpec(rows=16, cols=64)
    meta = export_model(model, out, spec, labelset="garage8", class_ids=[0, 1, 2, 3, 4],
                        class_names=list("abcde"), training={"command": "test"})  # fmt: skip
    back = load_onnx_weights(out, json.loads(meta.read_text()))
    x = np.random.default_rng(1).normal(size=(2, 6, 16, 64)).astype(np.float32)
    np.testing.assert_allclose(_eval(back, x), _eval(model, x), atol=1e-5)
    # exported again, the loaded model gives the same ONNX output
    again = tmp_path / "again.onnx"
    export_model(back, again, spec, labelset="garage8", class_ids=[0, 1, 2, 3, 4],
                 class_names=list("abcde"), training={"command": "test"})  # fmt: skip
    a = ort.InferenceSession(str(out)).run(["probs"], {"input": x})[0]
    b = ort.InferenceSession(str(again)).run(["probs"], {"input": x})[0]
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert json.loads(meta.read_text())["sensor"]["rows"] == 16


def test_shipped_model_loads_into_torch():
    path = shipped_model("urban")
    model = load_onnx_weights(path, json.loads(path.with_suffix(".json").read_text()))
    x = np.random.default_rng(2).normal(size=(1, 6, 16, 1024)).astype(np.float32)
    ref = ort.InferenceSession(str(path)).run(["probs"], {"input": x})[0]
    np.testing.assert_allclose(_eval(model, x), ref, atol=1e-5)


def _miou(seg: PointSegmenter) -> float:
    """mIoU over the nine classes of the sample's three scans against their real labels."""
    from mapweave.eval.kitti_labels import score_classes, to_cityscapes
    from mapweave.io.kitti import KittiSequenceReader

    reader = KittiSequenceReader(SEQ)
    scans = [reader[i] for i in range(len(reader))]
    truth = np.concatenate([to_cityscapes(s.labels, "raw") for s in scans])
    pred = np.concatenate([seg.predict(s.points, s.intensity) for s in scans])
    return score_classes(truth, pred).miou


@needs_kitti
def test_fine_tune_a_shipped_model_on_real_labels(tmp_path, capsys):
    """`train-seg SEQ --init urban` on the real sample (SemanticKITTI raw ids, converted to the
    model's cityscapes19): the sequence folder alone trains and validates, the result keeps
    the init model's projection and classes and scores a higher mIoU on them than the init."""
    out = tmp_path / "ft.onnx"
    argv = ["train-seg", str(SEQ), "--init", "urban", "--labelset", "semantickitti",
            "--epochs", "8", "--batch-size", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    meta = json.loads(out.with_suffix(".json").read_text())
    init = json.loads(shipped_model("urban").with_suffix(".json").read_text())
    assert meta["labelset"] == "cityscapes19" and meta["class_ids"] == init["class_ids"]
    assert meta["input"]["projection"] == init["input"]["projection"]
    assert meta["training"]["init"] == "urban" and meta["training"]["val_is_train"]
    assert "--init urban" in meta["training"]["command"]
    before = _miou(PointSegmenter("urban", threads=1))
    after = _miou(PointSegmenter(out, threads=1))
    print(f"mIoU (9 classes) on the 3 real scans: urban {before:.3f}, fine-tuned {after:.3f}")
    assert after > before + 0.03


def test_init_input_errors(tmp_path, capsys):
    from test_learning import write_fake

    root = str(write_fake(tmp_path / "ds", n_seq=2, frames=1))  # garage8 labels
    out = str(tmp_path / "m.onnx")
    assert main(["train-seg", root, "--out", out, "--init", "urban"]) == 2
    err = capsys.readouterr().err
    assert "'garage8' is not the model's 'cityscapes19'" in err
    assert main(["train-seg", root, "--out", out, "--init", "garage", "--rows", "64"]) == 2
    assert "--rows: the --init model fixes" in capsys.readouterr().err
    assert main(["train-seg", root, "--out", out, "--init", str(tmp_path / "x.onnx")]) == 2
    assert "no such model" in capsys.readouterr().err
    # a model file of another architecture
    src = shipped_model("garage")
    bad = tmp_path / "bad.onnx"
    shutil.copy(src, bad)
    meta = json.loads(src.with_suffix(".json").read_text())
    meta["architecture"] = "PointNet(width=8)"
    bad.with_suffix(".json").write_text(json.dumps(meta))
    assert main(["train-seg", root, "--out", out, "--init", str(bad)]) == 2
    assert "is not a RangeSegNet" in capsys.readouterr().err


def _sim_dataset(root: Path, lidar: str) -> Path:
    """Two sequences of two labelled sweeps of a simulator preset (cityscapes19 labels)."""
    from mapweave.io.semantickitti import export_semantickitti
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    world = build_scene("urban-canyon", 23).world
    model, rng = lidar_model(lidar), np.random.default_rng(0)
    for s in range(2):
        T = np.eye(4)
        T[:3, 3] = (-20.0 + 4 * s, 0.0, 1.8)
        sw = [simulate_sweep(world, model, lambda t, T=T: np.repeat(T[None], len(t), 0), 0.1 * k, k,
                             rng) for k in range(2)]  # fmt: skip
        export_semantickitti(root / "sequences" / f"{s:02d}", [w["points"] for w in sw],
                             [w["intensity"] for w in sw], np.repeat(np.eye(4)[None], 2, 0),
                             [w["labels"] for w in sw], np.arange(2) * 0.1,
                             labelset="cityscapes19")  # fmt: skip
    return root


@pytest.mark.parametrize("lidar", ["hdl64", "mid360"])
def test_sensor_projection_from_the_data(tmp_path, lidar, capsys):
    """--sensor-projection: the rows and field of view of the simulator preset the data came
    from (its beam table: ground truth), a livox pattern's density-sized image, both recorded
    as the model's sensor, which the model pick then matches."""
    from mapweave.perception.point_segmenter import model_sensor
    from mapweave.perception.sensor_geometry import estimate_geometry
    from mapweave.sim.lidar import lidar_model

    root = _sim_dataset(tmp_path / "ds", lidar)
    out = tmp_path / "m.onnx"
    argv = ["train-seg", str(root), "--out", str(out), "--sensor-projection", "--epochs", "1",
            "--width", "4", "--cols", "256", "--val", "01"]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    meta = json.loads(out.with_suffix(".json").read_text())
    proj, sensor = meta["input"]["projection"], model_sensor(meta)
    m = lidar_model(lidar)
    if lidar == "hdl64":
        assert sensor.pattern == "spinning" and proj["rows"] == len(m.elevations_deg)
        assert abs(proj["fov_up_deg"] - max(m.elevations_deg)) < 0.5
        assert abs(proj["fov_down_deg"] - min(m.elevations_deg)) < 0.5
    else:
        assert sensor.pattern == "livox" and proj["rows"] % 2 == 0 and proj["cols"] == 256
        assert m.fov_deg[0] - 0.5 < proj["fov_down_deg"] and proj["fov_up_deg"] < m.fov_deg[1] + 0.5
    assert "--rows" in meta["training"]["command"]  # the resolved projection, spelled out
    pts = np.fromfile(root / "sequences" / "00" / "velodyne" / "000000.bin", np.float32)
    assert estimate_geometry(pts.reshape(-1, 4)[:, :3]).mismatch(sensor) is None
    argv[3] = str(tmp_path / "m2.onnx")
    assert main([*argv, "--rows", "32"]) == 2
    assert "--rows: --sensor-projection takes them from the data" in capsys.readouterr().err
