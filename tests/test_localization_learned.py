"""Semantic localization without ground truth (issue 16 item 5): query scans labelled by the
shipped LiDAR segmenter, prior maps labelled by it too, success checked against the simulator's
ground-truth poses; the bad inputs of ``mapweave localize --segmenter``.

Every simulated world here is seed 23, which no shipped model was trained on (checked)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.io.ply import write_ply
from mapweave.io.pointfiles import write_scan
from mapweave.localization.mcl import wrap
from mapweave.perception.point_segmenter import read_metadata, shipped_model
from mapweave.sim import analytic_garage as S
from mapweave.types import Scan

REPO = Path(__file__).resolve().parents[1]
SEED = 23  # the tests' held-out world seed (docs/learning.md)
Z = 0.45


def _training_seeds(name: str) -> set[int]:
    """World seeds of a shipped model's training data: ``training.world_seeds``, else (the
    VLP-16 models, written before that field) train-seg-data's default seeds, which its
    ``training.command`` used (no --seed in it)."""
    from mapweave.commands.train_seg_data import SEEDS

    training = read_metadata(shipped_model(name))["training"]
    if "world_seeds" in training:
        return set(training["world_seeds"])
    assert "--seed " not in training.get("data_command", ""), training
    return set(SEEDS)


@pytest.mark.parametrize("name", ["garage", "urban"])
def test_the_test_world_was_not_trained_on(name):
    assert SEED not in _training_seeds(name)


# ------------------------------------------------------------------ bad inputs
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A garage8-labelled PLY map of the box garage, a session-like PLY whose labels are not
    garage8 classes, and a folder of 2 labelled VLP-16-like scans."""
    root = tmp_path_factory.mktemp("segloc")
    scene = S.garage(2)
    pts, labels = scene.surface_points(0.5)
    xyz = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    write_ply(root / "map.ply", {**xyz, "label": labels.astype(np.int32)})
    write_ply(root / "map40.ply", {**xyz, "label": np.full(len(pts), 40, np.int32)})
    scans = root / "scans"
    scans.mkdir()
    rng = np.random.default_rng(3)
    for k in range(2):
        p, lab = S.simulate_scan(scene, np.array([10.0 + k, 7.0, 0.0]), Z, rng)
        write_scan(scans / f"{1000.0 + k:.6f}.ply", Scan(1000.0 + k, p, labels=lab))
    return root


def _err(capsys) -> str:
    return " ".join(capsys.readouterr().err.split())


def test_missing_model_names_file_and_option(files, capsys):
    missing = files / "nope.onnx"
    rc = main(
        ["localize", str(files / "map.ply"), str(files / "scans"), "--segmenter", str(missing)]
    )
    err = _err(capsys)
    assert rc == 2 and "nope.onnx" in err and "--segmenter" in err


def test_model_of_another_label_set_names_its_metadata(files, capsys):
    """The urban model (cityscapes19) for a garage8 map: refused, naming the model's JSON."""
    rc = main(
        ["localize", str(files / "map.ply"), str(files / "scans"), "--labelset", "garage8"]
        + ["--segmenter", "urban", "--max-scans", "1"]
    )
    err = _err(capsys)
    assert rc == 2 and "urban_rangenet.json" in err and "labelset" in err
    assert "garage8" in err and "cityscapes19" in err


def test_map_labels_outside_the_models_classes_name_the_map(files, capsys):
    rc = main(
        ["localize", str(files / "map40.ply"), str(files / "scans"), "--segmenter", "garage"]
        + ["--max-scans", "1"]
    )
    err = _err(capsys)
    assert rc == 2 and "map40.ply" in err and "label" in err and "40" in err


def test_auto_needs_the_maps_label_set(files, capsys):
    """A PLY map does not say its label set: auto cannot pick among garage and urban."""
    rc = main(["localize", str(files / "map.ply"), str(files / "scans"), "--max-scans", "1"])
    err = _err(capsys)
    assert rc == 2 and "map.ply" in err and "--labelset" in err


