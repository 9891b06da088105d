"""perception.sensor_geometry + the model pick: the simulator's LiDAR presets (their beam tables
are the ground truth), real KITTI HDL-64E scans, a real Ouster metadata file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.perception import point_segmenter
from mapweave.perception.point_segmenter import choose_model, shipped_models
from mapweave.perception.sensor_geometry import (
    SensorGeometry,
    estimate_geometry,
    geometry_from_metadata,
)

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
KITTI_SEQ = DATA / "semantickitti" / "sequences" / "00"
KITTI_OBJ = DATA / "kitti_object" / "training" / "velodyne"
OUSTER = DATA / "ouster" / "512x10_raw.bag"
needs_kitti = pytest.mark.skipif(not KITTI_SEQ.is_dir(), reason="../shared/data absent")
HDL64 = SensorGeometry("spinning", 64, 2.0, -24.8, "model")
VLP16 = SensorGeometry("spinning", 16, 15.0, -15.0, "model")


@pytest.fixture(scope="module")
def sweeps():
    """One sweep of each preset from 1.8 m above the street of an urban canyon (seed 23)."""
    from mapweave.sim.lidar import PRESETS, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    world = build_scene("urban-canyon", 23).world
    T = np.eye(4)
    T[:3, 3] = (-20.0, 0.0, 1.8)
    poses = lambda t: np.repeat(T[None], len(t), 0)  # noqa: E731
    rng = np.random.default_rng(0)
    return {n: (m, simulate_sweep(world, m, poses, 0.0, 0, rng)) for n, m in PRESETS.items()}


@pytest.mark.parametrize("name", ["vlp16", "hdl64", "os1-64"])
@pytest.mark.parametrize("with_ring", [True, False])
def test_spinning_presets(sweeps, name, with_ring):
    model, sw = sweeps[name]
    pts, ring = sw["points"], sw["ring"]
    if not with_ring:  # the elevation histogram: order and rings gone
        perm = np.random.default_rng(1).permutation(len(pts))
        pts, ring = pts[perm], None
    g = estimate_geometry(pts, ring)
    n, up, down = len(model.elevations_deg), max(model.elevations_deg), min(model.elevations_deg)
    assert g.pattern == "spinning" and g.source == ("ring" if with_ring else "histogram")
    assert g.rows == n if with_ring else abs(g.rows - n) <= 2
    assert abs(g.fov_up_deg - up) < 0.5 and abs(g.fov_down_deg - down) < 0.5
    assert g.mismatch(SensorGeometry("spinning", n, up, down, "model")) is None


@pytest.mark.parametrize("with_ring", [True, False])
def test_mid360_is_livox_with_a_density_sized_image(sweeps, with_ring):
    model, sw = sweeps["mid360"]
    g = estimate_geometry(sw["points"], sw["ring"] if with_ring else None)
    lo, hi = model.fov_deg
    assert g.pattern == "livox"  # its 4 "lines" cover the whole field of view: no beams
    assert hi - 8 < g.fov_up_deg <= hi + 0.5 and lo - 0.5 <= g.fov_down_deg < lo + 3
    spec = g.projection()
    assert spec.rows % 2 == 0 and spec.cols % 8 == 0
    assert 0.7 < spec.rows * spec.cols / len(sw["points"]) < 1.4  # ~1 point a pixel
    aspect = (spec.fov_up_deg - spec.fov_down_deg) / (spec.rows - 1) / (360 / spec.cols)
    assert 0.85 < aspect < 1.15  # square pixels
    livox = SensorGeometry("livox", 58, hi, lo, "model")
    assert g.mismatch(livox) is None and g.mismatch(VLP16) is not None


def _kitti(path: Path) -> np.ndarray:
    return np.fromfile(path, np.float32).reshape(-1, 4)[:, :3]


@needs_kitti
@pytest.mark.parametrize(
    "path", [KITTI_SEQ / "velodyne" / "000000.bin", KITTI_OBJ / "000001.bin"], ids=["seq00", "obj"]
)
def test_real_kitti_hdl64(path):
    """A real HDL-64E (64 beams, +2 to -24.8 deg): rings from the scan order; the shuffled
    points through the histogram (approximate: its lasers sit at different heights)."""
    pts = _kitti(path)
    g = estimate_geometry(pts)
    assert (g.pattern, g.source) == ("spinning", "order")
    assert 63 <= g.rows <= 65
    assert 1.0 < g.fov_up_deg < 3.5 and -25.5 < g.fov_down_deg < -22.5
    assert g.mismatch(HDL64) is None
    assert "16 rows" in g.mismatch(VLP16)
    shuffled = estimate_geometry(pts[np.random.default_rng(0).permutation(len(pts))])
    assert (shuffled.pattern, shuffled.source) == ("spinning", "histogram")
    assert 0.7 * 64 <= shuffled.rows <= 1.3 * 64
    assert shuffled.mismatch(HDL64) is None and shuffled.mismatch(VLP16) is not None


@pytest.mark.skipif(not OUSTER.is_file(), reason="../shared/data absent")
def test_real_ouster_metadata():
    from rosbags.highlevel import AnyReader

    with AnyReader([OUSTER]) as r:
        conn = [c for c in r.connections if c.topic.endswith("/metadata")]
        text = r.deserialize(next(r.messages(conn))[2], conn[0].msgtype).data
    meta = json.loads(text)
    g = geometry_from_metadata(text)
    # an OS-0-128: 128 pixels per column, a 90-degree vertical field of view
    assert meta["sensor_info"]["prod_line"] == "OS-0-128"
    assert g.rows == meta["lidar_data_format"]["pixels_per_column"] == 128
    assert 44 < g.fov_up_deg < 47 and -47 < g.fov_down_deg < -44 and g.source == "metadata"
    # the metadata wins over the points
    assert estimate_geometry(np.zeros((1, 3)), metadata=meta).rows == 128
    assert geometry_from_metadata({"beam_altitude_angles": [1.0, -1.0]}).rows == 2
    assert geometry_from_metadata({"lidar_mode": "1024x10"}) is None
    with pytest.raises(InputError, match="beam_altitude_angles"):
        geometry_from_metadata({"beam_altitude_angles": [1.0, "x"]})


def test_mismatch_rules():
    scan = SensorGeometry("spinning", 64, 2.5, -23.7, "order")
    assert scan.mismatch(HDL64) is None
    assert "rows" in scan.mismatch(SensorGeometry("spinning", 32, 2.0, -24.8, "model"))
    assert "field of view" in scan.mismatch(SensorGeometry("spinning", 64, 16.6, -16.6, "x"))
    assert "livox" in scan.mismatch(SensorGeometry("livox", 58, 52, -7, "model"))
    # a livox scan that sees less than its field of view (nothing returns from the sky) fits
    assert (
        SensorGeometry("livox", 40, 30.0, -6.0, "histogram").mismatch(
            SensorGeometry("livox", 58, 52.0, -7.0, "model")
        )
        is None
    )
    with pytest.raises(InputError, match="pattern"):
        SensorGeometry("solid-state", 4, 1, -1, "ring")
    with pytest.raises(InputError, match="fov_down"):
        SensorGeometry("spinning", 4, -1, 1, "ring")
    with pytest.raises(InputError, match="ring values"):
        estimate_geometry(np.ones((5, 3)), np.zeros(4))


@pytest.fixture
def models(tmp_path, monkeypatch):
    """A shipped-model folder: the real garage and urban (VLP-16) files, a 64-row urban one."""
    real = shipped_models()
    folder = {}
    for name in ("garage", "urban"):
        for ext in (".onnx", ".json"):
            shutil.copy(real[name].with_suffix(ext), tmp_path / f"{name}_rangenet{ext}")
        folder[name] = tmp_path / f"{name}_rangenet.onnx"
    meta = json.loads(real["urban"].with_suffix(".json").read_text())
    meta["input"]["projection"].update(rows=64, fov_up_deg=2.0, fov_down_deg=-24.8)
    meta["sensor"] = dict(pattern="spinning", rows=64, fov_up_deg=2.0, fov_down_deg=-24.8)
    (tmp_path / "urban_hdl64_rangenet.json").write_text(json.dumps(meta))
    (tmp_path / "urban_hdl64_rangenet.onnx").write_bytes(b"not read by the pick")
    folder["urban_hdl64"] = tmp_path / "urban_hdl64_rangenet.onnx"
    monkeypatch.setattr(point_segmenter, "shipped_models", lambda: folder)
    return folder


def test_auto_pick(models):
    vlp = SensorGeometry("spinning", 16, 15.0, -15.0, "ring")
    assert choose_model("auto", vlp, "garage8").model == "garage"
    assert choose_model("auto", vlp, "cityscapes19").model == "urban"
    with pytest.raises(InputError, match="several.*garage, urban"):
        choose_model("auto", vlp)
    hdl = SensorGeometry("spinning", 64, 2.5, -23.7, "order")
    assert choose_model("auto", hdl).model == "urban_hdl64"
    os1 = SensorGeometry("spinning", 64, 16.6, -16.6, "ring")
    none = choose_model("auto", os1, "cityscapes19")
    assert none.model is None
    assert "64 rows, +16.6..-16.6 deg (from the ring field)" in none.warning
    assert "urban_hdl64: the model's field of view" in none.warning
    assert "garage: the model has 16 rows, the sensor 64" in none.warning


def test_named_model_that_does_not_fit_is_warned(models):
    hdl = SensorGeometry("spinning", 64, 2.5, -23.7, "order")
    c = choose_model("urban", hdl)
    assert c.model == "urban" and "the model has 16 rows, the sensor 64" in c.warning
    assert "shipped models that fit: urban_hdl64" in c.warning
    assert choose_model("urban_hdl64", hdl).warning is None
    assert choose_model(str(models["urban"]), SensorGeometry("spinning", 16, 15, -15, "ring"))
    with pytest.raises(InputError, match="not found"):
        choose_model("nope.onnx", hdl)


@needs_kitti
def test_map_on_real_kitti_says_no_shipped_model_fits(models, monkeypatch):
    """The pipeline estimates the real HDL-64E's geometry from the first scan: with only
    VLP-16 models shipped, ``auto`` maps without LiDAR classes and says why."""
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.agent import AgentPipeline

    del models["urban_hdl64"]
    cfg = MapweaveConfig()
    cfg.point_segmentation.source, cfg.point_segmentation.model = "onnx", "auto"
    res = AgentPipeline(cfg, perception=False, max_frames=1).run(KITTI_SEQ)
    note = [n for n in res.notes if "no shipped LiDAR segmentation model fits" in n]
    assert note and "spinning, 64 rows" in note[0] and "from the scan order" in note[0]
    assert res.labelled_points == 0


def test_ring_rows_follow_the_beam_table(sweeps):
    """Row of each point = rank of its ring's elevation in the preset's table (top = row 0)."""
    model, sw = sweeps["hdl64"]
    g = estimate_geometry(sw["points"], sw["ring"])
    rank = np.argsort(np.argsort(-np.asarray(model.elevations_deg)))
    np.testing.assert_array_equal(g.rows_of(sw["points"], sw["ring"]), rank[sw["ring"]])
    assert g.rows_of(sw["points"]) is None  # a ring geometry needs the ring field
    livox = estimate_geometry(sweeps["mid360"][1]["points"])
    assert livox.rows_of(sweeps["mid360"][1]["points"]) is None


@needs_kitti
def test_real_kitti_beam_rows():
    """Scan 1's points on rows from scan 0's beam table (the scan order): 64 rows whose
    elevations fall row by row, and a fuller image than eq. (1)'s evenly spaced rows."""
    from mapweave.perception.range_projection import ProjectionSpec, project

    g = estimate_geometry(_kitti(KITTI_SEQ / "velodyne" / "000000.bin"))
    pts = _kitti(KITTI_SEQ / "velodyne" / "000001.bin")
    rows = g.rows_of(pts)
    assert set(np.unique(rows)) <= set(range(g.rows)) | {-1} and (rows >= 0).mean() > 0.99
    el = np.degrees(np.arcsin(pts[:, 2] / np.linalg.norm(pts, axis=1)))
    med = np.array([np.median(el[rows == k]) for k in range(g.rows)])
    assert (np.diff(med) < 0).all()
    spec = ProjectionSpec(64, 1024, 2.0, -24.8)
    eq1, beams = project(pts, None, spec), project(pts, None, spec, rows)
    assert (beams.winner >= 0).mean() > (eq1.winner >= 0).mean() + 0.05  # 0.91 vs 0.78


