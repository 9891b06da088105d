"""Domain randomization of the LiDAR training data (learning.simrandom, sim.residential, the
new LidarModel fields): checked against hand-computed values and the simulator's geometry."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.learning.simrandom import Randomization, randomized_sweeps, sensor_pose
from mapweave.sim.lidar import PRESETS, lidar_model, simulate_sweep
from mapweave.sim.world import World

SEED = 23  # the tests' seed: never in the shipped models' training data


def _floor_world(material: str = "metal") -> World:
    w = World()
    w.add_box((-200, -200, -1), (200, 200, 0), 0, material)
    w.finalize()
    return w


def _static(T):
    return lambda t: np.repeat(T[None], len(t), 0)


def _floor_sweep(model, height=2.0, seed=0):
    T = np.eye(4)
    T[2, 3] = height
    return simulate_sweep(_floor_world(), model, _static(T), 0.0, 0, np.random.default_rng(seed))


def test_default_intensity_is_the_documented_model():
    """255 * reflectivity * (0.2 + 0.8 cos) on a plain metal floor (reflectivity 0.45), noise off:
    the defaults keep today's model."""
    m = lidar_model("vlp16", intensity_noise=0.0, range_noise=0.0, dropout=0.0)
    sw = _floor_sweep(m)
    p = sw["points"].astype(float)
    cos = 2.0 / np.linalg.norm(p, axis=1)  # floor normal (0, 0, 1), sensor 2 m above it
    np.testing.assert_allclose(sw["intensity"], 255 * 0.45 * (0.2 + 0.8 * cos), rtol=2e-3)
    # the default noise stays 2 % (relative)
    noisy = _floor_sweep(lidar_model("vlp16", range_noise=0.0, dropout=0.0))
    p = noisy["points"].astype(float)
    rel = noisy["intensity"] / (255 * 0.45 * (0.2 + 0.8 * 2.0 / np.linalg.norm(p, axis=1))) - 1
    assert 0.015 < rel.std() < 0.025


def test_intensity_fields_change_the_model():
    m = lidar_model(
        "vlp16",
        intensity_noise=0.0,
        range_noise=0.0,
        dropout=0.0,
        intensity_scale=1.0,
        intensity_gamma=2.0,
        intensity_floor=0.0,
    )
    sw = _floor_sweep(m)
    cos = 2.0 / np.linalg.norm(sw["points"].astype(float), axis=1)
    np.testing.assert_allclose(sw["intensity"], 0.45**2 * cos, rtol=2e-3)
    assert sw["intensity"].max() <= 1.0


def test_reflectivity_spread_is_per_primitive():
    w = World()
    w.add_box((-50, -50, -1), (0, 50, 0), 0, "metal")
    w.add_box((0, -50, -1), (50, 50, 0), 0, "metal")
    w.finalize()
    T = np.eye(4)
    T[2, 3] = 2.0
    m = lidar_model("vlp16", intensity_noise=0.0, range_noise=0.0, dropout=0.0)
    spread = replace(m, reflectivity_spread=0.5)
    ratios = []
    for seed in range(3):
        a = simulate_sweep(w, m, _static(T), 0.0, 0, np.random.default_rng(seed))
        b = simulate_sweep(w, spread, _static(T), 0.0, 0, np.random.default_rng(seed))
        assert len(a["points"]) == len(b["points"])  # the same rays: only intensities differ
        r = b["intensity"] / a["intensity"]
        back = a["points"][:, 0] < -0.5
        front = a["points"][:, 0] > 0.5
        # one factor per primitive (unclipped ones); the two floors differ
        for part in (back, front):
            ok = b["intensity"][part] < 0.99 * 255
            assert np.ptp(r[part][ok]) < 1e-3 * r[part][ok].mean()
        ratios.append((np.median(r[back]), np.median(r[front])))
    assert any(abs(x - y) > 0.05 for x, y in ratios)


