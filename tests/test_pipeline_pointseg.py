"""LiDAR point segmentation feeding the semantic map (AgentPipeline + `mapweave map`).

Ground truth the pipeline never sees: the simulator's per-point labels (labels.npz, read here
only). The camera's field of view is what the camera-only run labelled: voxels labelled with
the point segmenter but not without it lie outside it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.config import MapweaveConfig
from mapweave.errors import InputError
from mapweave.geometry import inv, transform_points
from mapweave.io import open_input
from mapweave.pipeline.agent import AgentPipeline, _fuse
from mapweave.pipeline.session import Session


@pytest.fixture(scope="module")
def garage_bag(tmp_path_factory) -> Path:
    from mapweave.sim.mission import MissionSpec, simulate_mission

    folder = tmp_path_factory.mktemp("sim") / "garage"
    spec = MissionSpec(
        scenario="garage", agents=1, duration=2.0, camera_width=160, camera_height=120, workers=1
    )
    simulate_mission(spec, folder, overwrite=True)
    return folder / "ugv0" / "bag"


def _run(bag: Path, source: str, **section):
    cfg = MapweaveConfig()
    cfg.point_segmentation.source = source
    for k, v in section.items():
        setattr(cfg.point_segmentation, k, v)
    return AgentPipeline(cfg, perception=False, every_frame=True).run(bag)


@pytest.fixture(scope="module")
def runs(garage_bag):
    return _run(garage_bag, "none"), _run(garage_bag, "onnx", model="garage")


def _true_voxel_labels(bag: Path, result) -> dict[int, dict[int, int]]:
    """Per submap: voxel key -> majority true label of the scan points in it (points placed
    with the estimated trajectory, per-point times; noise (id 7) ignored)."""
    with np.load(bag.parent / "labels.npz") as z:
        labels, counts = z["labels"].astype(np.int64), z["counts"]
    starts = np.r_[0, np.cumsum(counts)]
    pts, lab = [], []
    with open_input(bag) as reader:
        for k, scan in enumerate(reader.scans()):
            if k >= len(result.trajectory):
                break
            T = result.trajectory.interpolate(scan.stamp + scan.time_offsets)
            pts.append(np.einsum("nij,nj->ni", T[:, :3, :3], scan.points) + T[:, :3, 3])
            lab.append(labels[starts[k] : starts[k + 1]])
    pts, lab = np.concatenate(pts), np.concatenate(lab)
    keep = lab != 7
    out = {}
    for kf, vmap in result.submaps.submaps.items():
        keys = vmap.keys_of(transform_points(inv(result.submaps.anchors[kf]), pts[keep]))
        pairs, n = np.unique(np.c_[keys, lab[keep]], axis=0, return_counts=True)
        best: dict[int, tuple[int, int]] = {}
        for (key, c), cnt in zip(pairs.tolist(), n.tolist(), strict=True):
            if cnt > best.get(key, (0, -1))[0]:
                best[key] = (cnt, c)
        out[kf] = {key: c for key, (_, c) in best.items()}
    return out


def _labelled(result) -> dict[int, dict[int, int]]:
    out = {}
    for kf, vmap in result.submaps.submaps.items():
        q = vmap.occupied()
        m = q.labels >= 0
        out[kf] = dict(zip(q.keys[m].tolist(), q.labels[m].tolist(), strict=True))
    return out


def test_lidar_labels_voxels_outside_the_camera_view_accurately(runs, garage_bag):
    cam_only, fused = runs
    truth = _true_voxel_labels(garage_bag, fused)
    seen, both = _labelled(cam_only), _labelled(fused)
    outside = hits = compared = 0
    for kf, lab in both.items():
        for key, c in lab.items():
            if key in seen.get(kf, {}):
                continue
            outside += 1
            if key in truth[kf]:
                compared += 1
                hits += int(truth[kf][key] == c)
    inside = sum(len(v) for v in seen.values())
    print(
        f"labelled voxels: camera {inside}, outside its view {outside}; "
        f"accuracy outside {hits / compared:.3f} over {compared}"
    )
    assert inside > 0 and outside > 5 * inside
    assert compared > 0.8 * outside
    assert hits / compared > 0.85
    assert fused.labelled_points > 10 * cam_only.labelled_points
    assert "point_semantics" in fused.timings


def test_fuse_is_the_renormalised_product():
    cam = np.array([[0.7, 0.2, 0.1], [1.0, 0.0, 0.0]], np.float32)
    lidar = np.array([[0.2, 0.6, 0.2], [0.0, 0.5, 0.5]], np.float32)
    out = _fuse(cam, lidar)
    # row 0: (0.14, 0.12, 0.02) / 0.28; row 1: product zero -> the camera's row
    np.testing.assert_allclose(out[0], [0.5, 0.12 / 0.28, 0.02 / 0.28], rtol=1e-6)
    np.testing.assert_allclose(out[1], [1.0, 0.0, 0.0])


def test_labels_point_source_gets_the_scan_labels(garage_bag):
    res = _run(garage_bag, "labels", label_map="garage8", confidence=0.9)
    truth = _true_voxel_labels(garage_bag, res)
    lab = _labelled(res)
    pairs = [(truth[kf][k], c) for kf in lab for k, c in lab[kf].items() if k in truth[kf]]
    assert len(pairs) > 1000
    assert np.mean([t == c for t, c in pairs]) > 0.9


def test_label_set_mismatch_is_an_input_error(garage_bag):
    with pytest.raises(InputError, match="cityscapes19.*garage8"):
        _run(garage_bag, "onnx", model="urban")


def test_too_few_map_classes_is_an_input_error(garage_bag):
    cfg = MapweaveConfig()
    cfg.mapping.num_classes = 5
    cfg.point_segmentation.source = "onnx"
    with pytest.raises(InputError, match="num_classes"):
        AgentPipeline(cfg, perception=False).run(garage_bag)


def test_map_command_point_seg_option(garage_bag, tmp_path, capsys):
    out = tmp_path / "S"
    argv = ["map", str(garage_bag), "--out", str(out), "--no-perception"]
    assert main([*argv, "--segmenter", "garage", "--max-frames", "8"]) == 0
    sc = Session.load(out).submaps()
    rendered = sc.render()
    assert (rendered.labels >= 0).sum() > 500
    assert main([*argv, "--point-seg", "bogus", "--overwrite"]) != 0
    assert "--point-seg" in capsys.readouterr().err


def test_map_command_image_seg_option(garage_bag, tmp_path, capsys):
    """`--image-seg garage` maps with the shipped garage image segmenter and records its label
    set; the option's bad combinations name the option."""
    out = tmp_path / "S"
    argv = ["map", str(garage_bag), "--out", str(out), "--no-perception", "--max-frames", "8"]
    assert main([*argv, "--image-seg", "garage"]) == 0
    session = Session.load(out)
    assert session.manifest["labelset"] == "garage8"
    assert (session.submaps().render().labels >= 0).sum() > 200
    assert main([*argv, "--image-label-map", str(tmp_path / "m.txt"), "--overwrite"]) != 0
    assert "--image-seg" in capsys.readouterr().err
    assert main([*argv, "--image-seg", "nonexistent.onnx", "--overwrite"]) != 0
    assert "nonexistent.onnx" in capsys.readouterr().err


