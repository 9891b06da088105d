"""Ouster packet bags (issue 20 item 1): the real ROS 1 sample bag and simulated ROS 2 ones.

Ground truth: the real bag's sensor stood still indoors (gravity on the IMU, no rotation, a
0.1 s sweep turning clockwise, as Ouster documents), its packets' own record times; the
simulated bag's flight (poses, angular rate, per-sweep return counts) from the simulator.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.io import open_input
from mapweave.types import ImuBatch, Scan

core = pytest.importorskip("ouster.sdk.core", reason="ouster-sdk not installed (make install)")

LIDAR, IMU, META = "/os_node0/lidar_packets", "/os_node0/imu_packets", "/os_node0/metadata"


def _split(reader):
    scans, imu = [], []
    for m in reader.messages(("lidar", "imu")):
        (scans if isinstance(m, Scan) else imu).append(m)
    return scans, imu


def _record_ns(reader, topic):
    return [ts for _, ts, _ in reader.raw({topic})]


def test_real_bag_info(ouster_bag):
    with open_input(ouster_bag) as r:
        info = r.info()
    streams = {s.name: s for s in info.streams}
    lidar, imu = streams[LIDAR], streams[IMU]
    assert (lidar.kind, lidar.count, lidar.usable) == ("lidar", 1, True)  # 32 packets, one scan
    assert "OS-0-128" in lidar.note and "32 packets" in lidar.note
    assert (imu.kind, imu.count, imu.usable) == ("imu", 10, True)
    assert streams[META].kind == "metadata" and streams[META].usable
    assert f"lidar topic: {LIDAR}" in info.notes and f"imu topic: {IMU}" in info.notes


def test_real_bag_cli_info_json(ouster_bag):
    from typer.testing import CliRunner

    from mapweave.cli import app

    res = CliRunner().invoke(app, ["info", "--json", str(ouster_bag)])
    assert res.exit_code == 0, res.output
    streams = {s["name"]: s for s in json.loads(res.output)["streams"]}
    assert streams[LIDAR]["kind"] == "lidar" and streams[LIDAR]["count"] == 1
    assert streams[IMU]["kind"] == "imu" and streams[IMU]["usable"]


def test_real_bag_scan_and_imu(ouster_bag):
    with open_input(ouster_bag) as r:
        scans, imu = _split(r)
        lidar_ns, imu_ns = _record_ns(r, LIDAR), _record_ns(r, IMU)
        T_imu_lidar = r.static_transform("imu", "lidar")
    assert len(scans) == 1
    scan = scans[0]
    # 128 beams x 512 columns at 10 Hz: per-point times over one period
    assert scan.ring.max() == 127 and 20_000 < len(scan) <= 128 * 512
    assert 0.095 < scan.time_offsets.max() <= 0.1 and scan.time_offsets.min() == 0.0
    # the internal-oscillator clock is mapped onto record time: the sweep starts about one
    # packet period (~3 ms) before the first packet was recorded, never after it
    assert -0.02 < scan.stamp - lidar_ns[0] * 1e-9 < 0.0
    # the column firing time follows the head's rotation: clockwise seen from above (Ouster's
    # convention), one turn over the sweep
    t, az = scan.time_offsets, np.arctan2(scan.points[:, 1], scan.points[:, 0])
    cols = np.unique(t)
    mean_az = [np.angle(np.exp(1j * az[t == c]).mean()) for c in cols]
    turn = np.unwrap(mean_az)[-1] - mean_az[0]
    assert -2 * np.pi * 1.02 < turn < -2 * np.pi * 0.95
    # a stationary sensor: gravity on the accelerometer, no rotation on the gyro
    batch = ImuBatch(
        np.concatenate([b.stamps for b in imu]),
        np.concatenate([b.gyro for b in imu]),
        np.concatenate([b.accel for b in imu]),
    )
    assert len(batch.stamps) == 10
    assert np.all(np.linalg.norm(batch.accel, axis=1) > 9.0)
    assert np.all(np.linalg.norm(batch.accel, axis=1) < 10.8)
    assert np.all(np.linalg.norm(batch.gyro, axis=1) < 0.05)  # rad/s
    assert np.allclose(np.diff(batch.stamps), 0.01, atol=0.001)  # 100 Hz sensor clock
    # one sensor clock for both streams; this bag's driver recorded the IMU packets ~32 ms
    # sooner after measurement than the LiDAR packets, so record times differ by that much
    assert abs(batch.stamps[0] - imu_ns[0] * 1e-9) < 0.05
    # the extrinsic from the metadata: the IMU a few millimetres from the sensor origin
    assert np.allclose(T_imu_lidar[:3, :3], np.eye(3)) and np.linalg.norm(T_imu_lidar[:3, 3]) < 0.03


def _ros2_copy(src, dst, keep_metadata: bool):
    """The ROS 1 sample rewritten as a ROS 2 bag (ouster_sensor_msgs), optionally without its
    metadata topic; returns the metadata JSON."""
    from mapweave.io.ros2_writer import Ros2BagWriter
    from mapweave.io.ros_msgs import typestore

    types = typestore().types
    meta = None
    with open_input(src) as r, Ros2BagWriter(dst) as bag:
        for conn, ts, raw in r.raw(set(r.topics)):
            msg = r.bag.deserialize(raw, conn.msgtype)
            if conn.topic == META:
                meta = msg.data
                if keep_metadata:
                    bag.add_message(conn.topic, "std_msgs/msg/String", ts, msg)
                continue
            out = types["ouster_sensor_msgs/msg/PacketMsg"](buf=np.asarray(msg.buf, np.uint8))
            bag.add_message(conn.topic, "ouster_sensor_msgs/msg/PacketMsg", ts, out)
    return meta


def test_ros2_packets_and_missing_metadata(ouster_bag, tmp_path):
    with open_input(ouster_bag) as r:
        ref, _ = _split(r)
    meta = _ros2_copy(ouster_bag, tmp_path / "with", keep_metadata=True)
    with open_input(tmp_path / "with") as r:
        scans, imu = _split(r)
    assert len(scans) == 1 and np.array_equal(scans[0].points, ref[0].points)
    assert sum(len(b.stamps) for b in imu) == 10

    _ros2_copy(ouster_bag, tmp_path / "without", keep_metadata=False)
    with open_input(tmp_path / "without") as r:
        with pytest.raises(InputError, match=r"without.*metadata.*--metadata FILE"):
            next(r.scans())
        info = r.info()
    lidar = next(s for s in info.streams if s.name == LIDAR)
    assert not lidar.usable and "--metadata" in lidar.note
    (tmp_path / "meta.json").write_text(meta)
    with open_input(tmp_path / "without", metadata=tmp_path / "meta.json") as r:
        scans, _ = _split(r)
    assert np.array_equal(scans[0].points, ref[0].points)
    # a metadata file that is not one
    (tmp_path / "bad.json").write_text('{"lidar_mode": 3}')
    with pytest.raises(InputError, match=r"bad.json \[--metadata\].*metadata JSON"):
        next(open_input(tmp_path / "without", metadata=tmp_path / "bad.json").scans())
    with pytest.raises(InputError, match=r"nope.json.*cannot read"):
        next(open_input(tmp_path / "without", metadata=tmp_path / "nope.json").scans())


def test_truncated_packet_is_skipped_with_a_warning(ouster_bag, tmp_path, caplog):
    """A cut packet loses its 16 columns (a warning says so); the scan keeps the rest."""
    from mapweave.io.ros2_writer import Ros2BagWriter
    from mapweave.io.ros_msgs import typestore

    packet = typestore().types["ouster_sensor_msgs/msg/PacketMsg"]
    with open_input(ouster_bag) as r:
        ref, _ = _split(r)
        msgs = [
            (c.topic, c.msgtype, ts, r.bag.deserialize(raw, c.msgtype))
            for c, ts, raw in r.raw(set(r.topics))
        ]
    lidar = [i for i, m in enumerate(msgs) if m[0] == LIDAR]
    with Ros2BagWriter(tmp_path / "bag") as bag:
        for i, (topic, typ, ts, msg) in enumerate(msgs):
            if typ == "std_msgs/msg/String":
                bag.add_message(topic, typ, ts, msg)
                continue
            buf = np.asarray(msg.buf, np.uint8)
            buf = buf[: len(buf) // 2] if i == lidar[10] else buf
            bag.add_message(topic, "ouster_sensor_msgs/msg/PacketMsg", ts, packet(buf=buf))
    with open_input(tmp_path / "bag") as r:
        scans, _ = _split(r)
    assert "skipped 1 Ouster packets" in caplog.text
    assert len(scans) == 1
    cols = np.unique(scans[0].time_offsets)
    assert len(cols) <= 512 - 16 and len(scans[0]) < len(ref[0])


def test_cli_metadata_option(ouster_bag, tmp_path):
    from mapweave.cli import main

    meta = _ros2_copy(ouster_bag, tmp_path / "bag", keep_metadata=False)
    (tmp_path / "meta.json").write_text(meta)
    out = tmp_path / "t.tum"
    assert main(["odometry", str(tmp_path / "bag"), "--out", str(out)]) == 2
    assert not out.exists()
    args = ["odometry", str(tmp_path / "bag"), "--out", str(out), "--metadata"]
    assert main([*args, str(tmp_path / "meta.json")]) == 0
    assert len([ln for ln in out.read_text().splitlines() if not ln.startswith("#")]) == 1
    session = tmp_path / "session"
    args = ["map", str(tmp_path / "bag"), "--out", str(session), "--metadata"]
    assert main([*args, str(tmp_path / "meta.json")]) == 0
    assert (session / "trajectory.tum").is_file()


def test_without_sdk_the_packets_say_how_to_install(ouster_bag, monkeypatch):
    from mapweave.io import ouster

    monkeypatch.setattr(ouster, "sdk", lambda: None)
    with open_input(ouster_bag) as r:
        with pytest.raises(InputError, match="ouster-sdk.*--no-deps"):
            next(r.scans())
        lidar = next(s for s in r.info().streams if s.name == LIDAR)
    assert not lidar.usable and "ouster-sdk" in lidar.note


@pytest.mark.slow
def test_simulated_packet_bag_odometry(tmp_path):
    """A 4 s flight recorded as Ouster packets: decoded and run through odometry with IMU."""
    from mapweave.cli import main
    from mapweave.eval.trajectory import ate
    from mapweave.io.trajectory import read_trajectory
    from mapweave.sim.ouster_bag import write_ouster_bag

    files = write_ouster_bag(tmp_path, duration=4.0, seed=3)
    gt = read_trajectory(tmp_path / files["gt_lidar"])
    state = np.load(tmp_path / files["gt_state"])
    counts = np.load(tmp_path / files["labels"])["counts"]
    with open_input(tmp_path / "bag") as r:
        info = {s.kind: s for s in r.info().streams}
        next(r.scans())  # a first, partial pass (the pipeline peeks at the first scan)
        scans, imu = _split(r)  # the next pass still yields every scan
    assert info["lidar"].count == files["scans"] == 40 and info["imu"].usable
    assert abs(info["lidar"].rate - 10.0) < 0.2 and abs(info["imu"].rate - 100.0) < 2
    # every return of the simulator is one decoded point, at its sweep's stamp (the ~0.2 ms
    # receive latency is the only error the clock mapping keeps)
    assert [len(s) for s in scans] == counts.tolist()
    assert np.allclose([s.stamp for s in scans], gt.stamps, atol=1e-3)
    # IMU packets: the true angular rate within bias + noise, gravity on z at hover
    stamps = np.concatenate([b.stamps for b in imu])
    gyro = np.concatenate([b.gyro for b in imu])
    assert len(stamps) == len(state["stamps"])
    assert np.allclose(stamps, state["stamps"], atol=1e-3)
    assert np.abs(gyro - state["angular_velocity"]).max() < 0.05
    out = tmp_path / "odo.tum"
    assert main(["odometry", str(tmp_path / "bag"), "--out", str(out)]) == 0
    err = ate(gt, read_trajectory(out), max_diff=0.01)
    assert err.stats.rmse < 0.05  # measured 0.003 m
    # and a map: the session holds every scan's pose and a submap
    session = tmp_path / "session"
    assert main(["map", str(tmp_path / "bag"), "--out", str(session)]) == 0
    poses = read_trajectory(session / "trajectory.tum")
    assert len(poses) == 40 and ate(gt, poses, max_diff=0.01).stats.rmse < 0.05
