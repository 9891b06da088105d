"""Low frame rates (issue 23): stamps of point folders (rate, stamped poses files), the 4x4
matrix-rows poses format, pauses relative to the scan interval, and the real BALM sequence
(77 real scans at 2 Hz, up to 41 deg apart) against its reference poses."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from conftest import shared_path
from mapweave.errors import InputError
from mapweave.eval.trajectory import ate
from mapweave.geometry import make_pose, so3_exp
from mapweave.io.pointfiles import PointFileReader, write_scan
from mapweave.io.trajectory import detect_format, read_trajectory
from mapweave.sync import Synchronizer
from mapweave.types import Scan

POSE_A = make_pose(so3_exp([0.1, -0.2, 0.3]), [1.0, 2.0, 3.0])
POSE_B = make_pose(so3_exp([0.0, 0.0, -1.0]), [-4.0, 0.5, 0.0])


def _matrix_text(poses, stamps) -> str:
    lines = []
    for T, t in zip(poses, stamps, strict=True):
        M = T.copy()
        M[3] = (0.0, 0.0, 0.0, t)
        lines += [",".join(f"{v:.9f}" for v in row) + "," for row in M]
    return "\n".join(lines) + "\n"


def test_matrix_rows_file_reads_poses_and_stamps(tmp_path):
    f = tmp_path / "alidarPose.csv"
    f.write_text(_matrix_text([POSE_A, POSE_B], [1630577808.5, 1630577809.0]))
    assert detect_format(f) == "matrix"
    traj = read_trajectory(f)
    assert np.allclose(traj.stamps, [1630577808.5, 1630577809.0])
    assert np.allclose(traj.poses, [POSE_A, POSE_B], atol=1e-8)


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda rows: rows[:-1], "4 per pose"),
        (lambda rows: rows[:3] + ["0,0,1,1630000000.0,"] + rows[4:], "last row"),
        (lambda rows: rows[:4] + rows[4:7] + ["0,0,0,1.0,"], "does not increase"),
        (lambda rows: ["2,0,0,0,"] + rows[1:], "rotation"),
    ],
)
def test_matrix_rows_bad_files_name_the_line(tmp_path, edit, words):
    rows = _matrix_text([POSE_A, POSE_B], [5.0, 5.5]).splitlines()
    f = tmp_path / "alidarPose.csv"
    f.write_text("\n".join(edit(rows)) + "\n")
    with pytest.raises(InputError, match=words) as e:
        read_trajectory(f)
    assert "alidarPose.csv" in str(e.value)


def _folder(tmp_path, n=3):
    rng = np.random.default_rng(0)
    for i in range(n):
        write_scan(tmp_path / f"full{i}.pcd", Scan(0.0, rng.normal(size=(20, 3)).astype("f4")))
    return tmp_path


def test_point_folder_stamps_from_poses_rate_or_default(tmp_path):
    folder = _folder(tmp_path)
    default = PointFileReader(folder)
    assert np.allclose(default.stamps, [0.0, 0.1, 0.2]) and "--rate" in default.stamp_source
    assert np.allclose(PointFileReader(folder, rate=2.0).stamps, [0.0, 0.5, 1.0])
    (folder / "alidarPose.csv").write_text(
        _matrix_text([POSE_A, POSE_B, POSE_A], [100.0, 100.5, 101.0])
    )
    stamped = PointFileReader(folder)
    assert np.allclose(stamped.stamps, [100.0, 100.5, 101.0])
    assert "alidarPose.csv" in stamped.stamp_source
    assert np.allclose(stamped.ground_truth().stamps, stamped.stamps)
    # an explicit rate wins, from the poses' first stamp (ground truth still associates)
    assert np.allclose(PointFileReader(folder, rate=4.0).stamps, [100.0, 100.25, 100.5])
    with pytest.raises(InputError, match="rate"):
        PointFileReader(folder, rate=0.0)


def test_rate_refused_for_inputs_with_their_own_stamps(tmp_path):
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.agent import AgentPipeline

    (tmp_path / "velodyne").mkdir()
    np.zeros((10, 4), np.float32).tofile(tmp_path / "velodyne" / "000000.bin")
    pipe = AgentPipeline.from_config(
        MapweaveConfig(), mapping=False, perception=False, reader_options={"rate": 2.0}
    )
    with pytest.raises(InputError, match="--rate: only for a PCD/PLY folder"):
        pipe.run(tmp_path)


def test_sync_pauses_relative_to_the_scan_interval(caplog):
    stamps = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 5.5, 6.0]  # 2 Hz, one 3 s pause
    msgs = [Scan(t, np.zeros((5, 3), np.float32)) for t in stamps]
    with caplog.at_level(logging.WARNING, logger="mapweave.sync"):
        out = list(Synchronizer(expect_imu=False).run(msgs))
    assert len(out) == len(stamps)
    gaps = [r.getMessage() for r in caplog.records if "time gap" in r.getMessage()]
    assert gaps == ["sync: time gap of 3.00 s before the scan at t=5.500"]


# ------------------------------------------------------------------ real data: BALM 100-176
@pytest.fixture(scope="module")
def balm():
    folder = shared_path("balm", "realworld_100_176")
    reader = PointFileReader(folder)
    return folder, [reader[i] for i in range(len(reader))], reader.ground_truth()


def _run(scans, stamps):
    from mapweave.odometry import LidarInertialOdometry

    odo = LidarInertialOdometry(use_imu=False)
    for s, t in zip(scans, stamps, strict=True):
        s = s.select(np.arange(len(s)))
        s.stamp = float(t)
        odo.register_frame(s)
    return odo.result()


@pytest.mark.slow
@pytest.mark.realdata
def test_balm_real_sequence_at_its_stamps(balm):
    _, scans, gt = balm
    assert len(scans) == len(gt) == 77
    res = _run(scans, gt.stamps)
    assert not any(d.lost for d in res.diagnostics)
    assert ate(gt, res.trajectory).stats.rmse < 0.06  # 0.027 m measured; KISS-ICP 0.033 m


@pytest.mark.slow
@pytest.mark.realdata
def test_balm_with_wrong_stamps_fails_and_recovers(balm):
    """Read at 10 Hz (what the folder gave before issue 23): the motion prior and its
    covariance are 5x too small, registrations fail; every one is recovered."""
    _, scans, gt = balm
    stamps = gt.stamps[0] + 0.1 * np.arange(len(scans))
    res = _run(scans, stamps)
    assert len(res.failed_frames) >= 3 and res.recovered_frames == res.failed_frames
    gt10 = type(gt)(stamps, gt.poses)
    assert ate(gt10, res.trajectory).stats.rmse < 0.06  # 0.027 m measured; 0.94 m before