def test_hdl64_preset_is_kittis_two_block_layout():
    el = np.sort(PRESETS["hdl64"].elevations_deg)[::-1]
    assert len(el) == 64
    assert el[0] == pytest.approx(2.0) and el[-1] == pytest.approx(-24.8)
    upper, lower = -np.diff(el[:32]), -np.diff(el[32:])
    np.testing.assert_allclose(upper, 1 / 3, atol=0.01)  # ~1/3 deg
    np.testing.assert_allclose(lower, 0.515, atol=0.01)  # ~1/2 deg
    assert 0.45 < el[31] - el[32] < 0.55  # the gap between the blocks (-8.33 / -8.83)


@pytest.fixture(scope="module")
def street():
    from mapweave.sim.scenarios import build_scene

    return build_scene("residential", SEED)


def test_residential_world_holds_the_kitti_classes(street):
    from mapweave.labels import builtin
    from mapweave.sim.scenarios import build_scene

    ls = builtin("cityscapes19")
    have = {ls.name_of(c) for c in set(street.world.classes)}
    want = {"road", "sidewalk", "building", "fence", "pole", "traffic sign", "vegetation"}
    assert want | {"terrain", "car"} <= have
    again = build_scene("residential", SEED).world
    assert len(again) == len(street.world)  # a seed is one world
    assert len(build_scene("residential", SEED + 1).world) != len(street.world)


def _level(**kw) -> Randomization:
    return Randomization(tilt_deg=0.0, heading_deg=0.0, **kw)


def _road_z(street, opts, n=3):
    from mapweave.labels import builtin

    road = builtin("cityscapes19").id_of("road")
    d = randomized_sweeps(street, "hdl64", n, np.random.default_rng(1), opts)
    zs = []
    for pts, lab in zip(d["points"], d["labels"], strict=True):
        r = np.linalg.norm(pts[:, :2], axis=1)
        zs.append(np.median(pts[(lab == road) & (r < 12), 2]))
    return np.array(zs), d


@pytest.mark.parametrize("height", [1.0, 1.73])
def test_mounting_height_takes_effect(street, height):
    """The road lies ``height`` below a level sensor (road top at z = 0 in the world)."""
    zs, d = _road_z(street, _level(height=(height, height), range_noise=(0.0, 0.0)))
    np.testing.assert_allclose(zs, -height, atol=0.05)
    np.testing.assert_allclose(d["poses"][:, 2, 3], height)


def test_tilt_takes_effect(street):
    rng = np.random.default_rng(0)
    poses = [sensor_pose(street, rng, Randomization(tilt_deg=3.0)) for _ in range(200)]
    tilt = np.degrees(np.arccos(np.clip([T[2, 2] for T in poses], -1, 1)))
    assert 2.0 < np.median(tilt) < 5.5  # Rayleigh-like of sigma 3 deg per axis: median ~3.5
    level = [sensor_pose(street, rng, _level()) for _ in range(20)]
    assert all(abs(T[2, 2] - 1) < 1e-12 for T in level)


def test_poses_lie_on_the_streets(street):
    from mapweave.labels import builtin
    from mapweave.sim.raycast import cast_rays

    rng = np.random.default_rng(2)
    poses = np.array([sensor_pose(street, rng, Randomization()) for _ in range(50)])
    o = poses[:, :3, 3].copy()
    _, pid = cast_rays(street.world, o, np.tile([0.0, 0.0, -1.0], (len(o), 1)), 5.0)
    cls = np.asarray(street.world.classes)[pid]
    assert np.mean(cls == builtin("cityscapes19").id_of("road")) > 0.9


def test_dropout_takes_effect(street):
    base = _level(height=(1.73, 1.73), dropout=(0.0, 0.0), range_noise=(0.0, 0.0))
    half = replace(base, dropout=(0.5, 0.5))
    # the same stream draws the same poses: only the dropout differs
    a = randomized_sweeps(street, "hdl64", 2, np.random.default_rng(5), base)
    b = randomized_sweeps(street, "hdl64", 2, np.random.default_rng(5), half)
    np.testing.assert_allclose(a["poses"], b["poses"])
    for pa, pb in zip(a["points"], b["points"], strict=True):
        assert 0.4 < len(pb) / len(pa) < 0.6