def test_camera_and_lidar_are_independent_evidence_in_eq9():
    """Issue 16: per point, the camera's distribution (where it sees the point) and the LiDAR
    segmenter's (everywhere) are multiplied; a voxel's eq. (9) posterior after two such scans
    is the normalised product of all four distributions, hand-computed here, and the same as
    integrating each sensor's evidence as its own observation (uniform prior, categorical)."""
    from mapweave.mapping.voxel_map import SemanticVoxelMap
    from mapweave.pipeline.agent import combine_point_evidence

    cam = np.array([[0.7, 0.2, 0.1]], np.float32)  # the camera sees point 0 only
    lidar = np.array([[0.2, 0.6, 0.2], [0.1, 0.1, 0.8]], np.float32)
    probs, mask = combine_point_evidence(cam, np.array([True, False]), lidar)
    assert mask.all()
    # point 0: (0.14, 0.12, 0.02) / 0.28; point 1: the LiDAR's alone
    np.testing.assert_allclose(probs[0], [0.5, 0.12 / 0.28, 0.02 / 0.28], rtol=1e-6)
    np.testing.assert_allclose(probs[1], lidar[1], rtol=1e-6)
    # no camera evidence at all: the LiDAR's everywhere
    np.testing.assert_allclose(combine_point_evidence(None, None, lidar)[0], lidar)

    pts = np.array([[5.1, 0.1, 0.1], [5.1, 4.1, 0.1]], np.float32)  # two voxels apart
    combined, separate = SemanticVoxelMap(0.2, 3), SemanticVoxelMap(0.2, 3)
    for _ in range(2):
        combined.integrate(pts, np.eye(4), probs, mask)
        separate.integrate(pts, np.eye(4), cam, np.array([True, False]))  # camera: point 0
        separate.label(pts, np.eye(4), lidar, np.ones(2, bool))  # then the LiDAR's, both
    # hand: (0.7 * 0.2)^2, (0.2 * 0.6)^2, (0.1 * 0.2)^2 = 0.0196, 0.0144, 0.0004 -> / 0.0344
    want0 = np.array([0.0196, 0.0144, 0.0004]) / 0.0344
    want1 = np.array([0.01, 0.01, 0.64]) / 0.66  # 0.1^2, 0.1^2, 0.8^2
    for m in (combined, separate):
        _, q = m.lookup(pts)
        np.testing.assert_allclose(q.probabilities[0], want0, atol=2e-3)
        np.testing.assert_allclose(q.probabilities[1], want1, atol=2e-3)
        assert q.labels.tolist() == [0, 2]
