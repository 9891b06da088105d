"""The HTML report: self-contained, real figures, and it opens in headless Chromium cleanly."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import CHROMIUM_FLAGS
from mapweave.errors import InputError
from mapweave.geometry import make_pose
from mapweave.io.ply import write_ply
from mapweave.io.trajectory import write_tum
from mapweave.report.render import write_report
from mapweave.report.run_folder import (
    add_metrics,
    add_stage_timing,
    load_run,
    new_summary,
    read_summary,
    write_summary,
)
from mapweave.types import Trajectory

STAGES = [("odometry", "uav1", 3.25), ("mapping", "uav1", 5.5), ("fusion", None, 2.0)]


def helix(n=120, phase=0.0) -> Trajectory:
    t = np.arange(n) * 0.1
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = 10 * np.cos(t / 3 + phase)
    poses[:, 1, 3] = 10 * np.sin(t / 3 + phase)
    poses[:, 2, 3] = 2 + 0.1 * t
    return Trajectory(t, poses)


@pytest.fixture
def run_dir(tmp_path):
    run = tmp_path / "run"
    write_summary(run, new_summary("unit-run", "garage8"))
    for name, agent, sec in STAGES:
        add_stage_timing(run, name, sec, agent)
    add_metrics(
        run,
        "markers",
        {
            "summary": {"pairs": 1, "mean_abs_m": 0.22},
            "pairs": [{"a": "M1", "b": "M2", "truth_m": 5.56, "measured_m": 5.78}],
        },
    )
    gt = helix()
    T = make_pose(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [1.0, 2.0, 0.0])
    write_tum(run / "agents" / "uav1" / "gt.tum", gt)
    write_tum(run / "agents" / "uav1" / "trajectory.tum", gt.transformed(T))  # ATE 0 aligned
    write_tum(run / "agents" / "uav2" / "trajectory.tum", helix(phase=1.0))  # no ground truth
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-12, 12, 5000), rng.uniform(-12, 12, 5000), rng.uniform(0, 3, 5000)]
    labels = (np.floor((pts[:, 0] + 12) / 4) % 7).astype(np.int32)
    write_ply(
        run / "map.ply",
        {
            "x": pts[:, 0].astype(np.float32),
            "y": pts[:, 1].astype(np.float32),
            "z": pts[:, 2].astype(np.float32),
            "label": labels,
        },
    )
    return run


def test_run_folder_round_trip(run_dir):
    s = read_summary(run_dir)
    assert [(x["name"], x["agent"], x["seconds"]) for x in s["stages"]] == STAGES
    data = load_run(run_dir)
    assert [a.name for a in data.agents] == ["uav1", "uav2"]
    assert data.agents[1].ground_truth is None
    assert data.map_points.shape == (5000, 3)
    assert set(np.unique(data.map_labels)) <= set(range(7))


def test_report_is_self_contained_with_real_figures(run_dir):
    html = write_report(run_dir).read_text()
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(imgs) == 4  # two trajectories, the map, the timings
    for b64 in imgs:
        png = base64.b64decode(b64)
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert not re.search(r'(src|href)\s*=\s*"(https?:)?//', html)  # nothing fetched
    assert "<link" not in html
    for word in ("uav1", "uav2", "odometry", "mapping", "fusion", "M1", "no ground truth"):
        assert word in html
    assert "total: 10.7500 s" in html  # 3.25 + 5.5 + 2.0
    row = re.search(r"<td>uav1</td><td>120</td><td>([^<]+)</td>", html)
    assert row and float(row.group(1)) < 1e-9  # rigidly moved copy: ATE 0 after alignment


def test_report_needs_a_summary(tmp_path):
    with pytest.raises(InputError, match="summary.json"):
        write_report(tmp_path)


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


def test_report_opens_in_headless_chromium_without_errors(run_dir, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium not installed (apt-get install -y chromium)")
    report = write_report(run_dir)
    args = [
        exe,
        *CHROMIUM_FLAGS,
        f"--user-data-dir={tmp_path / 'profile'}",
        "--enable-logging=stderr",
        "--v=0",
        "--virtual-time-budget=3000",
        "--dump-dom",
        report.as_uri(),
    ]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120)
    dom = proc.stdout
    assert 'data-report-loaded="1"' in dom, proc.stderr[-2000:]
    errors = re.search(r'<pre id="report-errors">(.*?)</pre>', dom, re.S)
    assert errors is not None and errors.group(1).strip() == ""
    console = [
        line
        for line in proc.stderr.splitlines()
        if "CONSOLE" in line and ("rror" in line or "Uncaught" in line)
    ]
    assert console == []
    assert len(re.findall(r"<img ", dom)) == 4


@pytest.mark.realdata
def test_report_on_real_semantickitti(semantickitti_seq, tmp_path):
    from mapweave.geometry import inv, transform_points
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.io.trajectory import read_kitti_poses
    from mapweave.labels import builtin

    reader = KittiSequenceReader(semantickitti_seq)
    gt3 = reader.ground_truth()
    ks = builtin("semantickitti")
    pts, labels = [], []
    for i in range(3):
        scan = reader[i]
        keep = np.arange(0, len(scan), 4)
        pts.append(transform_points(gt3.poses[i], scan.points[keep].astype(np.float64)))
        labels.append(ks.map_raw(scan.labels[keep] & 0xFFFF))
    pts, labels = np.vstack(pts), np.concatenate(labels)
    run = tmp_path / "kitti"
    write_summary(run, new_summary("semantickitti-00", "semantickitti"))
    np.savez(run / "map.npz", points=pts, label=labels)
    Tr = reader.T_cam_lidar()
    P = read_kitti_poses(semantickitti_seq / "poses_full_seq00.txt")[:800]
    gt = Trajectory(np.arange(len(P)) * 0.1, inv(Tr) @ P @ Tr)
    drift = np.stack(
        [make_pose(Rotation.from_euler("z", 0.002 * k).as_matrix()) for k in range(len(P))]
    )
    est = Trajectory(gt.stamps, drift @ gt.poses)  # a slowly growing yaw error
    write_tum(run / "agents" / "car" / "gt.tum", gt)
    write_tum(run / "agents" / "car" / "trajectory.tum", est)
    html = write_report(run).read_text()
    assert len(re.findall(r'src="data:image/png;base64,', html)) == 2
    assert f"<td>{len(pts)}</td>" in html
    row = re.search(r"<td>car</td><td>800</td><td>([^<]+)</td>", html)
    assert row and float(row.group(1)) > 0.1  # the drift shows up after alignment
