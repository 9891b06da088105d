"""The session folder: written atomically, loaded back, bad folders rejected with InputError."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapweave.config import MapweaveConfig, load_config
from mapweave.errors import InputError
from mapweave.geometry import make_pose
from mapweave.odometry import FrameDiagnostics
from mapweave.pipeline.local_map import LocalMap
from mapweave.pipeline.session import Session, is_session, write_session
from mapweave.types import Keyframe, Scan, Trajectory


def _result(tmp_path: Path) -> LocalMap:
    """A hand-made result: 4 poses 1 m apart, keyframes at 0 and 2, one voxel per keyframe."""
    from mapweave.mapping.submaps import SubmapCollection

    stamps = np.arange(4) * 0.1
    poses = np.stack([make_pose(t=(float(i), 0.0, 0.0)) for i in range(4)])
    pts = np.array([[2.05, 0.05, 0.05]] * 3, np.float32)
    kfs = [
        Keyframe(
            index=j,
            stamp=stamps[i],
            T_world_lidar=poses[i],
            scan=Scan(stamps[i], pts, intensity=np.array([1, 2, 3], np.float32)),
        )
        for j, i in enumerate((0, 2))
    ]
    sc = SubmapCollection(voxel_size=0.2, num_classes=3)
    probs = np.array([[0.1, 0.8, 0.1]] * 3, np.float32)
    for kf in kfs:
        sc.add(kf.index, kf.T_world_lidar)
        sc.integrate(kf.index, pts, kf.T_world_lidar, probs)
    diags = [
        FrameDiagnostics(index=i, stamp=float(t), mode="lidar", degenerate=i == 3)
        for i, t in enumerate(stamps)
    ]
    return LocalMap(
        agent="r1",
        input_path=tmp_path / "in",
        kind="point-files",
        trajectory=Trajectory(stamps, poses),
        keyframes=kfs,
        keyframe_frames=[0, 2],
        submaps=sc,
        landmarks=[],
        diagnostics=diags,
        timings={"odometry": 0.5},
        ground_truth=Trajectory(stamps, poses),
        wall_s=0.1,
    )


def test_write_and_load(tmp_path):
    res = _result(tmp_path)
    cfg = MapweaveConfig()
    out = write_session(tmp_path / "S", res, cfg)
    assert is_session(out) and not list(tmp_path.glob(".S.*"))  # no temp folder left
    s = Session.load(out)
    m = s.manifest
    assert m["format"] == "mapweave.session" and m["format_version"] == 1
    assert m["counts"]["frames"] == 4 and m["counts"]["keyframes"] == 2
    assert m["counts"]["degenerate_frames"] == 1
    assert abs(m["realtime_factor"] - 3.0) < 1e-9  # 0.3 s of sensor time in 0.1 s
    np.testing.assert_allclose(s.keyframe_trajectory.positions[:, 0], [0.0, 2.0])
    np.testing.assert_array_equal(s.keyframe_cloud(1)["intensity"], [1, 2, 3])
    # the voxel at x = 2.05 in keyframe 0 (world 2.05) and keyframe 1 (world 4.05)
    r = s.submaps().render()
    np.testing.assert_allclose(np.sort(r.points[:, 0]), [2.1, 4.1], atol=1e-9)
    assert (r.labels == 1).all()
    assert load_config(out / "config.yaml") == cfg
    assert s.landmarks() == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stages"][0] == {"name": "odometry", "agent": "r1", "seconds": 0.5}
    with np.load(out / "map.npz") as z:
        assert z["points"].shape == (2, 3) and (z["label"] == 1).all()


def test_existing_folder_needs_overwrite(tmp_path):
    res = _result(tmp_path)
    write_session(tmp_path / "S", res, MapweaveConfig())
    with pytest.raises(InputError, match="already exists"):
        write_session(tmp_path / "S", res, MapweaveConfig())
    write_session(tmp_path / "S", res, MapweaveConfig(), overwrite=True)
    assert Session.load(tmp_path / "S").agent == "r1"


def test_failed_write_leaves_nothing(tmp_path):
    res = _result(tmp_path)
    res.keyframe_frames = []  # inconsistent: keyframe 0 has no frame index
    with pytest.raises(IndexError):
        write_session(tmp_path / "S", res, MapweaveConfig())
    assert not (tmp_path / "S").exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda m: m.unlink(), "no manifest.json"),
        (lambda m: m.write_text("{not json"), "corrupt manifest"),
        (lambda m: m.write_text(json.dumps({"format": "other"})), "not a mapweave session"),
        (
            lambda m: m.write_text(
                json.dumps({"format": "mapweave.session", "format_version": 99})
            ),
            "format_version 99",
        ),
    ],
)
def test_bad_manifest(tmp_path, damage, message):
    out = write_session(tmp_path / "S", _result(tmp_path), MapweaveConfig())
    damage(out / "manifest.json")
    with pytest.raises(InputError, match=message):
        Session.load(out)


def test_not_a_folder(tmp_path):
    with pytest.raises(InputError, match="no manifest.json"):
        Session.load(tmp_path / "missing")


def test_report_reads_a_session(tmp_path):
    """A session is also a run folder (docs/run_folder.md): `mapweave report` works on it."""
    from mapweave.report.run_folder import load_run

    out = write_session(tmp_path / "S", _result(tmp_path), MapweaveConfig())
    run = load_run(out)
    assert run.name == "r1" and [a.name for a in run.agents] == ["r1"]
    assert run.agents[0].ground_truth is not None and len(run.map_points) == 2


def test_diagnostics_read_back_and_bad_file(tmp_path):
    out = write_session(tmp_path / "S", _result(tmp_path), MapweaveConfig())
    frames = Session.load(out).diagnostics()
    assert [f["degenerate"] for f in frames] == [False, False, False, True]
    assert all(f["weak_direction"] is None for f in frames)  # none computed in the hand-made run
    (out / "diagnostics.json").write_text("{not json")
    with pytest.raises(InputError, match="corrupt diagnostics") as e:
        Session.load(out).diagnostics()
    assert "diagnostics.json" in str(e.value)
    (out / "diagnostics.json").write_text(json.dumps({"format": "other", "frames": []}))
    with pytest.raises(InputError, match="mapweave.diagnostics"):
        Session.load(out).diagnostics()
    (out / "diagnostics.json").unlink()
    assert Session.load(out).diagnostics() is None
