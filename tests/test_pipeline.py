"""AgentPipeline and the `mapweave odometry` / `mapweave map` commands, end to end.

Ground truth the pipeline never sees: the simulator's poses (gt_lidar_origin.tum) and per-point
labels (labels.npz, read here only), analytic poses of synthetic box worlds, KITTI poses.txt.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.config import MapweaveConfig
from mapweave.geometry import inv
from mapweave.io.trajectory import read_trajectory, read_tum
from mapweave.pipeline.agent import AgentPipeline
from mapweave.pipeline.session import Session
from mapweave.sim import analytic_odometry as synthetic
from mapweave.types import CameraFrame, Scan

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from bench.bench_pipeline import (  # noqa: E402
    gt_points,
    source_point_accuracy,
    voxel_label_accuracy,
)

# ------------------------------------------------------------------ simulated mission
# sim_bag and noisy_run (tests/conftest.py): built once per test run, read-only here.


@pytest.mark.slow
def test_sim_ate_below_bound(noisy_run, sim_bag):
    from mapweave.eval.trajectory import ate

    _, res, _ = noisy_run
    gt = read_tum(sim_bag.parent / "gt_lidar_origin.tum")
    assert len(res.trajectory) == len(gt)
    assert ate(gt, res.trajectory).stats.rmse < 0.05
    assert res.ate is not None and res.ate["rmse"] < 0.05


@pytest.mark.slow
def test_sim_session_round_trip(noisy_run):
    _, res, out = noisy_run
    s = Session.load(out)
    assert s.manifest["counts"]["frames"] == res.frames
    assert len(s.keyframes) == len(res.keyframes) >= 2
    np.testing.assert_allclose(s.trajectory.poses, res.trajectory.poses, atol=1e-6)
    cloud = s.keyframe_cloud(0)
    np.testing.assert_array_equal(cloud["points"], res.keyframes[0].scan.points)
    assert (out / "summary.json").is_file() and (out / "agents/uav0/gt.tum").is_file()
    assert s.keyframes[0]["image"]["topic"] == "/camera/image_raw"


@pytest.mark.slow
def test_sim_submaps_render_labelled_points(noisy_run):
    _, res, out = noisy_run
    s = Session.load(out)
    sc = s.submaps()
    assert len(sc) == len(res.keyframes)
    # moving every keyframe by the same rigid offset moves the whole map with it
    shift = np.eye(4)
    shift[:3, 3] = (10.0, -5.0, 2.0)
    base = sc.render(s.keyframe_poses())
    moved = sc.render({k: shift @ T for k, T in s.keyframe_poses().items()})
    assert (base.labels >= 0).sum() > 100
    np.testing.assert_allclose(moved.points, base.points + shift[:3, 3], atol=1e-6)


@pytest.mark.slow
def test_sim_voxel_accuracy_beats_noisy_source(noisy_run, sim_bag):
    cfg, res, _ = noisy_run
    pts, lab, scans = gt_points(sim_bag, res.trajectory)
    acc, n = voxel_label_accuracy(res.submaps.merge(), pts, lab)
    per_scan = np.split(lab, np.cumsum([len(s) for s in scans])[:-1])
    src = source_point_accuracy(sim_bag, scans, per_scan, cfg)
    assert n > 100
    assert src < 0.75  # 30 % of pixels wrong (plus edge effects)
    # measured: 0.79 vs 0.69 on uav0's 6.5-7 m route (0.81 vs 0.68 on the earlier 8-10 m one);
    # the margin asks for a clear gain (about a third fewer wrong labels), not the exact figure
    assert acc > src + 0.08, (acc, src)


# ------------------------------------------------------------------ real formats, CLI


def test_cli_odometry_kitti(semantickitti_seq, tmp_path, capsys):
    out = tmp_path / "traj.txt"
    assert main(["odometry", str(semantickitti_seq), "--out", str(out), "--format", "kitti"]) == 0
    traj = read_trajectory(out, "kitti")
    assert len(traj) == 3
    # the car drives forward ~0.7 m per scan (poses.txt's 0.86 is a fill; docs/kitti_sample.md)
    step = np.linalg.norm(np.diff(traj.positions, axis=0), axis=1)
    assert np.all((step > 0.5) & (step < 1.0))
    assert "ATE" in capsys.readouterr().out


def test_cli_map_kitti(semantickitti_seq, tmp_path):
    out = tmp_path / "S"
    assert main(["map", str(semantickitti_seq), "--out", str(out)]) == 0  # 1 keyframe scan
    s = Session.load(out)
    assert s.manifest["kind"] == "kitti-sequence" and s.manifest["counts"]["frames"] == 3
    rendered = s.submaps().render()
    # no camera; the learned default labels the LiDAR points (issue 16) with the HDL-64 model
    assert s.manifest["metrics"]["semantics"] == {
        "image": "none",
        "lidar": "urban_hdl64",
        "oracle": False,
    }
    assert len(rendered) > 1000 and (rendered.labels >= 0).mean() > 0.9
    assert main(["map", str(semantickitti_seq), "--out", str(out)]) == 2  # exists
    assert main(["info", str(out)]) == 0


def _pcd_folder(folder: Path, n: int = 12):
    """A box room swept by a 16-ring LiDAR moving at 1.5 m/s, written as PCD files."""
    from mapweave.io.pointfiles import write_scan

    motion = synthetic.straight_motion(speed=1.5, yaw_rate=0.1)
    msgs, gt = synthetic.sequence(synthetic.room_world(), motion, n, imu=False)
    folder.mkdir()
    for k, m in enumerate(msgs):
        write_scan(
            folder / f"{k:04d}.pcd",
            Scan(m.stamp, m.points, intensity=np.ones(len(m)), time_offsets=m.time_offsets),
        )
    (folder / "times.txt").write_text("".join(f"{t:.6f}\n" for t in gt.stamps))
    return gt


def test_cli_odometry_and_map_pcd_folder(tmp_path):
    gt = _pcd_folder(tmp_path / "pcd")
    out = tmp_path / "traj.tum"
    assert main(["odometry", str(tmp_path / "pcd"), "--out", str(out)]) == 0
    est = read_tum(out)
    truth = inv(gt.poses[0]) @ gt.poses  # odometry starts at identity (LiDAR-only)
    err = np.linalg.norm(est.positions - truth[:, :3, 3], axis=1)
    assert err.max() < 0.1, err
    assert (
        main(
            [
                "map",
                str(tmp_path / "pcd"),
                "--out",
                str(tmp_path / "S"),
                "--max-frames",
                "5",
                "--every-frame",
            ]
        )
        == 0
    )
    s = Session.load(tmp_path / "S")
    assert s.manifest["counts"]["frames"] == 5 and len(s.submaps()) >= 1


# ------------------------------------------------------------------ bad input


def test_missing_input(tmp_path, capsys):
    assert main(["odometry", str(tmp_path / "nope"), "--out", str(tmp_path / "t.tum")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_ouster_bag_with_unreadable_metadata(ouster_bag, tmp_path, capsys):
    args = ["odometry", str(ouster_bag), "--out", str(tmp_path / "t.tum")]
    assert main([*args, "--metadata", str(tmp_path / "none.json")]) == 2
    assert "none.json" in capsys.readouterr().err
    assert not (tmp_path / "t.tum").exists()


def test_camera_without_calibration_maps_without_labels(tmp_path, caplog):
    """Images but no CameraInfo: a warning, and the map is built without classes."""
    from mapweave.io.ros2_writer import Ros2BagWriter

    motion = synthetic.straight_motion(speed=1.0)
    msgs, gt = synthetic.sequence(synthetic.room_world(), motion, 6, imu=False)
    agent = tmp_path / "robot"
    agent.mkdir()
    stamps = gt.stamps + 0.05
    with Ros2BagWriter(agent / "bag") as bag:
        for m, t in zip(msgs, stamps, strict=True):
            bag.add_scan("/lidar/points", m, frame_id="lidar")
            bag.add_image(
                "/camera/image_raw",
                CameraFrame(t, np.zeros((24, 32, 3), np.uint8), frame_id="camera"),
            )
    np.savez(
        agent / "label_images.npz",
        stamps=stamps,
        labels=np.zeros((6, 24, 32), np.uint8),
        labelset=np.array("cityscapes19"),
    )
    cfg = MapweaveConfig()
    cfg.sync.expect_imu = False
    cfg.point_segmentation.source = "none"  # the camera's classes alone: the case under test
    res = AgentPipeline(cfg, every_frame=True).run(agent / "bag", tmp_path / "S")
    assert res.frames == 6 and res.integrated_frames == 6 and res.labelled_points == 0
    assert any("without calibration" in n for n in res.notes)
    assert "without calibration" in caplog.text
    assert len(Session.load(tmp_path / "S").submaps().render()) > 100


def test_from_config_flags():
    cfg = MapweaveConfig()
    assert AgentPipeline.from_config(cfg).perception is None  # auto: on with a calibrated camera
    cfg.pipeline.perception, cfg.pipeline.every_frame = False, True
    pipe = AgentPipeline.from_config(cfg)
    assert pipe.perception is False and pipe.every_frame is True
    assert AgentPipeline.from_config(cfg, every_frame=False).every_frame is False