def test_randomized_sensor_draws_stay_in_their_ranges():
    from mapweave.learning.simrandom import sensor_model

    opts = Randomization()
    rng = np.random.default_rng(0)
    models = [sensor_model("hdl64", rng, opts) for _ in range(100)]
    scales = np.array([m.intensity_scale for m in models])
    assert scales.min() >= 1.0 and scales.max() <= 255.0 and scales.min() < 5 < 100 < scales.max()
    assert all(0.0 <= m.dropout <= 0.15 and m.columns == 1024 for m in models)
    offsets = np.array(
        [np.subtract(m.elevations_deg, PRESETS["hdl64"].elevations_deg) for m in models]
    )
    assert 0.05 < offsets.std() < 0.12  # the per-laser calibration offset, sigma 0.08 deg
    assert sensor_model("mid360", rng, opts).pattern == "livox"


def test_write_dataset_randomized(tmp_path):
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.learning.simdata import write_dataset

    table = write_dataset(
        tmp_path / "d",
        "residential",
        [SEED],
        agents=2,
        duration=0.4,
        stride=1,
        lidar="vlp16",
        randomize=Randomization(),
    )
    assert [r["frames"] for r in table] == [4, 4] and [r["agent"] for r in table] == [0, 1]
    meta = json.loads((tmp_path / "d" / "mapweave_simdata.json").read_text())
    assert meta["randomization"]["height"] == [1.4, 2.1]
    a = KittiSequenceReader(tmp_path / "d" / "sequences" / "00")
    b = KittiSequenceReader(tmp_path / "d" / "sequences" / "01")
    assert len(a) == 4 and a[0].labels is not None
    assert not np.array_equal(a[0].points, b[0].points)  # each agent its own stream


def test_randomize_needs_street_routes(tmp_path):
    from mapweave.learning.simdata import write_dataset

    with pytest.raises(InputError, match="street routes"):
        write_dataset(
            tmp_path / "g",
            "garage",
            [SEED],
            agents=1,
            duration=0.1,
            stride=1,
            randomize=Randomization(),
        )


SHIPPED = {"urban_hdl64": 64, "urban_os1_64": 64, "urban_mid360": None}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_sensor_models_record_their_recipe(name):
    """Issue 16: no shipped model was trained on the bench's (11) or the tests' (23) seeds;
    the metadata names the sensor it serves and the commands that made it."""
    from mapweave.perception.point_segmenter import shipped_models

    models = shipped_models()
    if name not in models:
        pytest.skip(f"{name} is not shipped")
    meta = json.loads(models[name].with_suffix(".json").read_text())
    tr = meta["training"]
    assert tr["world_seeds"] and not {11, 23} & set(tr["world_seeds"])
    assert "--randomize" in tr["data_command"] and "train-seg" in tr["command"]
    spec, sensor = meta["input"]["projection"], meta["sensor"]
    assert (spec["rows"], spec["fov_up_deg"], spec["fov_down_deg"]) == (
        sensor["rows"],
        sensor["fov_up_deg"],
        sensor["fov_down_deg"],
    )
    if SHIPPED[name]:
        assert sensor["pattern"] == "spinning" and sensor["rows"] == SHIPPED[name]
    else:
        assert sensor["pattern"] == "livox"
    assert len(tr["history"]) == tr["epochs"] and tr["val_iou"]


def test_foliage_depth_moves_leaf_returns_inside_the_crown():
    """A leaves sphere of radius 2 m, 10 m ahead: hull returns at 8 m; with foliage_depth 0.4
    the returns lie on average 0.4 m deeper (exponential), the trunk-free hull rays only."""
    w = World()
    w.add_sphere((10.0, 0.0, 0.0), 2.0, 8, "leaves")
    w.finalize()
    m = lidar_model("vlp16", range_noise=0.0, dropout=0.0)
    T = np.eye(4)
    a = simulate_sweep(w, m, _static(T), 0.0, 0, np.random.default_rng(0))
    b = simulate_sweep(
        w, replace(m, foliage_depth=0.4), _static(T), 0.0, 0, np.random.default_rng(0)
    )
    ra, rb = np.linalg.norm(a["points"], axis=1), np.linalg.norm(b["points"], axis=1)
    assert len(ra) == len(rb) > 50 and ra.min() > 7.9
    extra = rb - ra
    assert extra.min() >= -1e-4 and 0.3 < extra.mean() < 0.5


