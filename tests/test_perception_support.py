"""LiDAR support from the scans around a keyframe (mapweave.perception.support).

Synthetic scenes with known positions (a plate in front of a wall, a pole beside a text line),
and one simulator check: a sign of the urban-canyon world rendered by the simulator's camera at
a known distance, with LiDAR returns ray-cast in the same world, is read by the real OCR and
placed within 0.5 m of the sign's true centre.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import look_at
from mapweave.perception.landmarks import LandmarkBuilder, unique_voxels
from mapweave.perception.ocr import TextRecord
from mapweave.perception.support import PendingImage, SupportBuffer
from mapweave.sim.camera import default_T_cam_lidar, pinhole
from mapweave.types import Landmark

CAM = pinhole(512, 384, 80.0, default_T_cam_lidar(pitch_down_deg=0.0, t_lidar_cam=(0, 0, 0)))


def plane(x, y0, y1, z0, z1, step):
    """Points on the plane x = const (LiDAR frame: x forward, y left, z up)."""
    ys, zs = np.meshgrid(np.arange(y0, y1 + 1e-9, step), np.arange(z0, z1 + 1e-9, step))
    return np.stack([np.full(ys.size, x), ys.ravel(), zs.ravel()], axis=1)


def box_px(points):
    """Pixel bounds of LiDAR-frame points in CAM (the text box of a plate)."""
    from mapweave.perception.projection import project_to_image

    uv, _, ok = project_to_image(points, CAM)
    uv = uv[ok]
    return (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max())


def record(text, box):
    poly = np.array([[box[0], box[1]], [box[2], box[1]], [box[2], box[3]], [box[0], box[3]]])
    return TextRecord(text, 0.99, 0.0, 0.0, poly.astype(np.float32), tuple(box))


def test_unique_voxels_keeps_one_point_per_cell():
    pts = np.array([[0.01, 0.01, 0.0], [0.02, 0.05, 0.0], [0.15, 0.0, 0.0], [0.0, 0.0, -0.01]])
    assert unique_voxels(pts, 0.1).tolist() == [0, 2, 3]
    assert unique_voxels(pts, 0.0).tolist() == [0, 1, 2, 3]


def test_sign_without_returns_in_its_own_scan_is_placed_from_a_later_one():
    sign = plane(10.0, -0.6, 0.6, -0.2, 0.2, 0.05)  # centre (10, 0, 0)
    wall = plane(18.0, -8, 8, -3, 3, 0.1)
    buf = SupportBuffer(before=1.0, after=2.0)
    builder = LandmarkBuilder(min_fraction=0.25, voxel=0.1)
    T0 = np.eye(4)
    buf.add_scan(0.0, wall, T0)  # the keyframe's own scan misses the plate
    sink: list[Landmark] = []
    box = box_px(sign)
    buf.defer(PendingImage(0.0, T0, CAM, [record("MAIN ST", box)], [], 3, sink))
    alone = buf.place(buf.pending[0], builder)
    assert [lm.position[0] for lm in alone] == pytest.approx([18.0], abs=0.05)  # the wall
    T1 = np.eye(4)
    T1[0, 3] = 4.0  # 1 s later, 4 m closer: the plate is hit; points given in that scan's frame
    buf.add_scan(1.0, sign - T1[:3, 3], T1)
    assert buf.ready(1.5) == [] and len(buf.ready(2.0)) == 1
    lm = buf.place(PendingImage(0.0, T0, CAM, [record("MAIN ST", box)], [], 3, sink), builder)
    assert len(lm) == 1 and lm[0].text == "MAIN ST" and lm[0].keyframe == 3
    np.testing.assert_allclose(lm[0].position, (10.0, 0.0, 0.0), atol=0.05)


def test_buffer_keeps_only_the_window_and_what_pending_images_need():
    buf = SupportBuffer(before=1.0, after=1.0)
    for t in range(6):
        buf.add_scan(float(t), np.zeros((1, 3)), np.eye(4))
    assert [t for t, _ in buf.scans] == [4.0, 5.0]
    buf.defer(PendingImage(5.0, np.eye(4), CAM, [], [], 0, []))
    for t in range(6, 9):
        buf.add_scan(float(t), np.zeros((1, 3)), np.eye(4))
    assert buf.scans[0][0] == 4.0  # still needed by the image at 5 s
    assert len(buf.flush()) == 1 and not buf.pending


def test_text_line_beside_a_nearer_object_is_dropped_as_occluded():
    sign = plane(10.0, -1.0, 1.0, -0.2, 0.2, 0.05)
    left = plane(10.0, 0.25, 1.0, -0.2, 0.2, 0.05)  # the visible part of the plate: 'RAL HALL'
    pole = plane(7.0, 0.3, 0.4, -2.0, 2.0, 0.05)  # a pole just beside it, 3 m nearer
    wall = plane(14.0, -6, 6, -3, 3, 0.1)
    builder = LandmarkBuilder(min_fraction=0.25, voxel=0.1)
    for occluder, kept in ((np.zeros((0, 3)), 1), (pole, 0)):
        buf = SupportBuffer(before=0.0, after=0.0, occluder_margin=1.0)
        buf.add_scan(0.0, np.concatenate([sign, wall, occluder]), np.eye(4))
        item = PendingImage(0.0, np.eye(4), CAM, [record("RALHALL", box_px(left))], [], 0, [])
        assert len(buf.place(item, builder)) == kept
    buf.occluder_margin = -1.0  # off: the fragment is kept
    item = PendingImage(0.0, np.eye(4), CAM, [record("RALHALL", box_px(left))], [], 0, [])
    assert len(buf.place(item, builder)) == 1


def test_plate_below_the_lidar_view_is_placed_on_the_wall_around_it():
    plate = plane(12.0, -0.3, 0.3, -0.2, 0.2, 0.05)  # centre (12, 0, 0): where the text is
    wall = plane(12.0, -6, 6, 1.5, 5.0, 0.1)  # the LiDAR sees the wall only from 1.5 m up
    tree = plane(8.0, 2.5, 3.5, -1.0, 3.0, 0.1)  # something nearer, off to the side
    builder = LandmarkBuilder(min_fraction=0.25, voxel=0.1)
    found = {}
    for facade in (True, False):
        buf = SupportBuffer(before=0.0, after=0.0, facade=facade)
        buf.add_scan(0.0, np.concatenate([wall, tree]), np.eye(4))
        item = PendingImage(0.0, np.eye(4), CAM, [record("23", box_px(plate))], [], 0, [])
        found[facade] = buf.place(item, builder)
    assert found[False] == [] and len(found[True]) == 1
    assert found[True][0].text == "23" and found[True][0].kind == "text"
    np.testing.assert_allclose(found[True][0].position, (12.0, 0.0, 0.0), atol=0.05)
    buf = SupportBuffer(before=0.0, after=0.0, facade=True)  # letters (often on a pole): none
    buf.add_scan(0.0, wall, np.eye(4))
    item = PendingImage(0.0, np.eye(4), CAM, [record("STOP", box_px(plate))], [], 0, [])
    assert buf.place(item, builder) == []


def test_no_wall_plane_no_fallback():
    box = box_px(plane(12.0, -0.3, 0.3, -0.2, 0.2, 0.05))
    rng = np.random.default_rng(0)
    bush = rng.uniform((10, -2, 1), (14, 2, 4), (400, 3))  # a volume, not a plane
    buf = SupportBuffer(before=0.0, after=0.0, facade=True)
    buf.add_scan(0.0, bush, np.eye(4))
    item = PendingImage(0.0, np.eye(4), CAM, [record("23", box)], [], 0, [])
    assert buf.place(item, LandmarkBuilder(min_fraction=0.25, voxel=0.1)) == []


def _lidar_scan(world, T_world_lidar, az=35.0, el=25.0, step=0.25):
    """Ray-cast returns on a regular fan (a dense scanner), in the LiDAR frame."""
    from mapweave.sim.raycast import cast_rays

    a, e = np.meshgrid(np.radians(np.arange(-az, az, step)), np.radians(np.arange(-el, el, step)))
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    dw = d @ T_world_lidar[:3, :3].T
    t, _ = cast_rays(world, T_world_lidar[:3, 3], dw, 60.0)
    hit = np.isfinite(t)
    return d[hit] * t[hit, None]


@pytest.mark.parametrize(("text", "distance"), [("HALL A", 9.0), ("BOOKS", 10.0)])
def test_simulated_sign_at_known_distance_is_read_and_placed_within_half_a_metre(text, distance):
    from mapweave.eval.landmarks import edit_distance, eval_text
    from mapweave.perception.ocr import RapidOcrRecognizer
    from mapweave.sim.camera import AutoExposure, pixel_rays, render
    from mapweave.sim.scenarios import build_scene

    world = build_scene("urban-canyon", 0).world
    sign = next(s for s in world.signs if s["text"] == text)
    c, n = np.asarray(sign["position"], float), np.asarray(sign["facing"], float)
    cam = pinhole(512, 384, 80.0, default_T_cam_lidar())
    T_world_cam = look_at(c + distance * n + (0.0, 0.0, 1.0), c)
    r = render(world, cam, T_world_cam, pixel_rays(cam))
    image = AutoExposure().expose(r["radiance"], np.random.default_rng(0))
    texts = [
        t for t in RapidOcrRecognizer(min_confidence=0.8).read(image) if len(eval_text(t.text))
    ]
    T_world_lidar = T_world_cam @ cam.T_cam_lidar
    buf = SupportBuffer(before=0.0, after=0.0)
    buf.add_scan(0.0, _lidar_scan(world, T_world_lidar), T_world_lidar)
    item = PendingImage(0.0, T_world_lidar, cam, texts, [], 0, [])
    lms = buf.place(item, LandmarkBuilder(min_fraction=0.25, voxel=0.1))
    best = [lm for lm in lms if edit_distance(eval_text(lm.text), eval_text(text)) <= 1]
    assert best, [t.text for t in texts]
    assert np.linalg.norm(best[0].position - c) < 0.5