def test_a_fused_maps_label_set_comes_from_its_run_folder(files, tmp_path, capsys):
    """``mapweave fuse`` writes map.ply beside a summary.json naming the label set: auto then
    picks the shipped model of that set (garage for garage8 and a 16-beam LiDAR)."""
    run = tmp_path / "F"
    run.mkdir()
    (run / "map.ply").write_bytes((files / "map.ply").read_bytes())
    (run / "summary.json").write_text(json.dumps({"format_version": 1, "labelset": "garage8"}))
    rc = main(["localize", str(run / "map.ply"), str(files / "scans"), "--max-scans", "2"])
    err = _err(capsys)
    assert rc == 0, err
    assert "learned semantics (LiDAR segmenter garage, garage8)" in err


def test_model_without_metadata_is_refused(files, tmp_path, capsys):
    bare = tmp_path / "m.onnx"
    bare.write_bytes(Path(shipped_model("garage")).read_bytes())
    rc = main(["localize", str(files / "map.ply"), str(files / "scans"), "--segmenter", str(bare)])
    err = _err(capsys)
    assert rc == 2 and "m.json" in err


def test_ground_truth_labels_without_labels_are_refused(files, tmp_path, capsys):
    scans = tmp_path / "bare"
    scans.mkdir()
    p, _ = S.simulate_scan(S.garage(2), np.array([10.0, 7.0, 0.0]), Z, np.random.default_rng(1))
    write_scan(scans / "1000.000000.ply", Scan(1000.0, p))
    rc = main(["localize", str(files / "map.ply"), str(scans), "--segmenter", "labels"])
    err = _err(capsys)
    assert rc == 2 and "labels" in err and "--segmenter auto" in err


# ------------------------------------------------------------------ learned semantics, simulator
def _bench():
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from bench import bench_localization

    return bench_localization


@pytest.mark.slow
def test_learned_semantic_global_localization_on_an_unseen_world():
    """Garage seed 23: the map is 2 aisles of sweeps labelled by the shipped garage segmenter,
    the query scans fresh sweeps along random walks labelled by it too; success (converged
    within 40 scans, within 0.5 m / 2 deg of the simulator's pose) on at least 3 of 4 starts."""
    B = _bench()
    layout = dict(
        sweeps=[(x, y) for y in (7.5, 22.5) for x in np.arange(3.0, 98.0, 4.0)],
        crop=None,
        labelset="garage8",
    )
    world = B._sim_world(SEED, "garage", layout)
    agree = world.learned_grid.labels == world.grid.labels
    solid = world.grid.labels >= 0
    assert agree[solid].mean() > 0.85  # the learned map is mostly right, not a copy
    assert agree[solid].mean() < 1.0
    wins = []
    for s in range(4):
        gt, deltas, image = B._walk_scans(world, s, 40)

        def learned(k, image=image):
            return image(k, learned=True)

        r = B._global_trial(
            world.learned_grid, "semantic", gt, deltas, learned, s, 10000, world.ignore
        )
        wins.append(r["ok"])
        if r["ok"]:
            assert r["err"] < 0.5 and r["yaw"] < 2.0
    assert sum(wins) >= 3, wins


