"""Landmarks: robust 3D position from LiDAR points in a box, merging of sightings, landmarks.json.

The scenes are synthetic: points sampled on a sign and on a wall behind it, projected with a
pinhole written out here (LiDAR x forward, y left, z up), so the true positions are known.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mapweave.config import LandmarksConfig
from mapweave.errors import InputError
from mapweave.perception.descriptor import DescriptorEncoder
from mapweave.perception.detection import Detection
from mapweave.perception.landmarks import (
    LandmarkBuilder,
    LandmarkMerger,
    load_landmarks,
    locate_box,
    nearest_depth_cluster,
    save_landmarks,
)
from mapweave.perception.ocr import TextRecord

F, CX, CY = 500.0, 320.0, 240.0


def project(points):
    x, y, z = points.T
    uv = np.stack([CX - F * y / x, CY - F * z / x], axis=1)
    return uv, x > 0.1


def plane(x, y0, y1, z0, z1, step):
    ys, zs = np.meshgrid(np.arange(y0, y1 + 1e-9, step), np.arange(z0, z1 + 1e-9, step))
    return np.stack([np.full(ys.size, x), ys.ravel(), zs.ravel()], axis=1)


def box_of(points, margin_px=15.0):
    uv, _ = project(points)
    return (
        uv[:, 0].min() - margin_px,
        uv[:, 1].min() - margin_px,
        uv[:, 0].max() + margin_px,
        uv[:, 1].max() + margin_px,
    )


@pytest.fixture
def scene():
    rng = np.random.default_rng(1)
    sign = plane(8.0, -0.5, 0.5, 0.0, 0.6, 0.05)  # centre (8, 0, 0.3)
    wall = plane(20.0, -10, 10, -2, 4, 0.1)
    stray = np.array([[3.0, 0.0, 0.11], [3.1, 0.01, 0.1]])  # two points of dust / a wire
    pts = np.concatenate([sign, wall, stray]) + rng.normal(0, 0.01, (len(sign) + len(wall) + 2, 3))
    return pts, box_of(sign)


def test_sign_in_front_of_a_wall_is_placed_on_the_sign(scene):
    pts, box = scene
    uv, valid = project(pts)
    pos, n = locate_box(pts, uv, valid, box, min_points=3)
    np.testing.assert_allclose(pos, [8.0, 0.0, 0.3], atol=0.05)
    assert n > 100
    inside = (uv[:, 0] > box[0]) & (uv[:, 0] < box[2]) & (uv[:, 1] > box[1]) & (uv[:, 1] < box[3])
    assert np.linalg.norm(pts[inside], axis=1).mean() > 10  # a mean would land behind the sign


def test_box_with_only_background_and_empty_box():
    wall = plane(20.0, -5, 5, -1, 3, 0.1)
    uv, valid = project(wall)
    pos, _ = locate_box(wall, uv, valid, (300, 200, 340, 240))
    assert pos[0] == pytest.approx(20.0)
    assert locate_box(wall, uv, valid, (1000, 1000, 1010, 1010)) is None
    assert locate_box(wall, uv, np.zeros(len(wall), bool), (300, 200, 340, 240)) is None


def test_nearest_depth_cluster_hand_computed():
    d = np.array([20.1, 8.0, 3.0, 8.2, 20.0, 8.1, 19.9])
    assert sorted(nearest_depth_cluster(d, gap=0.5, min_points=3)) == [1, 3, 5]
    assert sorted(nearest_depth_cluster(d, gap=0.5, min_points=1)) == [2]
    assert nearest_depth_cluster(d, gap=0.5, min_points=4) is None


def test_builder_makes_text_and_object_landmarks_in_the_world_frame(scene):
    pts, box = scene
    uv, valid = project(pts)
    text = TextRecord("Room B-214", 0.93, 12.0, 2.0, np.zeros((4, 2), np.float32), box)
    far = Detection("car", 0.8, (1000, 1000, 1100, 1100))  # outside the image: no support
    T = np.eye(4)
    T[:3, 3] = [100.0, 50.0, 2.0]
    enc = DescriptorEncoder()
    lms = LandmarkBuilder(enc).build(
        pts, uv, valid, texts=[text], detections=[far], stamp=12.0, keyframe=4, T_world_lidar=T
    )
    assert len(lms) == 1
    lm = lms[0]
    assert (lm.kind, lm.label, lm.text, lm.keyframe, lm.frame_id) == (
        "text",
        "Room B-214",
        "Room B-214",
        4,
        "map",
    )
    np.testing.assert_allclose(lm.position, [108.0, 50.0, 2.3], atol=0.05)
    assert lm.confidence == 0.93 and lm.stamp == 12.0
    np.testing.assert_allclose(lm.descriptor, enc.encode("text", "Ro0m B-214"), atol=1e-6)
    with pytest.raises(InputError, match="uv"):
        LandmarkBuilder().build(pts, uv[:-1], valid)


def _lm(text, x, conf, kind="text"):
    enc = DescriptorEncoder()
    from mapweave.types import Landmark

    return Landmark(
        kind=kind,
        label=text,
        text=text,
        position=np.array([x, 0.0, 0.0]),
        descriptor=enc.encode("text", text),
        confidence=conf,
        stamp=x,
        keyframe=int(x),
    )


def test_repeated_sightings_merge_with_confidence_weights():
    m = LandmarkMerger.from_config(LandmarksConfig(merge_similarity=0.8, merge_distance=1.0))
    assert m.add_all(
        [_lm("Ro0m B-214", 8.2, 0.6), _lm("Room B-214", 8.0, 0.9), _lm("Room B-214", 8.3, 0.5)]
    ) == [0, 0, 0]
    lm = m.landmarks[0]
    # (0.6 * 8.2 + 0.9 * 8.0 + 0.5 * 8.3) / (0.6 + 0.9 + 0.5) = 8.135
    assert lm.position[0] == pytest.approx(8.135)
    assert lm.observations == 3 and lm.confidence == pytest.approx(2.0 / 3)
    assert lm.text == "Room B-214" and lm.stamp == 8.2  # most confident text, first sighting
    assert np.linalg.norm(lm.descriptor) == pytest.approx(1.0, abs=1e-6)


def test_merger_can_start_from_loaded_landmarks():
    m = LandmarkMerger(landmarks=[_lm("EXIT", 3.0, 0.8)])
    assert m.add(_lm("EX1T", 3.4, 0.8)) == 0
    assert m.landmarks[0].position[0] == pytest.approx(3.2) and m.landmarks[0].observations == 2


def test_different_text_or_far_sightings_stay_apart():
    m = LandmarkMerger(min_similarity=0.8, max_distance=1.0)
    idx = m.add_all(
        [
            _lm("214", 8.0, 0.9),
            _lm("241", 8.1, 0.9),
            _lm("214", 15.0, 0.9),
            _lm("214", 8.1, 0.9, kind="object"),
        ]
    )
    assert idx == [0, 1, 2, 3]


def test_landmarks_json_round_trip(tmp_path):
    enc = DescriptorEncoder()
    lms = [_lm("Room B-214", 8.0, 0.9), _lm("EXIT", 3.0, 0.7)]
    lms[1].box = (1.0, 2.0, 3.0, 4.0)
    path = tmp_path / "session" / "landmarks.json"
    save_landmarks(path, lms, descriptor_params=enc.params())
    assert [p.name for p in path.parent.iterdir()] == ["landmarks.json"]  # no temp files left
    doc = json.loads(path.read_text())
    assert doc["format_version"] == 1 and doc["landmarks"][1]["id"] == 1
    back = load_landmarks(path)
    assert back.descriptor_params == enc.params()
    for a, b in zip(lms, back.landmarks, strict=True):
        assert (a.kind, a.label, a.text, a.keyframe, a.box) == (
            b.kind,
            b.label,
            b.text,
            b.keyframe,
            b.box,
        )
        np.testing.assert_allclose(a.position, b.position)
        np.testing.assert_allclose(a.descriptor, b.descriptor, atol=1e-6)


@pytest.mark.parametrize(
    "edit,field",
    [
        (lambda d: d.update(format_version=99), "format_version"),
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d["landmarks"][0].pop("position"), "landmarks[0].position"),
        (lambda d: d["landmarks"][0].update(position=[1, 2]), "landmarks[0].position"),
        (lambda d: d["landmarks"][0].update(confidence=1.5), "landmarks[0].confidence"),
        (lambda d: d["landmarks"][0].update(kind="tree"), "landmarks[0].kind"),
        (lambda d: d["landmarks"][0].update(keyframe=True), "landmarks[0].keyframe"),
        (lambda d: d["landmarks"][0].update(descriptor=[1.0, "x"]), "landmarks[0].descriptor"),
    ],
)
def test_bad_landmark_files_raise_input_errors_naming_the_field(tmp_path, edit, field):
    path = tmp_path / "landmarks.json"
    save_landmarks(path, [_lm("EXIT", 3.0, 0.7)])
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as e:
        load_landmarks(path)
    assert e.value.field == field and e.value.path == path


def test_unreadable_landmark_files(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        load_landmarks(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_landmarks(tmp_path / "bad.json")