def test_randomized_sweeps_are_written_ring_after_ring(tmp_path):
    """The SemanticKITTI files carry no ring field: the randomized HDL-64E sweeps are written one
    ring after the other (as KITTI's driver does), so the scan order gives training the beam rows
    inference takes; each point's row is its laser's elevation rank in the hdl64 preset (the
    simulator's ring), and the training loader puts it there."""
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.labels import builtin
    from mapweave.learning.dataset import find_sequences, load_frames
    from mapweave.learning.simdata import write_dataset
    from mapweave.perception.range_projection import ProjectionSpec
    from mapweave.perception.sensor_geometry import estimate_geometry
    from mapweave.sim.scenarios import build_scene

    opts = Randomization(elevation_jitter_deg=0.0, height=(1.73, 1.73))
    rng = np.random.default_rng([SEED, 0, 7])
    d = randomized_sweeps(build_scene("residential", SEED), "hdl64", 1, rng, opts)
    pts = d["points"][0]
    el = np.asarray(PRESETS["hdl64"].elevations_deg)
    rank = np.argsort(np.argsort(-el, kind="stable"), kind="stable")  # ring -> row, 0 = top
    pel = np.degrees(np.arctan2(pts[:, 2], np.linalg.norm(pts[:, :2], axis=1)))
    ring = np.abs(pel[:, None] - el[None]).argmin(1)  # the laser of each point (no noise on el)
    g = estimate_geometry(pts, None)
    assert g.source == "order" and g.rows == 64
    assert np.mean(g.rows_of(pts) == rank[ring]) > 0.99
    livox = randomized_sweeps(build_scene("residential", SEED), "mid360", 1, rng, opts)
    assert estimate_geometry(livox["points"][0], None).pattern == "livox"  # kept its order
    write_dataset(tmp_path / "d", "residential", [SEED], agents=1, duration=0.2, stride=1,
                  lidar="hdl64", randomize=opts)  # fmt: skip
    scan = KittiSequenceReader(tmp_path / "d" / "sequences" / "00")[0]
    spec = ProjectionSpec(rows=64, cols=512, fov_up_deg=2.0, fov_down_deg=-24.8)
    fr = load_frames(find_sequences([tmp_path / "d"]), builtin("cityscapes19"), spec,
                     keep_points=True, sensor_rows=True)  # fmt: skip
    rows = fr.points[0]["proj"].row
    sel = np.linalg.norm(scan.points, axis=1) > 0.3
    el2 = np.degrees(np.arctan2(scan.points[:, 2], np.linalg.norm(scan.points[:, :2], axis=1)))
    want = rank[np.abs(el2[:, None] - el[None]).argmin(1)]
    assert np.mean(rows[sel] == want[sel]) > 0.99


def test_train_seg_data_mount_height(tmp_path, capsys):
    from mapweave.cli import main

    out = tmp_path / "d"
    argv = ["train-seg-data", "residential", str(out), "--lidar", "vlp16", "--randomize"]
    argv += ["--agents", "1", "--duration", "0.5", "--stride", "5", "--seed", str(SEED)]
    assert main([*argv, "--mount-height", "1.9", "1.6"]) == 2
    assert "--mount-height 1.9 1.6: expected LO <= HI" in capsys.readouterr().err
    assert not out.exists()
    assert main([*argv, "--mount-height", "1.6", "1.95"]) == 0
    meta = json.loads((out / "mapweave_simdata.json").read_text())
    assert meta["randomization"]["height"] == [1.6, 1.95]
