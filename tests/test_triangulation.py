"""Multi-view triangulation of text without LiDAR support (mapweave.perception.triangulation).

Hand-computed ray geometry: a known point seen by pinhole cameras at known poses (pixels worked
out below by hand), the rejections (parallax, residual, behind a camera, depth range, bad
input), grouping and attaching to a LiDAR landmark; one simulator check: a sign of the
urban-canyon world rendered by the simulator's camera from two poses, with no LiDAR at all, read
by the real OCR and triangulated within 0.5 m of its true centre.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import look_at
from mapweave.errors import InputError
from mapweave.perception.descriptor import DescriptorEncoder
from mapweave.perception.landmarks import load_landmarks, save_landmarks
from mapweave.perception.text_triangulator import TextTriangulator
from mapweave.perception.triangulation import TextSighting, closest_point, triangulate
from mapweave.types import Landmark

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
# optical frame looking along world +x: x_cam = -y_world, y_cam = -z_world, z_cam = +x_world
R_FWD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
ENC = DescriptorEncoder()


def pose(centre, R=R_FWD):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, centre
    return T


def sighting(text, centre, pixel, *, h=10.0, conf=0.95, kf=0, R=R_FWD):
    """A text line of box height ``h`` px centred on ``pixel``, camera at ``centre``."""
    u, v = pixel
    box = (u - 2 * h, v - h / 2, u + 2 * h, v + h / 2)
    desc = ENC.encode("text", text)
    return TextSighting(text, desc, conf, kf, float(kf), box, pose(centre, R), K)


# P = (10, 1, 2). From c1 = (0, -2, 0): P - c1 = (10, 3, 2) -> camera (-3, -2, 10) ->
# u = 500 * -0.3 + 320 = 170, v = 500 * -0.2 + 240 = 140. From c2 = (0, 3, 0): P - c2 =
# (10, -2, 2) -> camera (2, -2, 10) -> (420, 140). From c3 = (2, 1, 0): (8, 0, 2) -> (0, -2, 8)
# -> (320, 115). Parallax c1/c2: cos = 98 / sqrt(113 * 108) -> 27.5 deg.
P = np.array([10.0, 1.0, 2.0])
V1 = ((0.0, -2.0, 0.0), (170.0, 140.0))
V2 = ((0.0, 3.0, 0.0), (420.0, 140.0))
V3 = ((2.0, 1.0, 0.0), (320.0, 115.0))


def test_closest_point_of_two_crossing_lines_hand_computed():
    # x axis and the line through (0, 0, 2) along y: closest point halfway, (0, 0, 1)
    p = closest_point([[0, 0, 0], [0, 0, 2]], [[1, 0, 0], [0, 3, 0]])
    assert np.allclose(p, [0.0, 0.0, 1.0])


def test_known_point_from_two_and_three_views():
    fit = triangulate([sighting("HALL", *V1), sighting("HALL", *V2)])
    assert fit.ok, fit.reason
    assert np.allclose(fit.point, P, atol=1e-9)
    assert fit.parallax_deg == pytest.approx(np.degrees(np.arccos(98 / np.sqrt(113 * 108))))
    assert np.allclose(fit.depths, [10.0, 10.0]) and fit.residuals_px.max() < 1e-6
    fit3 = triangulate([sighting("HALL", *v) for v in (V1, V2, V3)])
    assert fit3.ok and np.allclose(fit3.point, P, atol=1e-9)
    assert np.allclose(fit3.depths, [10.0, 10.0, 8.0])


def test_small_parallax_is_rejected():
    # cameras 0.1 m apart 10 m from P: ~0.6 deg between the rays
    near = ((0.0, 0.9, 0.0), (320.0 - 500 * 0.01, 140.0))  # P - c = (10, 0.1, 2)
    far = ((0.0, 1.0, 0.0), (320.0, 140.0))
    fit = triangulate([sighting("A1", *near), sighting("A1", *far)])
    assert not fit.ok and "parallax" in fit.reason
    assert fit.parallax_deg == pytest.approx(np.degrees(np.arctan2(0.1, np.hypot(10, 2))), 0.01)


def test_large_residual_is_rejected_and_the_outlier_left_out_of_the_group():
    bad = (V3[0], (V3[1][0] + 12.0, V3[1][1]))  # 12 px off
    views = [sighting("HALL", *V1, kf=0), sighting("HALL", *V2, kf=1), sighting("HALL", *bad, kf=2)]
    fit = triangulate(views)
    assert not fit.ok and "residual" in fit.reason
    subsets = TextTriangulator().consistent_subsets(views)
    assert len(subsets) == 1
    kept, fit = subsets[0]
    assert sorted(s.keyframe for s in kept) == [0, 1] and np.allclose(fit.point, P)


def test_point_behind_a_camera_is_rejected():
    # camera B at (20, 4, 0) looking +x; its ray's backward extension passes through P:
    # direction (P - B) = (-10, -3, 2) reversed = (10, 3, -2) -> camera (-3, 2, 10) -> (170, 340)
    behind = ((20.0, 4.0, 0.0), (170.0, 340.0))
    fit = triangulate([sighting("HALL", *V1), sighting("HALL", *behind)])
    assert np.allclose(fit.point, P) and not fit.ok and fit.reason == "behind a camera"


def test_depth_beyond_the_landmark_range_is_rejected():
    fit = triangulate([sighting("HALL", *V1), sighting("HALL", *V2)], max_depth=9.0)
    assert not fit.ok and "depth" in fit.reason


def test_bad_inputs_give_reasons_not_tracebacks():
    assert "at least 2" in triangulate([sighting("HALL", *V1)]).reason
    assert "at least 2" in triangulate([]).reason
    nan = sighting("HALL", V2[0], (np.nan, 140.0))
    fit = triangulate([sighting("HALL", *V1), nan])
    assert not fit.ok and "finite" in fit.reason
    assert TextTriangulator().resolve([nan, sighting("HALL", *V1)], []) == ({}, [])
    same = triangulate([sighting("HALL", *V1), sighting("HALL", *V1)])  # identical rays
    assert not same.ok and "parallel" in same.reason
    with pytest.raises(InputError, match="at least 2"):
        closest_point([[0, 0, 0]], [[1, 0, 0]])
    with pytest.raises(InputError, match="finite"):
        closest_point([[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [np.nan, 0, 0]])
    with pytest.raises(InputError, match="zero length"):
        closest_point([[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [0, 0, 0]])
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        closest_point([[0, 0]], [[1, 0]])


def _view(point, centre, height=0.2, kf=0, text="30"):
    """The sighting of a ``height`` m plate at ``point`` from a forward camera at ``centre``."""
    pc = R_FWD.T @ (np.asarray(point, float) - centre)
    u, v = K[0, 0] * pc[0] / pc[2] + K[0, 2], K[1, 1] * pc[1] / pc[2] + K[1, 2]
    h = K[1, 1] * height / pc[2]
    return sighting(text, centre, (u, v), h=h, kf=kf)


def test_resolve_groups_by_text_and_splits_two_signs_of_one_text():
    Q = np.array([14.0, -6.0, 2.0])  # a second '30' plate
    c1, c2 = np.array(V1[0]), np.array(V2[0])
    views = [_view(P, c1, kf=0), _view(P, c2, kf=1), _view(Q, c1, kf=0), _view(Q, c2, kf=1)]
    views += [sighting("BOOKS", *V3, kf=2)]  # another text, one view: nothing
    attach, new = TextTriangulator().resolve(views, [])
    assert attach == {}
    pts = sorted((lm.position for lm, _ in new), key=lambda p: p[1])
    assert len(new) == 2 and np.allclose(pts[0], Q) and np.allclose(pts[1], P)
    lm = new[0][0]
    assert lm.source == "triangulated" and lm.text == "30" and lm.observations == 2
    assert lm.confidence == pytest.approx(0.95 * 0.5)


def test_rays_of_one_keyframe_or_of_plates_of_different_size_are_not_paired():
    c1, c2 = np.array(V1[0]), np.array(V2[0])
    same_kf = [_view(P, c1, kf=0), _view(P, c2, kf=0)]
    assert TextTriangulator().consistent_subsets(same_kf) == []
    # the rays cross at P, but the plate looks twice as tall from c2 as it should
    sizes = [_view(P, c1, kf=0), _view(P, c2, height=0.4, kf=1)]
    fit = triangulate(sizes)
    assert not fit.ok and "sizes" in fit.reason


def test_rays_through_a_lidar_landmark_of_the_text_add_observations():
    lidar = Landmark("text", "HALL", P + [0.0, 0.0, 0.2], ENC.encode("text", "HALL"), 0.9, 0.0)
    other = Landmark("text", "BOOKS", P.copy(), ENC.encode("text", "BOOKS"), 0.9, 0.0)
    views = [sighting("HALL", *V1, kf=0), sighting("HALL", *V2, kf=1)]
    attach, new = TextTriangulator(attach_distance=0.5).resolve(views, [other, lidar])
    assert attach == {1: 2} and new == []
    attach, new = TextTriangulator(attach_distance=0.1).resolve(views, [other, lidar])
    assert attach == {} and len(new) == 1  # 0.2 m off the rays: triangulated instead


def test_source_round_trips_and_old_files_load_as_lidar(tmp_path):
    lm = Landmark("text", "16", P, ENC.encode("text", "16"), 0.4, 1.0, source="triangulated")
    save_landmarks(tmp_path / "landmarks.json", [lm])
    assert load_landmarks(tmp_path / "landmarks.json").landmarks[0].source == "triangulated"
    doc = json.loads((tmp_path / "landmarks.json").read_text())
    del doc["landmarks"][0]["source"]  # written before the field existed
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert load_landmarks(tmp_path / "old.json").landmarks[0].source == "lidar"
    doc["landmarks"][0]["source"] = "guess"
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"landmarks\[0\]\.source"):
        load_landmarks(tmp_path / "bad.json")


def test_simulated_sign_without_lidar_is_triangulated_from_two_views():
    from mapweave.eval.landmarks import edit_distance, eval_text
    from mapweave.perception.landmarks import LandmarkBuilder
    from mapweave.perception.ocr import RapidOcrRecognizer
    from mapweave.perception.support import PendingImage, SupportBuffer
    from mapweave.perception.triangulation import sighting_from_box
    from mapweave.sim.camera import AutoExposure, default_T_cam_lidar, pinhole, pixel_rays, render
    from mapweave.sim.scenarios import build_scene

    world = build_scene("urban-canyon", 0).world
    sign = next(s for s in world.signs if s["text"] == "BOOKS")
    c, n = np.asarray(sign["position"], float), np.asarray(sign["facing"], float)
    side = np.cross([0.0, 0.0, 1.0], n)
    cam = pinhole(512, 384, 80.0, default_T_cam_lidar())
    ocr = RapidOcrRecognizer(min_confidence=0.8)
    buf = SupportBuffer(before=0.0, after=0.0)  # no scan at all: nothing supports the text
    sightings = []
    for k, offset in enumerate((-2.0, 2.0)):
        T_world_cam = look_at(c + 9.0 * n + offset * side + (0.0, 0.0, 1.0), c)
        r = render(world, cam, T_world_cam, pixel_rays(cam))
        image = AutoExposure().expose(r["radiance"], np.random.default_rng(k))
        texts = [t for t in ocr.read(image) if edit_distance(eval_text(t.text), "books") <= 1]
        assert texts, "OCR did not read the sign"
        T_world_lidar = T_world_cam @ cam.T_cam_lidar
        unplaced: list = []
        item = PendingImage(float(k), T_world_lidar, cam, texts, [], k, [])
        assert buf.place(item, LandmarkBuilder(), unplaced) == [] and len(unplaced) == 1
        desc = ENC.encode("text", unplaced[0].text)
        sightings.append(sighting_from_box(unplaced[0], desc, k, float(k), cam, T_world_lidar))
    attach, new = TextTriangulator().resolve(sightings, [])
    assert attach == {} and len(new) == 1
    assert np.linalg.norm(new[0][0].position - c) < 0.5


def test_neighbour_crop_holds_the_point_and_the_keyframe_own_crop_comes_first():
    from mapweave.perception.neighbours import NeighbourViews
    from mapweave.types import CameraModel

    cam = CameraModel(640, 480, K, np.zeros(5), np.eye(4))  # camera = LiDAR frame here
    nv = NeighbourViews(offsets=(0.5, 1.0))
    blank = np.zeros((480, 640, 3), np.uint8)
    # flying along +y at 4 m/s: camera 2 m and 4 m before the keyframe at c2 = (0, 3, 0)
    for t, y in ((9.0, -1.0), (9.5, 1.0), (10.0, 3.0)):
        nv.add_image(t, blank, cam, pose((0.0, y, 0.0)))
    kf_box = (410.0, 135.0, 430.0, 145.0)  # P seen from c2 at (420, 140)
    crops = nv.crops_for(kf_box, 10.0, cam, pose(V2[0]))
    assert [c.stamp for c in crops] == [10.0, 9.5, 9.0]
    for c in crops[1:]:
        # P - (0, y, 0) = (10, 1 - y, 2) -> camera (y - 1, -2, 10) -> u = 50 (y - 1) + 320
        y = 1.0 if c.stamp == 9.5 else -1.0
        u, v = 50.0 * (y - 1.0) + 320.0, 140.0
        h, w = c.image.shape[:2]
        assert c.x0 <= u < c.x0 + w and c.y0 <= v < c.y0 + h
        assert w <= nv.max_crop and h <= nv.max_crop
    own = crops[0]
    assert own.x0 <= 410 and own.x0 + own.image.shape[1] >= 430
    assert nv.crops_for(kf_box, 20.0, cam, pose(V2[0])) == []  # nothing buffered that early
    assert nv.crops_for((np.nan, 135.0, 430.0, 145.0), 10.0, cam, pose(V2[0])) == []


def test_simulated_sign_read_at_one_keyframe_gets_its_second_view_from_an_earlier_frame():
    from mapweave.config import MapweaveConfig
    from mapweave.eval.landmarks import edit_distance, eval_text
    from mapweave.perception.stage import LandmarkStage
    from mapweave.sim.camera import AutoExposure, default_T_cam_lidar, pinhole, pixel_rays, render
    from mapweave.sim.scenarios import build_scene
    from mapweave.types import CameraFrame

    world = build_scene("urban-canyon", 0).world
    sign = next(s for s in world.signs if s["text"] == "BOOKS")
    c, n = np.asarray(sign["position"], float), np.asarray(sign["facing"], float)
    side = np.cross([0.0, 0.0, 1.0], n)
    cam = pinhole(512, 384, 80.0, default_T_cam_lidar())
    cfg = MapweaveConfig().landmarks
    cfg.triangulation.neighbour_offsets = [0.5]
    stage = LandmarkStage(cfg)  # no scan is ever added: nothing has LiDAR support
    sink: list = []
    for k, (t, offset) in enumerate(((9.5, -2.5), (10.0, 0.0))):
        T_world_cam = look_at(c + 9.0 * n + offset * side + (0.0, 0.0, 1.0), c)
        r = render(world, cam, T_world_cam, pixel_rays(cam))
        image = AutoExposure().expose(r["radiance"], np.random.default_rng(k))
        frame = CameraFrame(t, image, cam)
        stage.add_image(frame, cam, T_world_cam @ cam.T_cam_lidar)
    stage.detect(frame, cam, 0, T_world_cam @ cam.T_cam_lidar, sink)  # the keyframe: last one
    found = stage.merged()
    assert [(lm.text, lm.source) for lm in sink] == [(lm.text, lm.source) for lm in found]
    lms = [lm for lm in found if edit_distance(eval_text(lm.text), "books") <= 1]
    assert len(lms) == 1 and lms[0].source == "triangulated" and lms[0].observations == 2
    assert np.linalg.norm(lms[0].position - c) < 0.5
    for lm in found:  # anything else triangulated lies on a sign of its text (e.g. a '24')
        same = [
            s["position"]
            for s in world.signs
            if edit_distance(eval_text(s["text"]), eval_text(lm.text)) <= 1
        ]
        assert same and min(np.linalg.norm(np.asarray(same) - lm.position, axis=1)) < 0.5


def test_rays_of_a_placed_sign_attach_one_by_one_and_the_other_plate_is_triangulated():
    Q = np.array([14.0, -6.0, 2.0])  # a second '30' that LiDAR never placed
    c1, c2 = np.array(V1[0]), np.array(V2[0])
    lidar = Landmark("text", "30", P.copy(), ENC.encode("text", "30"), 0.9, 0.0)
    views = [_view(P, c1, kf=0), _view(Q, c1, kf=0), _view(P, c2, kf=1), _view(Q, c2, kf=1)]
    attach, new = TextTriangulator().resolve(views, [lidar])
    assert attach == {0: 2}
    assert len(new) == 1 and np.allclose(new[0][0].position, Q)