def test_onnx_source_takes_the_sensor_rows():
    from mapweave.perception.point_segmenter import OnnxPointSource, PointSegmenter
    from mapweave.types import Scan

    src = OnnxPointSource(PointSegmenter("garage", threads=1))
    ring = np.repeat(np.arange(16), 50)
    el = np.radians(np.linspace(-15, 15, 16))[ring]
    az = np.tile(np.linspace(-np.pi, np.pi, 50, endpoint=False), 16)
    pts = (8 * np.c_[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]).astype(
        np.float32
    )
    scan = Scan(0.0, pts, intensity=np.ones(len(pts)), ring=ring)
    p = src.probabilities(scan)  # the first scan tells the source its sensor
    assert p.shape == (len(pts), 7) and np.allclose(p.sum(1), 1, atol=1e-4)
    assert (src.sensor.source, src.sensor.rows) == ("ring", 16)
    # ring 0 is the lowest beam (-15 deg): the bottom row
    assert src.sensor.rows_of(pts, ring)[:50].tolist() == [15] * 50
    g = estimate_geometry(pts, ring)
    assert src.use_sensor(g) == "range-image rows from the sensor's 16 beams (ring)"
    assert src.use_sensor(SensorGeometry("spinning", 64, 2, -24.8, "ring")) is None
    assert src.sensor is None  # another sensor's rows: eq. (1)
    off = OnnxPointSource(PointSegmenter("garage", threads=1), sensor_rows=False)
    off.probabilities(scan)
    assert off.sensor is None
