"""KITTI sequence and object readers: the real data, synthetic folders and every bad input."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from mapweave.errors import CalibrationError, InputError
from mapweave.geometry import inv, project_points, transform_points
from mapweave.io import detect, open_input
from mapweave.io.kitti import (
    KittiObjectReader,
    KittiSequenceReader,
    camera_from_projection,
    read_kitti_calib,
)
from mapweave.types import CameraFrame, Scan

TR = "Tr: 0 -1 0 0.1 0 0 -1 0.2 1 0 0 0.3\n"  # velodyne -> camera: x_cam = -y_lidar, ...


def _sequence(
    tmp_path: Path,
    scans: list[np.ndarray],
    labels: list[np.ndarray] | None = None,
    times: str | None = None,
    calib: str | None = TR,
    poses: str | None = None,
):
    (tmp_path / "velodyne").mkdir()
    for i, pts in enumerate(scans):
        np.asarray(pts, dtype="<f4").tofile(tmp_path / "velodyne" / f"{i:06d}.bin")
    if labels is not None:
        (tmp_path / "labels").mkdir()
        for i, lab in enumerate(labels):
            np.asarray(lab, dtype="<u4").tofile(tmp_path / "labels" / f"{i:06d}.label")
    for name, text in (("times.txt", times), ("calib.txt", calib), ("poses.txt", poses)):
        if text is not None:
            (tmp_path / name).write_text(text)
    return tmp_path


# -- real data -------------------------------------------------------------------------------
@pytest.mark.realdata
def test_semantickitti_points_and_labels(semantickitti_seq):
    reader = open_input(semantickitti_seq)
    assert isinstance(reader, KittiSequenceReader) and len(reader) == 3
    for i, scan in enumerate(reader.scans()):
        bin_file = semantickitti_seq / "velodyne" / f"{i:06d}.bin"
        assert len(scan) == bin_file.stat().st_size // 16
        assert 120_000 < len(scan) < 130_000
        raw = np.fromfile(semantickitti_seq / "labels" / f"{i:06d}.label", dtype=np.uint32)
        np.testing.assert_array_equal(np.bincount(scan.labels), np.bincount(raw & 0xFFFF))
        np.testing.assert_array_equal(np.bincount(scan.instances), np.bincount(raw >> 16))
        direct = np.fromfile(bin_file, dtype=np.float32).reshape(-1, 4)
        np.testing.assert_array_equal(scan.points, direct[:, :3])
        np.testing.assert_array_equal(scan.intensity, direct[:, 3])
        assert scan.stamp == pytest.approx(0.1 * i) and scan.index == i


@pytest.mark.realdata
def test_semantickitti_ground_truth_in_lidar_frame(semantickitti_seq):
    reader = KittiSequenceReader(semantickitti_seq)
    gt = reader.ground_truth()
    assert len(gt) == 3 and gt.child_frame_id == "lidar"
    rel = inv(gt.poses[0]) @ gt.poses[1]
    assert rel[0, 3] == pytest.approx(0.86, abs=0.03)  # camera z forward -> LiDAR x forward
    assert abs(rel[1, 3]) < 0.1 and abs(rel[2, 3]) < 0.1
    # the camera-frame file says the same thing: 0.8587 m along camera z
    cam = np.loadtxt(semantickitti_seq / "poses.txt").reshape(-1, 3, 4)
    assert np.linalg.norm(rel[:3, 3]) == pytest.approx(np.linalg.norm(cam[1, :, 3]), abs=1e-3)
    info = reader.info()
    assert [s.kind for s in info.streams] == ["lidar", "labels", "poses"]
    assert any("times.txt" in n for n in info.notes)
    assert any("Tr" in c for c in info.calibration)


@pytest.mark.realdata
def test_kitti_object_projection(kitti_object):
    reader = open_input(kitti_object)
    assert isinstance(reader, KittiObjectReader)
    cam = reader.camera_model(0)
    assert (cam.width, cam.height) == (1224, 370)
    scan = reader[0]
    uv, z = project_points(cam.K, transform_points(cam.T_cam_lidar, scan.points))
    inside = (
        (z > 0)
        & (uv[:, 0] >= 0)
        & (uv[:, 0] < cam.width)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] < cam.height)
    )
    assert 15_000 < inside.sum() < 25_000
    # the KITTI devkit formula, written out independently: x = P2 @ R0_rect @ Tr_velo_to_cam @ X
    c = read_kitti_calib(kitti_object / "calib" / "000000.txt")
    R0, Tr = np.eye(4), np.eye(4)
    R0[:3, :3] = c["R0_rect"].reshape(3, 3)
    Tr[:3, :] = c["Tr_velo_to_cam"].reshape(3, 4)
    h = (
        np.c_[scan.points, np.ones(len(scan))].astype(np.float64)
        @ (c["P2"].reshape(3, 4) @ R0 @ Tr).T
    )
    np.testing.assert_allclose(uv[inside], h[inside, :2] / h[inside, 2:], atol=1e-3)


@pytest.mark.realdata
def test_kitti_object_messages_and_boxes(kitti_object):
    reader = KittiObjectReader(kitti_object)
    msgs = list(reader.messages())
    assert [type(m) for m in msgs[:2]] == [Scan, CameraFrame] and len(msgs) == 6
    frame = msgs[1]
    assert frame.image.shape == (370, 1224, 3) and frame.image.dtype == np.uint8
    assert frame.camera is not None and frame.camera.T_cam_lidar is not None
    boxes = reader.objects(0)
    assert boxes[0]["type"] == "Pedestrian" and boxes[0]["bbox"] == [712.40, 143.00, 810.73, 307.92]
    info = reader.info()
    assert {s.kind for s in info.streams} == {"lidar", "camera", "labels", "camera_info"}


def test_p2_baseline_folded_into_extrinsics():
    K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
    b = np.array([0.06, -0.0005, 0.005])
    P = np.c_[K, K @ b]
    K2, T = camera_from_projection(P)
    np.testing.assert_array_equal(K2, K)
    np.testing.assert_allclose(T[:3, 3], b, atol=1e-15)


@pytest.mark.realdata
@pytest.mark.parametrize("which", ["semantickitti_seq", "kitti_object"])
def test_info_command_on_real_folders(which, request):
    path = request.getfixturevalue(which)
    out = subprocess.run(
        [sys.executable, "-m", "mapweave.cli", "info", str(path), "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert '"kind": "kitti-' in out.stdout and '"lidar"' in out.stdout


# -- synthetic sequences ---------------------------------------------------------------------
def test_sequence_with_times_labels_and_pose_conversion(tmp_path):
    pts = np.array([[1, 2, 3, 0.5], [4, 5, 6, 0.25]])
    lab = np.array([(7 << 16) | 40, 10], dtype=np.uint32)
    # camera moves 1 m along its z (forward) -> the LiDAR moves 1 m along x
    poses = "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n"
    seq = _sequence(tmp_path, [pts, pts], [lab, lab], times="10.0\n10.1\n", poses=poses)
    assert detect(seq).kind == "kitti-sequence"
    reader = KittiSequenceReader(seq)
    scan = reader[-1]
    assert scan.stamp == 10.1 and scan.index == 1
    np.testing.assert_array_equal(scan.labels, [40, 10])
    np.testing.assert_array_equal(scan.instances, [7, 0])
    np.testing.assert_array_equal(scan.intensity, [0.5, 0.25])
    gt = reader.ground_truth()
    np.testing.assert_array_equal(gt.stamps, [10.0, 10.1])
    np.testing.assert_allclose(gt.poses[1][:3, 3], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(gt.poses[1][:3, :3], np.eye(3), atol=1e-12)
    with pytest.raises(IndexError):
        reader[2]
    assert reader.info().notes == []


def test_bin_size_not_multiple_of_16(tmp_path):
    seq = _sequence(tmp_path, [np.zeros((3, 4))])
    with (seq / "velodyne" / "000000.bin").open("ab") as f:
        f.write(b"\0" * 7)
    with pytest.raises(InputError, match=r"000000\.bin.*not a multiple of 16"):
        KittiSequenceReader(seq)[0]


def test_label_count_mismatch(tmp_path):
    seq = _sequence(tmp_path, [np.zeros((3, 4))], [np.zeros(2)])
    with pytest.raises(InputError, match=r"000000\.label.*2 labels but the scan has 3 points"):
        KittiSequenceReader(seq)[0]


def test_nan_and_inf_points_dropped_and_counted(tmp_path, caplog):
    pts = np.array([[1, 1, 1, 0], [np.nan, 0, 0, 0], [0, np.inf, 0, 0], [2, 2, 2, 1]])
    seq = _sequence(tmp_path, [pts], [np.array([1, 2, 3, 4])])
    with caplog.at_level(logging.WARNING, logger="mapweave.io.kitti"):
        scan = KittiSequenceReader(seq)[0]
    np.testing.assert_array_equal(scan.points, [[1, 1, 1], [2, 2, 2]])
    np.testing.assert_array_equal(scan.labels, [1, 4])
    assert "dropped 2 of 4 points" in caplog.text


def test_empty_scan_yields_empty_scan_with_warning(tmp_path, caplog):
    seq = _sequence(tmp_path, [np.zeros((0, 4)), np.ones((2, 4))])
    with caplog.at_level(logging.WARNING, logger="mapweave.io.kitti"):
        scans = list(KittiSequenceReader(seq).scans())
    assert [len(s) for s in scans] == [0, 2]
    assert "empty scan" in caplog.text


@pytest.mark.parametrize(
    ("times", "what"),
    [
        ("0.0\n0.1\n0.1\n", "duplicates"),
        ("0.0\n0.2\n\n0.1\n", "is earlier than"),
        ("0.0\nabc\n0.2\n", "not a timestamp"),
    ],
)
def test_bad_times(tmp_path, times, what):
    seq = _sequence(tmp_path, [np.ones((1, 4))] * 3, times=times)
    line = len(times.rstrip("\n").split("\n")) if what != "not a timestamp" else 2
    with pytest.raises(InputError, match=rf"times\.txt \[line {line}\].*{what}"):
        KittiSequenceReader(seq)


def test_too_few_times(tmp_path):
    seq = _sequence(tmp_path, [np.ones((1, 4))] * 3, times="0.0\n0.1\n")
    with pytest.raises(InputError, match="2 stamps for 3 scans"):
        KittiSequenceReader(seq)


def test_missing_calibration(tmp_path):
    seq = _sequence(tmp_path, [np.ones((1, 4))], calib=None, poses="1 0 0 0 0 1 0 0 0 0 1 0\n")
    reader = KittiSequenceReader(seq)
    with pytest.raises(CalibrationError, match=r"calib\.txt"):
        reader.ground_truth()
    assert any("ground truth unusable" in n for n in reader.info().notes)


def test_malformed_calibration(tmp_path):
    seq = _sequence(
        tmp_path,
        [np.ones((1, 4))],
        calib="Tr: 1 0 0 0 0 1 0 0 0 0 1\n",
        poses="1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    with pytest.raises(CalibrationError, match=r"\[Tr\].*expected 12 finite numbers, got 11"):
        KittiSequenceReader(seq).ground_truth()
    (seq / "calib.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(CalibrationError, match=r"missing Tr \(found: P0\)"):
        KittiSequenceReader(seq).ground_truth()


def test_object_reader_missing_or_malformed_calibration(tmp_path):
    for d in ("velodyne", "image_2", "calib"):
        (tmp_path / d).mkdir()
    np.ones((2, 4), "<f4").tofile(tmp_path / "velodyne" / "000000.bin")
    assert detect(tmp_path).kind == "kitti-object"
    reader = KittiObjectReader(tmp_path)
    with pytest.raises(CalibrationError, match=r"000000\.txt.*missing calibration file"):
        reader.camera_model(0)
    (tmp_path / "calib" / "000000.txt").write_text(
        "P2: 700 0 600 0 0 700 180 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
    )
    with pytest.raises(CalibrationError, match=r"\[Tr_velo_to_cam\].*missing"):
        reader.camera_model(0)
    assert any("calibration unusable" in n for n in reader.info().notes)
