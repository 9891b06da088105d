"""Fusion of real LiDAR-only recordings (issue 22): ``mapweave map`` + ``mapweave fuse`` on
point-file folders with no camera (no classes, no landmarks), the second agent's scans moved
by a known rigid transform (a yaw turn, a 2-3 degree tilt, 4.9 m away), so the sessions'
frames share nothing but the place.

Ground truth the pipeline never sees:

* SemanticKITTI scans 0 (agent a) and 2 (agent b): the relative pose of the two scans from
  the scans' human annotations (tests/test_odometry_kitti.py's ``landmark_reference``: poles
  and trunks matched, the labelled road; the sample's poses.txt is a constant-velocity fill,
  docs/kitti_sample.md); only x, y, z reach the pipeline.
* BALM ``realworld_100_176`` scans 100-137 (agent a) and 138-176 (agent b): one loop, so the
  parts overlap in place but share no scan; the reference poses of alidarPose.csv (GICP
  started from them moves them by at most 7 mm, see the data's README).

Both skip when ../shared/data is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from mapweave.geometry import inv, make_pose, pose_distance, so3_exp

pytestmark = pytest.mark.slow

#: The known rigid transform applied to agent b's points (sensor frame): yaw 60 deg, pitch -3,
#: roll 2, and a 4.9 m shift, 1.2 m of it upwards.
T_MOVE = make_pose(
    so3_exp(np.array([0.0, 0.0, np.deg2rad(60.0)]))
    @ so3_exp(np.array([0.0, np.deg2rad(-3.0), 0.0]))
    @ so3_exp(np.array([np.deg2rad(2.0), 0.0, 0.0])),
    [4.0, -2.5, 1.2],
)


def _write_scans(folder: Path, clouds, stamps=None, T=np.eye(4)) -> Path:
    """Each (N, 3) cloud moved by ``T`` into ``folder`` as NNNNNN.pcd (+ times.txt)."""
    from mapweave.io.pcd import write_pcd

    folder.mkdir(parents=True)
    for k, p in enumerate(clouds):
        q = (np.asarray(p, float) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        write_pcd(folder / f"{k:06d}.pcd", {"x": q[:, 0], "y": q[:, 1], "z": q[:, 2]})
    if stamps is not None:
        (folder / "times.txt").write_text("".join(f"{t:.6f}\n" for t in stamps))
    return folder


def _map_and_fuse(tmp: Path, a: Path, b: Path) -> tuple[Path, dict]:
    """``mapweave map`` each folder (LiDAR only, no perception), ``mapweave fuse`` both."""
    from typer.testing import CliRunner

    from mapweave.cli import app

    runner = CliRunner()
    for name, folder in (("a", a), ("b", b)):
        args = ["map", str(folder), "--out", str(tmp / f"S{name}"), "--agent", name]
        res = runner.invoke(app, [*args, "--no-imu", "--no-perception"])
        assert res.exit_code == 0, res.output
    res = runner.invoke(
        app,
        ["fuse", str(tmp / "Sa"), str(tmp / "Sb"), "--out", str(tmp / "F")],
        env={"COLUMNS": "200"},
    )
    assert res.exit_code == 0, res.output
    assert "a-b: " in res.output and "geometry" in res.output
    summary = json.loads((tmp / "F" / "summary.json").read_text())
    return tmp / "F", summary["metrics"]["fusion"]


def _poses(run: Path, agent: str) -> np.ndarray:
    from mapweave.io.trajectory import read_tum

    return read_tum(run / "agents" / agent / "trajectory.tum").poses


def test_kitti_scan_0_and_moved_scan_2_fused_within_5cm(tmp_path):
    """One keyframe each, so one candidate: it is proposed by geometry, registered, accepted
    and verified on its own evidence (fitness and FPFH inliers above the thresholds measured
    on real pairs), and b is placed within 5 cm / 0.5 deg of the annotation reference
    (measured: 2.2 cm, 0.21 deg; the reference takes roll and pitch as 0)."""
    import sys

    seq = shared_path("semantickitti", "sequences", "00")
    sys.path.insert(0, str(Path(__file__).parent))
    from mapweave.io.kitti import KittiSequenceReader
    from test_odometry_kitti import landmark_reference

    reader = KittiSequenceReader(seq)
    s0, s1, s2 = (reader[i] for i in range(3))
    truth = landmark_reference(s0, s1) @ landmark_reference(s1, s2) @ inv(T_MOVE)
    a = _write_scans(tmp_path / "a", [s0.points])
    b = _write_scans(tmp_path / "b", [s2.points], T=T_MOVE)
    run, fusion = _map_and_fuse(tmp_path, a, b)
    (m,) = fusion["matching"]
    assert m["candidates_by"] == {"landmarks": 0, "semantics": 0, "geometry": 1}
    assert (m["registered"], m["accepted"], m["verified"]) == (1, 1, 1)
    assert fusion["unanchored"] == []
    dt, dr = pose_distance(inv(_poses(run, "a")[0]) @ _poses(run, "b")[0], truth)
    assert dt < 0.05 and np.degrees(dr) < 0.5, (dt, np.degrees(dr))


def _balm():
    from mapweave.io.pcd import read_pcd

    folder = shared_path("balm", "realworld_100_176")
    rows = np.genfromtxt(folder / "alidarPose.csv", delimiter=",")[:, :4].reshape(-1, 4, 4)
    stamps = rows[:, 3, 3].copy()
    rows[:, 3] = [0, 0, 0, 1]
    clouds = []
    for k in range(100, 177):
        c = read_pcd(folder / f"full{k}.pcd")
        clouds.append(np.column_stack([c["x"], c["y"], c["z"]]))
    return clouds, rows, stamps


def test_balm_loop_split_in_two_is_fused_within_5cm_at_the_meeting(tmp_path):
    """Scans 100-137 and 138-176 of the real BALM loop (2 Hz, large rotations), agent b's
    moved: b is anchored through verified edges, every accepted edge is true (within 10 cm /
    1 deg of the reference), and where the two sessions meet (the best edge's keyframes,
    their fused poses) the relative transform is within 5 cm / 0.5 deg. Measured: 4 accepted,
    4 verified, edges 1.6-5.2 cm, at the best edge 1.7 cm / 0.11 deg.

    Between the origins the figure also carries each agent's own odometry drift from its
    origin to the meeting (about 5 cm over agent a's 38 scans against the reference, measured
    on the session's trajectory.tum): 8.6 cm / 0.35 deg measured; asserted below 15 cm /
    0.5 deg. The odometry is LiDAR-only on 2 Hz scans (issue 23 works on it)."""
    from mapweave.pipeline.session import load_local_map

    clouds, ref, stamps = _balm()
    a = _write_scans(tmp_path / "a", clouds[:38], stamps[:38])
    b = _write_scans(tmp_path / "b", clouds[38:], stamps[38:], T=T_MOVE)
    run, fusion = _map_and_fuse(tmp_path, a, b)
    (m,) = fusion["matching"]
    assert m["candidates_by"]["geometry"] == m["candidates"] > 0
    assert fusion["unanchored"] == [] and m["verified"] >= 2
    fa = np.asarray(load_local_map(tmp_path / "Sa").keyframe_frames)
    fb = np.asarray(load_local_map(tmp_path / "Sb").keyframe_frames) + 38
    graph = json.loads((run / "graph.json").read_text())
    edges = [e for e in graph["edges"] if e["kind"] == "inter_agent"]
    assert len(edges) == m["accepted"]
    Pa, Pb = _poses(run, "a"), _poses(run, "b")

    def truth(i, j):  # keyframe j of b in keyframe i of a, by the reference poses
        return inv(ref[fa[i]]) @ ref[fb[j]] @ inv(T_MOVE)

    for e in edges:
        dt, dr = pose_distance(np.asarray(e["T_a_b"]), truth(e["a"][1], e["b"][1]))
        assert dt < 0.1 and np.degrees(dr) < 1.0, (e["a"], e["b"], dt, np.degrees(dr))
    best = max(m["edges"], key=lambda e: e["fitness"])  # the strongest evidence
    i, j = best["i"], best["j"]
    dt, dr = pose_distance(inv(Pa[fa[i]]) @ Pb[fb[j] - 38], truth(i, j))
    assert dt < 0.05 and np.degrees(dr) < 0.5, (dt, np.degrees(dr))
    origins = inv(ref[0]) @ ref[38] @ inv(T_MOVE)
    dt, dr = pose_distance(inv(Pa[0]) @ Pb[0], origins)
    assert dt < 0.15 and np.degrees(dr) < 0.5, (dt, np.degrees(dr))


def test_different_real_places_are_neither_accepted_nor_verified():
    """Real scans of different streets from the same sensor (KITTI object frames 0-2 and
    SemanticKITTI seq 00 scan 0): the mission's registration accepts none of the 6 pairs and
    none reaches the single-edge bar (measured: best fitness 0.30, 8 FPFH inliers; the
    unmoved seq 00 scans 0 and 2, the same street, reach 0.92 / 365)."""
    from mapweave.config import MapweaveConfig
    from mapweave.fusion.keyframe_registration import KeyframeRegistration, feature_inliers

    obj = shared_path("kitti_object", "training", "velodyne")
    seq = shared_path("semantickitti", "sequences", "00", "velodyne")
    scans = [np.fromfile(obj / f"{k:06d}.bin", np.float32) for k in range(3)]
    scans.append(np.fromfile(seq / "000000.bin", np.float32))
    scans = [s.reshape(-1, 4)[:, :3].astype(float) for s in scans]
    cfg = MapweaveConfig()
    reg = KeyframeRegistration.from_config(cfg.fusion, accept=cfg.mission)
    for a in range(4):
        for b in range(a + 1, 4):
            res = reg.register(scans[b], scans[a])
            assert not res.accepted, (a, b, res.fitness)
            assert res.fitness < cfg.mission.verify_min_fitness
            assert feature_inliers(res) < cfg.mission.verify_min_inliers