@pytest.mark.slow
def test_localize_a_bag_in_its_learned_session_map(tmp_path, capsys):
    """End to end on files: a simulated garage bag (seed 23, 8 s, the robot starting from
    rest) mapped by ``mapweave map`` with its defaults, learned semantics (the shipped garage
    image and LiDAR segmenters; the manifest says no oracle), then the same bag's scans
    localized in that session by ``mapweave localize`` with the default ``--segmenter auto``.
    The map is 2 keyframes' voxel submaps, the queries all 80 scans (self-localization: no
    second robot drives this aisle so early). Checked against the simulator's ground-truth
    LiDAR poses, taken into the map frame (its first LiDAR pose): measured median errors
    0.16-0.24 m, last scans 0.14-0.17 m (the estimate at convergence itself was 0.3-0.7 m off:
    the learned map's labels at wall feet are partly wrong)."""
    from mapweave.io.trajectory import read_tum
    from mapweave.localization.relocalization import planar
    from mapweave.sim.mission import MissionSpec, simulate_mission

    spec = MissionSpec(
        scenario="garage", agents=1, seed=SEED, duration=8.0, camera_width=320, camera_height=240
    )
    simulate_mission(spec, tmp_path / "sim")
    bag, session = tmp_path / "sim" / "ugv0" / "bag", tmp_path / "S"
    assert main(["map", str(bag), "--out", str(session), "--agent", "ugv0"]) == 0  # defaults
    manifest = json.loads((session / "manifest.json").read_text())
    assert manifest["labelset"] == "garage8"
    assert manifest["metrics"]["semantics"] == {
        "image": "garage",
        "lidar": "garage",
        "oracle": False,
    }
    capsys.readouterr()
    out = tmp_path / "loc.tum"
    rc = main(["localize", str(session), str(bag), "--out", str(out)])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 0, err
    assert "learned semantics (LiDAR segmenter garage" in err
    assert "ground-truth semantics" not in err and "converged at scan" in err
    # the upper bound: the simulator's labels beside the bag, only on request, and said so
    rc = main(["localize", str(session), str(bag), "--segmenter", "labels", "--max-scans", "5"])
    assert rc == 0 and "ground-truth semantics" in " ".join(capsys.readouterr().err.split())
    gt, est = read_tum(tmp_path / "sim" / "ugv0" / "gt_lidar.tum"), read_tum(out)
    k = np.searchsorted(gt.stamps, est.stamps)
    assert len(est) >= 20 and np.allclose(gt.stamps[k], est.stamps)
    truth = planar(np.linalg.inv(gt.poses[0]) @ gt.poses[k])
    e = planar(est.poses)
    dist = np.hypot(*(e[:, :2] - truth[:, :2]).T)
    assert np.median(dist) < 0.4 and np.median(dist[-10:]) < 0.3 and dist.max() < 1.0, dist
    assert np.max(np.degrees(np.abs(wrap(e[:, 2] - truth[:, 2])))) < 3.0


# ------------------------------------------------------------------ the update gate
class _Recorder:
    """A stand-in localizer: records the odometry increments it is stepped with and returns a
    fixed, converged estimate at (1, 2, 0)."""

    def __init__(self):
        self.deltas = []

    def init_global(self):
        pass

    def step(self, delta, image):
        from mapweave.localization.mcl import PoseEstimate

        self.deltas.append(None if delta is None else np.asarray(delta, float))
        return PoseEstimate(np.array([1.0, 2.0, 0.0]), np.eye(3), 0.0, 0.0, True, 1, 1.0)


def test_scans_are_weighted_once_the_robot_moved():
    """0.051 m per scan along x, then standing still, then a 20 deg turn in place: weighted are
    scan 0, every 4th scan while driving (0.204 m >= 0.2), none while standing, the turn at
    once; the others carry the last estimate by the odometry since it."""
    from mapweave.localization.relocalization import planar_matrix
    from mapweave.localization.sequence import localize_sequence

    poses = [(0.051 * k, 0.0, 0.0) for k in range(9)] + [(0.408, 0.0, 0.0)] * 3
    poses.append((0.408, 0.0, np.radians(20)))
    frames = [(float(k), planar_matrix(np.array(p), 0.0), None) for k, p in enumerate(poses)]
    loc = _Recorder()
    run = localize_sequence(loc, frames)
    assert len(loc.deltas) == 4 and loc.deltas[0] is None  # scans 0, 4, 8 and the turn
    assert np.allclose(loc.deltas[1], [0.204, 0, 0]) and np.allclose(loc.deltas[2], [0.204, 0, 0])
    assert np.allclose(loc.deltas[3], [0, 0, np.radians(20)])
    assert np.allclose(run.estimates[2].pose, [1.102, 2.0, 0.0])  # carried 0.102 m
    assert np.allclose(run.estimates[11].pose, [1.0, 2.0, 0.0])  # standing: not moved
    assert run.converged_at == 0 and len(run.estimates) == len(frames)
    loc = _Recorder()
    localize_sequence(loc, frames, min_travel=0.0, min_turn_deg=0.0)
    assert len(loc.deltas) == len(frames)  # the gate off: every scan
