"""``mapweave localize`` end to end on files: a labelled PLY prior map, a folder of labelled PLY
scans ray-cast at known poses, odometry from a TUM file (true poses plus an offset frame)."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.io.ply import write_ply
from mapweave.io.pointfiles import write_scan
from mapweave.io.trajectory import read_tum, write_trajectory
from mapweave.localization.mcl import compose, wrap
from mapweave.localization.prior import read_labelled_cloud
from mapweave.localization.relocalization import planar, planar_matrix
from mapweave.sim import analytic_garage as S
from mapweave.types import Scan, Trajectory

Z = 0.45


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("loc")
    scene = S.garage(2)
    pts, labels = scene.surface_points(0.2)
    write_ply(
        root / "map.ply",
        {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "label": labels.astype(np.int32)},
    )
    rng = np.random.default_rng(8)
    gt = S.random_walk(scene, S.random_free_pose(scene, rng, Z), 24, rng, Z)
    scans = root / "scans"
    scans.mkdir()
    stamps = 1000.0 + np.arange(len(gt))
    for k, pose in enumerate(gt):
        p, lab = S.simulate_scan(scene, pose, Z, rng)
        write_scan(scans / f"{stamps[k]:.6f}.ply", Scan(stamps[k], p, labels=lab))
    offset = np.array([5.0, -3.0, 0.4])  # the odometry frame is not the map frame
    odom = compose(np.broadcast_to(offset, gt.shape), gt)
    write_trajectory(
        root / "odom.tum", Trajectory(stamps, np.array([planar_matrix(q, 0.0) for q in odom]))
    )
    return root, gt, stamps


def test_read_labelled_cloud(tmp_path):
    pts0, labels0 = S.garage(2).surface_points(0.5)
    write_ply(
        tmp_path / "m.ply",
        {"x": pts0[:, 0], "y": pts0[:, 1], "z": pts0[:, 2], "label": labels0.astype(np.int32)},
    )
    pts, labels = read_labelled_cloud(tmp_path / "m.ply")
    assert np.allclose(pts, pts0, atol=1e-6) and (labels == labels0).all()
    assert pts.shape[1] == 3 and len(labels) == len(pts)
    assert set(np.unique(labels)) <= set(range(8)) and S.COLUMN in labels


def test_unlabelled_map_is_refused_in_semantic_mode(tmp_path, capsys):
    write_ply(
        tmp_path / "bare.ply",
        {"x": np.zeros(3, np.float32), "y": np.zeros(3, np.float32), "z": np.zeros(3, np.float32)},
    )
    rc = main(["localize", str(tmp_path / "bare.ply"), str(tmp_path)])
    assert rc == 2 and "label" in capsys.readouterr().err
    # labels mode (eq. 2 as printed) compares labels only: it needs them as well
    rc = main(["localize", str(tmp_path / "bare.ply"), str(tmp_path), "--mode", "labels"])
    assert rc == 2 and "label" in capsys.readouterr().err


@pytest.mark.slow
def test_localize_command(files, capsys):
    root, gt, stamps = files
    out = root / "traj.tum"
    rc = main(
        [
            "localize",
            str(root / "map.ply"),
            str(root / "scans"),
            "--odometry",
            str(root / "odom.tum"),
            "--segmenter",
            "labels",
            "--particles",
            "10000",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "converged at scan" in err
    assert "ground-truth semantics" in err  # the scans' own labels: said so
    traj = read_tum(out)
    assert len(traj) >= 3
    k = np.searchsorted(stamps, traj.stamps)
    est = planar(traj.poses)
    assert np.max(np.hypot(*(est[:, :2] - gt[k, :2]).T)) < 0.5
    assert np.max(np.abs(np.degrees(wrap(est[:, 2] - gt[k, 2])))) < 2.0
