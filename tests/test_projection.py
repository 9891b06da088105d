"""Semantic point cloud (eq. (4)) and segmentation sources, against hand-made and KITTI truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mapweave.config import load_config
from mapweave.errors import CalibrationError, ConfigError, InputError
from mapweave.geometry import make_pose
from mapweave.perception.projection import SemanticProjector, project_to_image
from mapweave.perception.segmentation_source import LabelImageSource
from mapweave.perception.source_registry import source_from_config
from mapweave.types import CameraFrame, CameraModel

# LiDAR x forward, y left, z up -> camera z forward, x right, y down
R_CL = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def camera(dist=()) -> CameraModel:
    return CameraModel(640, 480, K, dist=np.array(dist, float), T_cam_lidar=make_pose(R_CL))


def two_class_map(h=480, w=640, c=4):
    """Class 1 on the left half of the image, class 2 on the right half (probability 0.9)."""
    pm = np.full((h, w, c), 0.1 / (c - 1), np.float32)
    pm[:, : w // 2, 1] = 0.9
    pm[:, w // 2 :, 2] = 0.9
    pm[:, : w // 2, 2] = pm[:, w // 2 :, 1] = 0.1 / (c - 1)
    return pm


def test_hand_projection():
    pts = np.array([[10.0, 0, 0], [10, -1, 0], [10, 0, 1], [-10, 0, 0], [10, 20, 0], [0.05, 0, 0]])
    uv, depth, ok = project_to_image(pts, camera())
    np.testing.assert_allclose(uv[0], [320, 240])
    np.testing.assert_allclose(uv[1], [320 + 500 * 0.1, 240])  # right of centre (y = -1 m)
    np.testing.assert_allclose(uv[2], [320, 240 - 50])  # above centre
    np.testing.assert_allclose(depth[:3], 10)
    assert ok.tolist() == [True, True, True, False, False, False]  # behind, outside, too near


def test_distortion_matches_opencv():
    dist = [-0.3, 0.1, 0.001, -0.002, 0.01]
    rng = np.random.default_rng(1)
    pts = np.column_stack(
        [rng.uniform(5, 20, 500), rng.uniform(-5, 5, 500), rng.uniform(-3, 3, 500)]
    )
    uv, _, ok = project_to_image(pts, camera(dist))
    ref, _ = cv2.projectPoints((pts @ R_CL.T)[ok], np.zeros(3), np.zeros(3), K, np.array(dist))
    np.testing.assert_allclose(uv[ok], ref.reshape(-1, 2), atol=1e-6)


def test_occlusion_two_points_on_one_ray():
    proj = SemanticProjector()
    ray = np.array([6.0, 1.0, 0.5])
    pts = np.vstack([ray, 2 * ray, 3.0 * ray + [0, 0, 0.02], [8.0, -2.0, 0.0]])
    sem = proj.label(pts, camera(), two_class_map())
    assert sem.mask.tolist() == [True, False, False, True]  # hidden points get no label
    # a surface's own neighbouring points (same depth within tolerance) all stay labelled
    y, z = np.meshgrid(np.linspace(-2, 2, 60), np.linspace(-1, 1, 30))
    wall = np.column_stack([np.full(y.size, 15.0) + 0.01 * y.ravel(), y.ravel(), z.ravel()])
    assert proj.label(wall, camera(), two_class_map()).mask.all()


def test_probabilities_attached_from_the_map():
    pts = np.array([[10.0, 1.0, 0.0], [10.0, -1.0, 0.0], [-5.0, 0.0, 0.0]])
    sem = SemanticProjector().label(pts, camera(), two_class_map())
    assert sem.labels.tolist() == [1, 2, -1]  # left half, right half, not seen
    np.testing.assert_allclose(sem.probabilities.sum(axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(sem.probabilities[2], 0.25)  # unlabelled: uniform
    np.testing.assert_allclose(
        sem.labelled_probabilities[0], [0.1 / 3, 0.9, 0.1 / 3, 0.1 / 3], rtol=1e-6
    )
    half = SemanticProjector().label(pts, camera(), two_class_map(240, 320))  # lower resolution
    assert half.labels.tolist() == [1, 2, -1]


def test_missing_calibration_and_bad_maps():
    pts = np.ones((3, 3))
    with pytest.raises(CalibrationError, match="T_cam_lidar"):
        SemanticProjector().label(pts, CameraModel(640, 480, K), two_class_map())
    with pytest.raises(CalibrationError):
        SemanticProjector().label(pts, None, two_class_map())
    with pytest.raises(InputError, match="prob_map"):
        SemanticProjector().label(pts, camera(), np.zeros((480, 640)))
    with pytest.raises(InputError, match="points"):
        project_to_image(np.ones((3, 2)), camera())


def test_projection_speed_is_vectorised():
    import time

    pts = np.random.default_rng(0).uniform(-40, 40, (100_000, 3)).astype(np.float32)
    proj, cam, pm = SemanticProjector(), camera(), two_class_map()
    proj.label(pts, cam, pm)  # compile
    best = min(_timed(proj.label, pts, cam, pm, clock=time.perf_counter) for _ in range(3))
    assert best < 0.25  # generous: a few ms on an idle core, shared CI cores are slower


def _timed(f, *args, clock):
    t0 = clock()
    f(*args)
    return clock() - t0


def test_label_image_source_confusion_model():
    labels = np.random.default_rng(2).integers(0, 5, (300, 400))
    labels[:10] = 255  # ignore id
    frame = CameraFrame(0.0, np.zeros((300, 400, 3), np.uint8), None, labels=labels, index=3)
    exact = LabelImageSource(5, error_rate=0.0, confidence=0.7).probabilities(frame)
    assert exact.shape == (300, 400, 5) and exact.dtype == np.float32
    np.testing.assert_allclose(exact.sum(axis=2), 1.0, rtol=1e-6)
    assert np.all(exact[10:].argmax(axis=2) == labels[10:])
    np.testing.assert_allclose(exact[10:].max(axis=2), 0.7)
    np.testing.assert_allclose(exact[:10], 0.2)  # unknown ids: uniform
    noisy_src = LabelImageSource(5, error_rate=0.3, confidence=0.7, seed=5)
    noisy = noisy_src.probabilities(frame).argmax(axis=2)[10:]
    wrong = noisy != labels[10:]
    assert wrong.mean() == pytest.approx(0.3, abs=0.005)
    again = LabelImageSource(5, error_rate=0.3, seed=5).probabilities(frame).argmax(axis=2)[10:]
    np.testing.assert_array_equal(noisy, again)  # seeded per (seed, frame index)
    frame.index = 4
    other = noisy_src.probabilities(frame).argmax(axis=2)[10:]
    assert (other != noisy).mean() > 0.2  # another frame, independent noise
    with pytest.raises(InputError, match="labels"):
        noisy_src.probabilities(CameraFrame(0.0, np.zeros((2, 2, 3), np.uint8)))


def test_source_from_config():
    seg = {"source": "labels", "error_rate": 0.2}  # the oracle, asked for (issue 16)
    src = source_from_config(
        load_config(overrides={"mapping": {"num_classes": 7, "segmentation": seg}})
    )
    assert isinstance(src, LabelImageSource) and src.num_classes == 7 and src.error_rate == 0.2
    # the default (onnx, model auto) needs the scene's label set, which only the pipeline knows
    with pytest.raises(ConfigError, match="'auto' is resolved by the mapping pipeline"):
        source_from_config(load_config())
    with pytest.raises(ConfigError, match="unknown source"):
        source_from_config(load_config(overrides={"mapping": {"segmentation": {"source": "nope"}}}))


# --------------------------------------------------------------------------- real KITTI frame
def read_kitti_calib(path):
    """The three matrices from a KITTI object calib file, parsed here as ground truth."""
    rows = {}
    for line in path.read_text().splitlines():
        if ":" in line:
            key, vals = line.split(":", 1)
            rows[key.strip()] = np.array(vals.split(), dtype=np.float64)
    P2 = rows["P2"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = rows["R0_rect"].reshape(3, 3)
    Tr = np.vstack([rows["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    return P2, R0, Tr


def kitti_camera(P2, R0, Tr, width, height) -> CameraModel:
    Kk = P2[:, :3]
    offset = np.linalg.solve(Kk, P2[:, 3])  # camera 2's offset from the rectified camera 0
    return CameraModel(width, height, Kk, T_cam_lidar=make_pose(t=offset) @ R0 @ Tr)


def test_kitti_object_frame(kitti_object):
    P2, R0, Tr = read_kitti_calib(kitti_object / "calib" / "000000.txt")
    h, w = cv2.imread(str(kitti_object / "image_2" / "000000.png")).shape[:2]
    velo = np.fromfile(kitti_object / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)[:, :3]
    cam = kitti_camera(P2, R0, Tr, w, h)
    uv, depth, ok = project_to_image(velo, cam)
    # KITTI's own formula: x_img = P2 R0_rect Tr_velo_to_cam x_velo
    X = P2 @ R0 @ Tr @ np.vstack([velo.T.astype(np.float64), np.ones(len(velo))])
    ref = (X[:2] / X[2]).T
    front = X[2] > 0.1
    inside = (
        front
        & (ref[:, 0] >= -0.5)
        & (ref[:, 0] < w - 0.5)
        & (ref[:, 1] >= -0.5)
        & (ref[:, 1] < h - 0.5)
    )
    np.testing.assert_allclose(uv[inside], ref[inside], atol=1e-6)
    assert np.array_equal(ok, inside) and 15_000 < ok.sum() < 30_000
    # the labelled pedestrian: LiDAR points inside its 3D box project into its 2D box
    f = (kitti_object / "label_2" / "000000.txt").read_text().split()
    box2d = np.array(f[4:8], float)
    hh, ww, ll = map(float, f[8:11])
    loc, ry = np.array(f[11:14], float), float(f[14])
    rect = (R0 @ Tr @ np.vstack([velo.T.astype(np.float64), np.ones(len(velo))]))[:3].T
    c, s = np.cos(ry), np.sin(ry)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    obj = (rect - loc) @ Ry  # into the object frame (x along length, y down, z along width)
    in_box = (
        (np.abs(obj[:, 0]) <= ll / 2)
        & (obj[:, 1] <= 0)
        & (obj[:, 1] >= -hh)
        & (np.abs(obj[:, 2]) <= ww / 2)
    )
    assert in_box.sum() > 100
    u, v = uv[in_box, 0], uv[in_box, 1]
    assert np.all((u > box2d[0] - 3) & (u < box2d[2] + 3) & (v > box2d[1] - 3) & (v < box2d[3] + 3))
    pm = np.full((h, w, 2), [0.9, 0.1], np.float32)
    x0, y0, x1, y1 = box2d.astype(int)
    pm[y0 : y1 + 1, x0 : x1 + 1] = [0.1, 0.9]
    sem = SemanticProjector().label(velo, cam, pm)
    assert sem.mask[in_box].mean() > 0.95  # the unoccluded pedestrian is visible
    assert (sem.labels[in_box] == 1).mean() > 0.95
