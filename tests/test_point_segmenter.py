"""PointSegmenter (onnxruntime only): shipped models, held-out simulator mIoU, bad inputs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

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
    assert cfg.point_segmentation.source == "onnx"  # the default (issue 16): a model, 'auto'
    cfg.point_segmentation.source = "none"
    assert point_source_from_config(cfg) is None
    cfg.point_segmentation.source = "onnx"
    cfg.point_segmentation.model = "garage"  # 'auto' needs the pipeline's scans
    src = point_source_from_config(cfg)
    scan = Scan(0.0, np.array([[3, 0, -1], [0, 5, 1]], np.float32), intensity=np.ones(2))
    assert src.probabilities(scan).shape == (2, 7) and src.class_ids == list(range(7))
    times: dict[str, float] = {}
    c0 = time.process_time()
    same = src.probabilities(scan, times=times)
    spent = time.process_time() - c0
    np.testing.assert_array_equal(same, src.probabilities(scan))
    steps = {"sensor_geometry", "rows", "projection", "network", "backprojection"}
    assert set(times) == steps and all(v >= 0 for v in times.values())
    assert sum(times.values()) <= spent + 1e-3
    cfg.point_segmentation.source = "nope"
    with pytest.raises(ConfigError, match="unknown source"):
        point_source_from_config(cfg)
    lab = LabelPointSource([0, 1, 2], confidence=0.8)
    p = lab.probabilities(Scan(0.0, np.zeros((3, 3)), labels=np.array([2, 0, 9])))
    np.testing.assert_allclose(p, [[0.1, 0.1, 0.8], [0.8, 0.1, 0.1], [1 / 3] * 3], atol=1e-6)


# -- the fast path (issue 17's speed target) against the plain definitions ----------------
def _reference_project(points, intensity, spec, rows=None):
    """Eq. (1) and the z-buffer as first written (every point's elevation, an argsort of the
    ranges, far first so the nearest is written last): (row, col, near_row, winner, image)."""
    p = np.asarray(points, np.float32).astype(np.float64)
    r = np.linalg.norm(p, axis=1)
    az = np.arctan2(p[:, 1], p[:, 0])
    el = np.arcsin(np.clip(p[:, 2] / np.maximum(r, 1e-9), -1.0, 1.0))
    col = np.floor(0.5 * (1.0 - az / np.pi) * spec.cols).astype(np.int64) % spec.cols
    frac = 1.0 - (el - np.radians(spec.fov_down_deg)) / spec.fov
    row = np.rint(np.clip(frac, -1.0, 2.0) * (spec.rows - 1)).astype(np.int64)
    near = np.clip(row, 0, spec.rows - 1)
    half = 0.5 / (spec.rows - 1)
    in_range = (r >= spec.min_range) & (r <= spec.max_range)
    row[(frac < -half) | (frac > 1 + half) | ~in_range] = -1
    if rows is not None:
        beam = (rows >= 0) & (rows < spec.rows)
        near = np.where(beam, rows, near)
        row = np.where(beam, np.where(in_range, rows, -1), row)
    ok = np.flatnonzero(row >= 0)
    order = ok[np.argsort(-r[ok], kind="stable")]
    winner = np.full((spec.rows, spec.cols), -1, np.int64)
    winner[row[order], col[order]] = order
    image = np.zeros((6, spec.rows, spec.cols), np.float32)
    occ = winner >= 0
    w = winner[occ]
    inten = np.asarray(intensity, np.float32)
    feats = np.column_stack([r[w], p[w].astype(np.float32), inten[w]]).astype(np.float32)
    image[:5, occ] = (feats / np.array([20, 20, 20, 5, 255], np.float32)).T
    image[5, occ] = 1.0
    return row, col, near, winner, image


def _reference_backproject(probs, proj, window=(3, 5), sigma=0.3):
    """The range-weighted vote as a loop over the window's offsets (the plain definition)."""
    C, H, W = probs.shape
    row, col = np.clip(proj.near_row, 0, H - 1), proj.col % W
    flat = probs.reshape(C, -1).T
    pix_range = (proj.image[0] * np.float32(20.0)).reshape(-1)
    occupied = proj.image[5].reshape(-1) > 0
    out = flat[row * W + col].astype(np.float32)
    far = np.flatnonzero(np.abs(proj.range - pix_range[row * W + col]) > 2 * sigma)
    rf, cf, rng = row[far], col[far], proj.range[far]
    acc = np.zeros((len(far), C), np.float32)
    wsum = np.zeros(len(far), np.float32)
    for dr in range(-(window[0] // 2), window[0] // 2 + 1):
        rr = rf + dr
        inside = (rr >= 0) & (rr < H)
        rr = np.clip(rr, 0, H - 1)
        for dc in range(-(window[1] // 2), window[1] // 2 + 1):
            idx = rr * W + (cf + dc) % W
            wgt = np.exp(-np.abs(rng - pix_range[idx]) / sigma) * (inside & occupied[idx])
            acc += wgt[:, None].astype(np.float32) * flat[idx]
            wsum += wgt
    empty = wsum < 1e-6
    acc[empty], wsum[empty] = out[far][empty], 1.0
    acc /= wsum[:, None]
    out[far] = acc / np.maximum(acc.sum(1, keepdims=True), 1e-12)
    return out


def _check_fast_path(seg, points, intensity, rows):
    """project + backproject of the segmenter against the references: the same pixels, image
    and labels; the probabilities within float32 rounding (measured: bit-identical)."""
    from mapweave.perception.range_projection import backproject, project

    proj = project(points, intensity, seg.spec, rows)
    row, col, near, winner, image = _reference_project(points, intensity, seg.spec, rows)
    np.testing.assert_array_equal(proj.row, row)
    np.testing.assert_array_equal(proj.col, col)
    np.testing.assert_array_equal(proj.near_row, near)
    np.testing.assert_array_equal(proj.winner, winner)
    np.testing.assert_array_equal(proj.image, image)
    probs = seg.session.run([seg._out], {seg._in: proj.image[None]})[0][0]
    fast = backproject(probs, proj, window=seg.window, range_sigma=seg.range_sigma)
    ref = _reference_backproject(probs, proj, seg.window, seg.range_sigma)
    assert np.abs(fast - ref).max() < 1e-6
    np.testing.assert_array_equal(fast.argmax(1), ref.argmax(1))
    return proj


def test_fast_path_on_real_kitti_scans(semantickitti_seq):
    """The three real HDL-64E scans, rows from the sensor's beams (as ``map`` runs it) and
    eq. (1)'s rows."""
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.perception.sensor_geometry import estimate_geometry

    reader = KittiSequenceReader(semantickitti_seq)
    seg = PointSegmenter("urban_hdl64", threads=1)
    scans = [reader[i] for i in range(len(reader))]
    geometry = estimate_geometry(scans[0].points, scans[0].ring)
    for s in scans:
        rows = geometry.rows_of(s.points, s.ring)
        assert rows is not None and (rows >= 0).mean() > 0.9
        proj = _check_fast_path(seg, s.points, s.intensity, rows)
        assert (proj.winner >= 0).mean() > 0.5  # a 64 x 512 image of a 124 k point scan
    _check_fast_path(seg, scans[0].points, scans[0].intensity, None)


def test_fast_path_on_a_simulated_hdl64_sweep():
    """A simulated HDL-64E sweep (urban canyon, seed 23) with its ring field, some rings
    unknown (-1: eq. 1's rows for those points), and one point with a NaN coordinate."""
    from mapweave.perception.sensor_geometry import estimate_geometry
    from mapweave.sim.lidar import PRESETS, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    T = np.eye(4)
    T[:3, 3] = (-20.0, 0.0, 1.8)
    sw = simulate_sweep(
        build_scene("urban-canyon", 23).world,
        PRESETS["hdl64"],
        lambda t: np.repeat(T[None], len(t), 0),
        0.0,
        0,
        np.random.default_rng(0),
    )
    pts, ring = np.asarray(sw["points"], np.float32), np.asarray(sw["ring"]).copy()
    inten = np.asarray(sw["intensity"], np.float32)
    rows = estimate_geometry(pts, ring).rows_of(pts, ring)
    rows[::50] = -1
    pts[7] = np.nan
    seg = PointSegmenter("urban_hdl64", threads=1)
    with np.errstate(invalid="ignore"):  # the NaN point's pixel
        proj = _check_fast_path(seg, pts, inten, rows)
    assert proj.row[7] == -1 and (proj.winner != 7).all()


def test_zbuffer_keeps_nearest_and_the_last_of_equals():
    from mapweave.perception.range_projection import ProjectionSpec, nearest_points

    spec = ProjectionSpec(rows=2, cols=3)
    row = np.array([0, 0, 0, 1, 1, -1, 1])
    col = np.array([1, 1, 1, 2, 2, 0, 0])
    r = np.array([5.0, 2.0, 3.0, 4.0, 4.0, 0.1, 9.0])
    np.testing.assert_array_equal(nearest_points(row, col, r, spec), [[-1, 1, -1], [6, -1, 4]])
