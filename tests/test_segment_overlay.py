"""``mapweave segment``: LiDAR classes painted into camera images (perception.lidar_overlay,
report.segment_overlay): hand-built cameras and folders, and the real KITTI object frames."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.errors import InputError
from mapweave.perception.lidar_overlay import overlay_classes, paint_points
from mapweave.types import CameraModel

#: LiDAR (x forward, y left, z up) -> camera optical (x right, y down, z forward)
T_CAM_LIDAR = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)


def _camera(w=64, h=48, f=50.0):
    K = [[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]]
    return CameraModel(w, h, K, T_cam_lidar=T_CAM_LIDAR)


def test_paint_points_near_on_top_and_alpha():
    img = np.full((5, 5, 3), 100, np.uint8)
    uv = np.array([[2.0, 2.0], [2.4, 2.4]])  # both round to pixel (2, 2)
    out = paint_points(img, uv, np.array([[255, 0, 0], [0, 0, 255]]), radius=0, alpha=1.0)
    assert out[2, 2].tolist() == [0, 0, 255]  # the later (nearer) point wins
    assert (out[0, 0] == 100).all()
    half = paint_points(img, uv[:1], np.array([[200, 0, 0]]), radius=1, alpha=0.5)
    assert half[1:4, 1:4, 0].tolist() == [[150] * 3] * 3 and half[1, 1, 1] == 50
    with pytest.raises(InputError, match="alpha"):
        paint_points(img, uv, np.zeros((2, 3)), alpha=2.0)


def test_overlay_hand_built_camera_and_occlusion():
    cam = _camera()
    # 10 m ahead on the axis -> the principal point; 2 m left of it -> u = cx - 50 * 2 / 10;
    # a point behind the first (same ray, 20 m) is hidden; one behind the camera is dropped
    pts = np.array([[10.0, 0, 0], [10.0, 2.0, 0], [20.0, 0, 0], [-5.0, 0, 0]])
    ids = np.array([0, 13, 2, 5])
    lut = np.zeros((256, 3), np.uint8)
    lut[0], lut[13], lut[2] = (128, 64, 128), (0, 0, 142), (70, 70, 70)
    img = np.zeros((48, 64, 3), np.uint8)
    ov = overlay_classes(img, cam, pts, ids, lut, radius=0, alpha=1.0)
    assert ov.in_view == 3 and sorted(ov.index.tolist()) == [0, 1]
    uv = dict(zip(ov.index.tolist(), ov.uv.tolist(), strict=True))
    np.testing.assert_allclose(uv[0], [31.5, 23.5])
    np.testing.assert_allclose(uv[1], [31.5 - 10.0, 23.5])
    assert ov.image[24, 32].tolist() == [128, 64, 128]  # (31.5, 23.5) rounds to (32, 24)
    assert ov.image[24, 22].tolist() == [0, 0, 142]
    every = overlay_classes(img, cam, pts, ids, lut, radius=0, occlusion=False)
    assert sorted(every.index.tolist()) == [0, 1, 2]
    with pytest.raises(InputError, match="calibration says"):
        overlay_classes(np.zeros((10, 10, 3), np.uint8), cam, pts, ids, lut)
    with pytest.raises(InputError, match="classes for"):
        overlay_classes(img, cam, pts, ids[:2], lut)


def _object_folder(root: Path, calib_text: str) -> Path:
    """A one-frame KITTI-object folder: a wall of points 8 m ahead, a grey image, ``calib``."""
    import cv2

    for sub in ("velodyne", "image_2", "calib"):
        (root / sub).mkdir(parents=True)
    y, z = np.meshgrid(np.linspace(-4, 4, 120), np.linspace(-1.5, 1.5, 40))
    pts = np.c_[np.full(y.size, 8.0), y.ravel(), z.ravel(), np.full(y.size, 0.3)]
    pts.astype("<f4").tofile(root / "velodyne" / "000000.bin")
    cv2.imwrite(str(root / "image_2" / "000000.png"), np.full((120, 200, 3), 90, np.uint8))
    (root / "calib" / "000000.txt").write_text(calib_text)
    return root


def _calib(p2: str) -> str:
    return f"P2: {p2}\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n"


GOOD_P2 = "100 0 99.5 0 0 100 59.5 0 0 0 1 0"


def test_segment_command_on_a_hand_built_folder(tmp_path, capsys):
    data = _object_folder(tmp_path / "frames", _calib(GOOD_P2))
    out = tmp_path / "pics"
    assert main(["segment", str(data), "--out", str(out), "--segmenter", "urban", "--json"]) == 0
    text = capsys.readouterr().out  # the log (the model's sensor is not the wall's) goes first
    doc = json.loads(text[re.search(r"^\{$", text, re.M).start() :])
    assert doc == json.loads((out / "overlay.json").read_text())
    assert doc["format"] == "mapweave.segment_overlay" and doc["labelset"] == "cityscapes19"
    [frame] = doc["frames"]
    # the wall spans u = 99.5 +- 100 * 4 / 8 (50 px each side) and v = 59.5 +- 18.75: all of it
    # is in view (4800 points), and a flat wall hides none of itself
    assert frame["points"] == 4800 and frame["in_view"] == 4800
    assert frame["drawn"] > 4000 and sum(frame["classes"].values()) == frame["drawn"]
    import cv2

    pic = cv2.imread(str(out / "000000.png"))
    assert pic.shape[1] == 200 and pic.shape[0] > 120  # the legend strip below the image
    assert (pic[:120, 60:140] != 90).any(axis=2).mean() > 0.3  # painted where the wall is
    assert (pic[:30, :40] == 90).all()  # and not above / beside it
    # an existing folder needs --overwrite; a folder inside the input is refused
    assert main(["segment", str(data), "--out", str(out), "--segmenter", "urban"]) == 2
    assert main(["segment", str(data), "--out", str(data / "x"), "--segmenter", "urban"]) == 2


@pytest.mark.parametrize(
    "p2, what",
    [("100 0 99.5 0 0 100 59.5 0 0 0 1", "P2"), ("100 0 99.5 0 0 100 59.5 0 0 0 1 nan", "P2")],
)
def test_bad_calibration_names_file_and_field(tmp_path, p2, what):
    from mapweave.report.segment_overlay import segment_to_images

    data = _object_folder(tmp_path / "frames", _calib(p2))
    with pytest.raises(InputError, match=r"000000\.txt \[P2\].*12 finite numbers") as e:
        segment_to_images(data, tmp_path / "pics", model="urban")
    assert e.value.field == what and e.value.path.name == "000000.txt"
    assert not (tmp_path / "pics").exists()  # nothing half-written


def test_missing_calibration_key(tmp_path):
    from mapweave.report.segment_overlay import segment_to_images

    data = _object_folder(tmp_path / "frames", f"P2: {GOOD_P2}\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(InputError, match=r"\[Tr_velo_to_cam\]: missing Tr_velo_to_cam"):
        segment_to_images(data, tmp_path / "pics", model="urban")


@pytest.mark.realdata
def test_real_kitti_frames(kitti_object, tmp_path):
    """The real object frames: the calibration parsed right (one point by hand: the KITTI
    devkit's P2 @ R0_rect @ Tr_velo_to_cam of frame 000000, worked out on paper from its
    calib file's numbers), every drawn point inside the image, in front of the camera."""
    from mapweave.io.kitti import KittiObjectReader
    from mapweave.report.segment_overlay import segment_to_images

    reader = KittiObjectReader(kitti_object)
    cam = reader.camera_model(0)
    lut = np.zeros((256, 3), np.uint8)
    img = np.zeros((cam.height, cam.width, 3), np.uint8)
    ov = overlay_classes(img, cam, np.array([[10.0, 0.0, -1.0]]), np.array([0]), lut)
    np.testing.assert_allclose(ov.uv[0], [606.64, 245.22], atol=0.05)
    np.testing.assert_allclose(ov.depth[0], 9.6776, atol=1e-3)  # z in camera 2 (P2's b_z)

    run = segment_to_images(kitti_object, tmp_path / "pics")  # auto: the HDL-64E's model
    assert run.model == "urban_hdl64" and run.labelset == "cityscapes19"
    assert [f.file for f in run.frames] == ["000000.png", "000001.png", "000002.png"]
    for i, f in enumerate(run.frames):
        scan, cam = reader[i], reader.camera_model(i)  # the frames differ in size
        o = overlay_classes(
            reader.camera_frame(i).image, cam, scan.points, np.zeros(len(scan), np.int64), lut
        )
        assert f.points == len(scan) and f.in_view == o.in_view and f.drawn == len(o.ids)
        assert 15_000 < f.in_view < 25_000 and 0.6 * f.in_view < f.drawn <= f.in_view
        assert (o.uv >= -0.5).all() and (o.uv[:, 0] < cam.width - 0.5).all()
        assert (o.uv[:, 1] < cam.height - 0.5).all() and (o.depth >= 0.5).all()
    doc = json.loads((tmp_path / "pics" / "overlay.json").read_text())
    assert [f["drawn"] for f in doc["frames"]] == [f.drawn for f in run.frames]


def test_simulated_bag_points_land_on_their_class(sim_bag, tmp_path):
    """A simulated bag (camera info + tf from the bag): each visible LiDAR point, painted
    with its simulator label, falls on a pixel of the same class in the simulator's label
    image (ground truth neither the projection nor the calibration produced). Measured 97.5 %
    of ~510 drawn points a frame (the scan's mid-time and the image are 23 ms apart)."""
    from mapweave.io.registry import open_input
    from mapweave.report.segment_overlay import _scans_with_images, segment_to_images

    reader = open_input(sim_bag)
    truth = reader.label_images()
    point_truth = reader.point_labels()  # labels.npz: the bag's PointCloud2 has none (issue 16)
    lut = np.zeros((256, 3), np.uint8)
    agree = drawn = pairs = 0
    for scan, image in _scans_with_images(reader):
        if image is None:
            continue
        pairs += 1
        ids = point_truth.at(scan.stamp, len(scan.points))
        ov = overlay_classes(image.image, image.camera, scan.points, ids, lut)
        u, v = (np.floor(ov.uv + 0.5).astype(int)).T
        agree += int((truth.at(image.stamp)[v, u] == ov.ids).sum())
        drawn += len(ov.ids)
    assert pairs >= 10 and drawn > 100 * pairs
    assert agree / drawn > 0.85
    run = segment_to_images(sim_bag, tmp_path / "pics", model="urban", every=5)
    assert len(run.frames) == len(range(0, pairs, 5)) and run.labelset == "cityscapes19"
    assert all((tmp_path / "pics" / f.file).is_file() and f.drawn > 100 for f in run.frames)


def test_input_without_camera_images(tmp_path, capsys):
    import shutil

    data = _object_folder(tmp_path / "frames", _calib(GOOD_P2))
    shutil.rmtree(data / "image_2")
    assert (
        main(["segment", str(data), "--out", str(tmp_path / "pics"), "--segmenter", "urban"]) == 2
    )
    assert "no scan has a camera frame" in capsys.readouterr().err
    assert not (tmp_path / "pics").exists()


def test_auto_with_no_fitting_model(tmp_path):
    """The hand-built wall is no sensor a shipped model serves: auto refuses, naming what it
    saw, before writing anything."""
    from mapweave.report.segment_overlay import segment_to_images

    data = _object_folder(tmp_path / "frames", _calib(GOOD_P2))
    with pytest.raises(InputError, match="no shipped point segmentation model fits") as e:
        segment_to_images(data, tmp_path / "pics")
    assert e.value.field == "--segmenter" and not (tmp_path / "pics").exists()
