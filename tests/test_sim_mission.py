"""A tiny simulated mission end to end: bag contents, ground truth, labels, determinism.

The mission (missions.SHORT_SPEC) is built once per test run (tests/conftest.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapweave.geometry import interpolate_poses, inv, project_points
from mapweave.sim.mission import MissionSpec, simulate_mission
from mapweave.sim.raycast import distance_to_surfaces
from mapweave.sim.scenarios import build_scene
from missions import SHORT_SPEC as SPEC


def read_bag(path):
    from mapweave.io import open_input
    from mapweave.types import CameraFrame, ImuBatch, Scan

    scans, frames, imu = [], [], []
    with open_input(path) as r:
        for m in r.messages():
            if isinstance(m, Scan):
                scans.append(m)
            elif isinstance(m, CameraFrame):
                frames.append(m)
            elif isinstance(m, ImuBatch):
                imu.append(m)
    return scans, frames, ImuBatch.concat(imu)


def test_layout_and_manifest(short_mission):
    from mapweave.eval.files import read_markers_json

    out, man = short_mission
    assert (out / "mission.json").is_file() and json.loads((out / "mission.json").read_text())
    assert man["format_version"] == 1 and man["scenario"] == "urban-canyon"
    a = man["agents"][0]
    for f in a["files"].values():
        assert (out / f).is_file(), f
    assert (out / a["bag"] / "metadata.yaml").is_file()
    markers, pairs = read_markers_json(out / "markers.json")
    assert len(markers) >= 10 and len(pairs) == len(markers) * (len(markers) - 1) // 2
    doc = json.loads((out / "markers.json").read_text())
    d0 = doc["pair_distances"][0]
    assert d0["distance"] == pytest.approx(np.linalg.norm(markers[d0["a"]] - markers[d0["b"]]))
    signs = json.loads((out / "signs.json").read_text())["signs"]
    assert {"text", "kind", "cls", "position", "facing"} <= set(signs[0])


def test_bag_opens_with_rosbags_and_the_foundation_reader(short_mission):
    from rosbags.highlevel import AnyReader

    from mapweave.cli import main

    out, man = short_mission
    bag = out / man["agents"][0]["bag"]
    with AnyReader([bag]) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts["/lidar/points"] == 15 and counts["/camera/image_raw"] == 15
    assert counts["/imu/data"] == 301 and counts["/tf_static"] == 1
    assert main(["info", str(bag)]) == 0
    scans, frames, imu = read_bag(bag)
    assert len(scans) == 15 and len(frames) == 15 and len(imu) == 301
    assert frames[0].image.shape == (120, 160, 3)
    assert scans[0].labels is None and scans[0].time_offsets.max() < 0.1  # no label field


def test_point_clouds_carry_no_label_field_like_a_real_sensor(short_mission, tmp_path):
    """Issue 16: no ``label`` field in the bag's PointCloud2 (ring, intensity and time are
    there): scans come without labels; the reader's ``point_labels()`` gives ``labels.npz``'s,
    scan by scan, when the file is beside the bag, and None for the bag alone."""
    import shutil

    from rosbags.highlevel import AnyReader

    out, man = short_mission
    bag = out / man["agents"][0]["bag"]
    with AnyReader([bag]) as r:
        conn = [c for c in r.connections if c.topic == "/lidar/points"]
        _, _, raw = next(r.messages(conn))
        msg = r.deserialize(raw, conn[0].msgtype)
    fields = {f.name for f in msg.fields}
    assert {"x", "y", "z", "intensity", "t", "ring"} <= fields and "label" not in fields
    from mapweave.io import open_input

    scans, _, _ = read_bag(bag)
    assert len(scans) == 15 and all(s.labels is None for s in scans)
    alone = Path(shutil.copytree(bag, tmp_path / "uav0" / "bag"))
    assert open_input(alone).point_labels() is None
    lab = np.load(out / man["agents"][0]["files"]["labels"])
    offs = np.r_[0, np.cumsum(lab["counts"])]
    found = open_input(bag).point_labels()
    for k in (0, 14):
        got = found.at(scans[k].stamp, len(scans[k]))
        np.testing.assert_array_equal(got, lab["labels"][offs[k] : offs[k + 1]])
    assert found.at(scans[3].stamp, len(scans[3]) - 1) is None  # other points: not these
    assert found.at(scans[3].stamp + 0.05, len(scans[3])) is None  # no scan at that stamp


def _world_points(out, agent, scan):
    st = np.load(out / agent["files"]["gt_state"])
    T_bl = np.asarray(json.loads((out / "mission.json").read_text())["sensors"]["T_base_lidar"])
    T = interpolate_poses(st["stamps"], st["T_world_base"], scan.stamp + scan.time_offsets)
    T = np.einsum("nij,jk->nik", T, T_bl)
    return np.einsum("nij,nj->ni", T[:, :3, :3], scan.points.astype(float)) + T[:, :3, 3]


def test_scans_lie_on_the_world_surfaces(short_mission):
    out, man = short_mission
    agent = man["agents"][0]
    scans, _, _ = read_bag(out / agent["bag"])
    world = build_scene("urban-canyon", 0).world
    noise = man["sensors"]["lidar"]["range_noise"]
    for scan in scans[::5]:
        d = distance_to_surfaces(world, _world_points(out, agent, scan)[::3])
        assert 0.3 * noise < np.median(d) < 1.2 * noise
        assert np.percentile(d, 95) < 3 * noise


def test_origin_and_trajectories(short_mission):
    from mapweave.io.trajectory import read_tum

    out, man = short_mission
    agent = man["agents"][0]
    world = read_tum(out / agent["files"]["gt_lidar"])
    local = read_tum(out / agent["files"]["gt_lidar_origin"])
    T_wo = np.asarray(json.loads((out / agent["files"]["origin"]).read_text())["T_world_origin"])
    np.testing.assert_allclose(world.poses[0], T_wo, atol=1e-9)
    np.testing.assert_allclose(local.poses[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(T_wo @ local.poses, world.poses, atol=1e-6)
    assert len(world) == 15


def test_labels_agree_with_the_label_images(short_mission):
    out, man = short_mission
    agent = man["agents"][0]
    scans, frames, _ = read_bag(out / agent["bag"])
    from mapweave.io import open_input

    truth = open_input(out / agent["bag"]).point_labels()
    lab = np.load(out / agent["files"]["labels"])
    limg = np.load(out / agent["files"]["label_images"])
    offs = np.r_[0, np.cumsum(lab["counts"])]
    cam = frames[0].camera
    T_lidar_cam = inv(cam.T_cam_lidar)
    st = np.load(out / agent["files"]["gt_state"])
    T_bl = np.asarray(man["sensors"]["T_base_lidar"])
    agree = total = 0
    for k in (2, 7, 12):
        labels = lab["labels"][offs[k] : offs[k + 1]]
        np.testing.assert_array_equal(labels, truth.at(scans[k].stamp, len(scans[k])))
        pw = _world_points(out, agent, scans[k])
        T_wc = interpolate_poses(st["stamps"], st["T_world_base"], frames[k].stamp) @ T_bl
        T_wc = T_wc @ T_lidar_cam
        pc = pw @ inv(T_wc)[:3, :3].T + inv(T_wc)[:3, 3]
        uv, z = project_points(cam.K, pc)
        ok = (z > 0.5) & np.all(np.isfinite(uv), axis=1)
        col, row = np.rint(uv[ok, 0]).astype(int), np.rint(uv[ok, 1]).astype(int)
        inside = (col >= 1) & (col < cam.width - 1) & (row >= 1) & (row < cam.height - 1)
        col, row, zk, lk = col[inside], row[inside], z[ok][inside], labels[ok][inside]
        # visible: nearest projected point of its pixel; away from label boundaries
        zbuf = np.full((cam.height, cam.width), np.inf)
        np.minimum.at(zbuf, (row, col), zk)
        img = limg["labels"][k]
        win = np.stack([img[row + dr, col + dc] for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
        vis = (zk <= zbuf[row, col] * 1.02 + 0.05) & np.all(win == win[4], axis=0)
        agree += int((img[row[vis], col[vis]] == lk[vis]).sum())
        total += int(vis.sum())
    assert total > 300
    assert agree / total > 0.97


def test_same_seed_same_bags(short_mission, tmp_path):
    out, man = short_mission
    again = tmp_path / "again"
    simulate_mission(MissionSpec(**SPEC), again)
    name = man["agents"][0]["name"]
    a = (out / name / "bag" / "bag.mcap").read_bytes()
    b = (again / name / "bag" / "bag.mcap").read_bytes()
    assert a == b
    for f in ("labels.npz", "gt_state.npz"):
        x, y = np.load(out / name / f), np.load(again / name / f)
        for key in x.files:
            np.testing.assert_array_equal(x[key], y[key])
    other = tmp_path / "other"
    simulate_mission(MissionSpec(**{**SPEC, "seed": 1, "duration": 0.3}), other)
    assert (other / name / "bag" / "bag.mcap").read_bytes()[:200000] != a[:200000]


def test_workers_do_not_change_the_result(tmp_path):
    spec = {**SPEC, "agents": 2, "duration": 0.3, "camera_width": 32, "camera_height": 24}
    simulate_mission(MissionSpec(**{**spec, "workers": 1}), tmp_path / "w1")
    simulate_mission(MissionSpec(**{**spec, "workers": 2}), tmp_path / "w2")
    for name in ("uav0", "uav1"):
        assert (tmp_path / "w1" / name / "bag" / "bag.mcap").read_bytes() == (
            tmp_path / "w2" / name / "bag" / "bag.mcap"
        ).read_bytes()


def test_cli_quick_runs_and_refuses_an_existing_folder(tmp_path):
    from mapweave.cli import main

    out = tmp_path / "cli"
    args = [
        "simulate",
        "--out",
        str(out),
        "--agents",
        "1",
        "--duration",
        "0.3",
        "--lidar",
        "vlp16",
        "--scenario",
        "garage",
        "--workers",
        "1",
        "--quick",
    ]
    assert main(args) == 0
    man = json.loads((out / "mission.json").read_text())
    assert man["scenario"] == "garage" and man["sensors"]["lidar"]["name"] == "vlp16"
    assert main(args) == 2  # exists: InputError, exit code 2
    assert main([*args, "--overwrite"]) == 0
