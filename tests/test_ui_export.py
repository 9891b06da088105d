"""SemanticKITTI export read back with the project's reader; corrected-pose files."""

from __future__ import annotations

import numpy as np
import pytest

import ui_world
from mapweave.errors import InputError
from mapweave.io.kitti import KittiSequenceReader
from mapweave.io.semantickitti import export_semantickitti
from mapweave.io.trajectory import read_tum
from mapweave.ui.edits import EditModel
from mapweave.ui.frames import load_frames
from mapweave.ui.labels_store import world_points


@pytest.fixture(scope="module")
def model(ui_session):
    """The edit model of the 12-frame hall session (shared, tests/conftest.py) and its truth."""
    folder, truth = ui_session(12)
    return EditModel(load_frames(folder)), truth


def _label_walls(m: EditModel) -> None:
    """Map-level labelling: world points near a wall plane, above the floor -> wall."""
    xyz = world_points(m.frames.points, m.poses)
    near = (np.abs(xyz[:, :2]).max(axis=1) > 11.6) & (xyz[:, 2] > 0.15)
    m.assign_labels(np.flatnonzero(near), ui_world.WALL)


def test_export_reads_back_with_labels_and_poses(model, tmp_path):
    m, truth = model
    _label_walls(m)
    out = tmp_path / "seq"
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # KITTI-like velodyne -> camera axes
    export_semantickitti(
        out,
        m.frames.points,
        m.frames.intensity,
        m.poses,
        [m.labels.frame(i) for i in range(len(m.frames))],
        m.frames.stamps,
        T_cam_lidar=Tr,
        labelset="garage8",
    )
    r = KittiSequenceReader(out)
    assert len(r) == 12
    wall_true = wall_got = 0
    for i in range(len(r)):
        s = r[i]
        np.testing.assert_allclose(s.points, m.frames.points[i], atol=1e-6)
        is_wall = truth["classes"][i] == ui_world.WALL
        # drift is small over 12 frames: the wall labels land on the true wall points
        got = s.labels == ui_world.WALL
        wall_true += is_wall.sum()
        wall_got += (got & is_wall).sum()
        assert (s.labels[~got] == 0).all()  # unlabelled -> 0
        assert (got & ~is_wall).sum() <= 0.02 * max(got.sum(), 1)
    assert wall_got >= 0.85 * wall_true  # the wall row at z = 0 is left out with the floor
    gt = r.ground_truth()  # poses.txt through Tr back into the LiDAR frame
    rel = np.linalg.inv(m.poses[0]) @ m.poses
    np.testing.assert_allclose(gt.poses, rel, atol=1e-6)
    np.testing.assert_allclose(
        gt.stamps - gt.stamps[0], m.frames.stamps - m.frames.stamps[0], atol=1e-5
    )


def test_export_rejects_bad_labels(tmp_path):
    with pytest.raises(InputError):
        export_semantickitti(
            tmp_path / "x",
            [np.zeros((2, 3), np.float32)],
            [np.zeros(2, np.float32)],
            np.eye(4)[None],
            [np.array([1, 70000])],
            np.zeros(1),
        )


def test_frames_from_kitti_folder_roundtrip(model, tmp_path):
    """A SemanticKITTI folder opens directly (poses from poses.txt, labels from labels/)."""
    m, _ = model
    out = tmp_path / "seq2"
    labs = [np.full(len(p), 3) for p in m.frames.points]
    export_semantickitti(out, m.frames.points, m.frames.intensity, m.poses, labs, m.frames.stamps)
    fs = load_frames(out)
    assert len(fs) == 12 and fs.labels is not None and (fs.labels[5] == 3).all()
    np.testing.assert_allclose(fs.poses, np.linalg.inv(m.poses[0]) @ m.poses, atol=1e-6)


def test_corrected_pose_files(model, tmp_path):
    from mapweave.ui.controller import export_poses

    m, _ = model
    export_poses(m, tmp_path / "kf.tum", "tum")
    export_poses(m, tmp_path / "kf.txt", "kitti")
    t = read_tum(tmp_path / "kf.tum")
    np.testing.assert_allclose(t.poses, m.poses, atol=1e-6)
    assert len((tmp_path / "kf.txt").read_text().strip().splitlines()) == 13  # header + 12


def test_frames_from_pcd_folder_with_poses(model, tmp_path):
    """A PCD folder + a TUM poses file (stamps matched) and a KITTI one (matched by index)."""
    from mapweave.io.pointfiles import write_scan
    from mapweave.io.trajectory import write_kitti, write_tum
    from mapweave.types import Scan, Trajectory

    m, truth = model
    folder = tmp_path / "pcd"
    for i in range(4):
        write_scan(folder / f"{i:04d}.pcd", Scan(i * 0.1, m.frames.points[i]))
    traj = Trajectory(np.arange(4) * 0.1, truth["gt"][:4])
    write_tum(tmp_path / "gt.tum", traj)
    write_kitti(tmp_path / "gt.kitti", traj)
    for f in ("gt.tum", "gt.kitti"):
        fs = load_frames(folder, poses=tmp_path / f)
        assert len(fs) == 4 and fs.labels is None
        np.testing.assert_allclose(fs.poses, truth["gt"][:4], atol=1e-6)
        np.testing.assert_allclose(fs.points[2], m.frames.points[2], atol=1e-6)
    with pytest.raises(InputError):
        load_frames(folder)  # no poses anywhere


def test_real_semantickitti_round_trip(semantickitti_seq, tmp_path):
    """Real SemanticKITTI scans open in the app model and export back unchanged."""
    from mapweave.ui.controller import AppController, export_dataset

    src = KittiSequenceReader(semantickitti_seq)
    fs = load_frames(semantickitti_seq)
    assert fs.labelset == "semantickitti" and fs.labels is not None
    m = EditModel(fs)
    ctl = AppController(m)
    assert 0 < len(ctl.display().points) < len(m.labels)
    export_dataset(m, tmp_path / "out")
    r = KittiSequenceReader(tmp_path / "out")
    gt = src.ground_truth()
    np.testing.assert_allclose(r.ground_truth().poses, gt.poses, atol=1e-5)
    for i in range(len(src)):
        a, b = src[i], r[i]
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.labels, b.labels)  # raw SemanticKITTI ids kept
        np.testing.assert_array_equal(a.instances, b.instances)
