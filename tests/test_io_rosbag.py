"""ROS bag reading (RosbagReader) and writing (Ros2BagWriter): round trips, layouts, bad input."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapweave.errors import InputError
from mapweave.geometry import make_pose, so3_exp
from mapweave.io import detect, open_input
from mapweave.io.ros2_writer import Ros2BagWriter
from mapweave.io.ros_cloud import normalise_times, scan_from_cloud
from mapweave.io.rosbag import RosbagReader
from mapweave.types import CameraFrame, CameraModel, ImuBatch, Scan
from ros_fixtures import TS2, header, pack_cloud, ros1_typestore, write_ros1, write_ros2_raw

EPOCH = 1_700_000_000
T_CAM_LIDAR = make_pose(so3_exp(np.array([1.2, -0.3, 0.4])), np.array([0.1, -0.05, 0.2]))


@pytest.fixture(autouse=True)
def _propagate_logs(monkeypatch):
    # the CLI sets propagate=False on "mapweave"; caplog listens on the root logger
    monkeypatch.setattr(logging.getLogger("mapweave"), "propagate", True)


def make_scans(rng, n=4, pts=300, t0=EPOCH):
    scans = []
    for i in range(n):
        offs = np.sort(rng.uniform(0, 0.1, pts)).astype(np.float32).astype(np.float64)
        scans.append(
            Scan(
                stamp=t0 + i / 8,
                points=rng.normal(0, 10, (pts, 3)),
                intensity=rng.uniform(0, 255, pts),
                time_offsets=offs,
                labels=rng.integers(0, 20, pts),
                ring=rng.integers(0, 64, pts),
            )
        )
    return scans


def camera():
    K = np.array([[500.0, 0, 320.5], [0, 510.0, 240.25], [0, 0, 1]])
    return CameraModel(64, 48, K, dist=np.array([0.1, -0.2, 0.001, 0.002, 0.03]), frame_id="cam")


def write_full_bag(path: Path, storage: str, rng):
    """A bag with everything the writer knows; returns the ground truth written."""
    scans = make_scans(rng)
    imu = ImuBatch(
        EPOCH + np.arange(40) * 0.0125,
        rng.normal(size=(40, 3)),
        rng.normal(size=(40, 3)),
        frame_id="imu",
    )
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    mono16 = rng.integers(0, 65536, (48, 64), dtype=np.uint16)
    with Ros2BagWriter(path, storage=storage) as bag:
        bag.add_tf_static([("cam", "lidar", T_CAM_LIDAR), ("base", "cam", np.eye(4))], EPOCH)
        bag.add_camera_info("/cam/camera_info", EPOCH, camera())
        for s in scans:
            bag.add_scan("/lidar/points", s, frame_id="lidar")
        bag.add_imu("/imu", imu)
        for k, enc in enumerate(("rgb8", "bgr8")):
            bag.add_image(f"/cam/{enc}", CameraFrame(EPOCH + 0.05 * k, rgb, frame_id="cam"), enc)
        bag.add_image("/depth", CameraFrame(EPOCH + 0.3, mono16, frame_id="cam"), "mono16")
        bag.add_compressed_image(
            "/cam/image/compressed", CameraFrame(EPOCH + 0.2, rgb, frame_id="cam"), "png"
        )
    return {"scans": scans, "imu": imu, "rgb": rgb, "mono16": mono16}


# -- round trips ----------------------------------------------------------------------------
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_ros2(tmp_path, storage):
    truth = write_full_bag(tmp_path / "bag", storage, np.random.default_rng(3))
    assert detect(tmp_path / "bag").kind == "ros2-bag"
    with open_input(tmp_path / "bag", camera_topic="/cam/bgr8") as r:
        assert isinstance(r, RosbagReader)
        out = list(r.messages())
    scans = [m for m in out if isinstance(m, Scan)]
    assert len(scans) == len(truth["scans"])
    for got, want in zip(scans, truth["scans"], strict=True):
        assert got.stamp == want.stamp  # float64 epoch stamps come back bit-exact
        np.testing.assert_array_equal(got.points, want.points)
        np.testing.assert_array_equal(got.intensity, want.intensity)
        np.testing.assert_array_equal(got.time_offsets, want.time_offsets)
        np.testing.assert_array_equal(got.labels, want.labels)
        np.testing.assert_array_equal(got.ring, want.ring)
        assert got.frame_id == "lidar"
    assert [s.index for s in scans] == list(range(len(scans)))
    imu = ImuBatch.concat([m for m in out if isinstance(m, ImuBatch)])
    np.testing.assert_array_equal(imu.stamps, truth["imu"].stamps)
    np.testing.assert_array_equal(imu.gyro, truth["imu"].gyro)
    np.testing.assert_array_equal(imu.accel, truth["imu"].accel)
    stamps = [m.stamp for m in out]
    assert stamps == sorted(stamps)
    (frame,) = [m for m in out if isinstance(m, CameraFrame)]
    np.testing.assert_array_equal(frame.image, truth["rgb"])  # bgr8 comes back as RGB
    cam = frame.camera
    np.testing.assert_array_equal(cam.K, camera().K)
    np.testing.assert_array_equal(cam.dist, camera().dist)
    assert (cam.width, cam.height, cam.frame_id) == (64, 48, "cam")
    np.testing.assert_allclose(cam.T_cam_lidar, T_CAM_LIDAR, atol=1e-12)


def test_round_trip_images_and_header_nanoseconds(tmp_path):
    truth = write_full_bag(tmp_path / "bag", "mcap", np.random.default_rng(4))
    for topic, want in (
        ("/cam/rgb8", truth["rgb"]),
        ("/depth", truth["mono16"]),
        ("/cam/image/compressed", truth["rgb"]),
    ):
        with RosbagReader(tmp_path / "bag", camera_topic=topic) as r:
            (frame,) = list(r.frames())
        np.testing.assert_array_equal(frame.image, want)
        assert frame.image.dtype == want.dtype
    # the stored header stamps, read with rosbags directly: EPOCH + i/8 s is exact in ns
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag"]) as raw:
        conns = [c for c in raw.connections if c.topic == "/lidar/points"]
        got = [raw.deserialize(d, c.msgtype).header.stamp for c, _, d in raw.messages(conns)]
    assert [(s.sec, s.nanosec) for s in got] == [(EPOCH, i * 125_000_000) for i in range(4)]


def test_info_of_written_bag(tmp_path):
    write_full_bag(tmp_path / "bag", "sqlite3", np.random.default_rng(5))
    with RosbagReader(tmp_path / "bag") as r:
        info = r.info()
    streams = {s.name: s for s in info.streams}
    lidar = streams["/lidar/points"]
    assert (lidar.kind, lidar.count, lidar.frame_id) == ("lidar", 4, "lidar")
    assert lidar.fields == [
        "x:f32",
        "y:f32",
        "z:f32",
        "intensity:f32",
        "t:f32",
        "label:u16",
        "ring:u16",
    ]
    assert lidar.rate == pytest.approx(8.0)
    assert streams["/imu"].count == 40 and streams["/imu"].rate == pytest.approx(80.0)
    assert streams["/cam/camera_info"].kind == "camera_info"
    assert all(s.usable for s in info.streams)
    assert any(
        c.startswith("CameraInfo /cam/camera_info: 64x48 fx=500.00") for c in info.calibration
    )
    assert any(c.startswith("tf_static: cam -> lidar") for c in info.calibration)
    assert any("several" in n and "--camera-topic" in n for n in info.notes)


def test_ros1_bag_round_trip(tmp_path):
    ts = ros1_typestore()
    t = ts.types
    rng = np.random.default_rng(6)
    xyz = rng.normal(size=(50, 3)).astype(np.float32)
    layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("time", 12, "f4")]
    offs = np.linspace(0, 0.099, 50).astype(np.float32)
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "time": offs}
    ns0 = EPOCH * 10**9 + 250_000_000
    clouds = [
        pack_cloud(
            layout,
            cols,
            ns0 + i * 10**8,
            point_step=16,
            width=50,
            ts=ts,
            ros1=True,
            frame_id="velodyne",
        )
        for i in range(3)
    ]
    vec = t["geometry_msgs/msg/Vector3"]
    imu = t["sensor_msgs/msg/Imu"](
        header=header(ts, ns0, "imu", ros1=True),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=vec(x=0.1, y=0.2, z=0.3),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec(x=0.0, y=0.0, z=9.81),
        linear_acceleration_covariance=np.zeros(9),
    )
    K = camera().K
    info = t["sensor_msgs/msg/CameraInfo"](
        header=header(ts, ns0, "cam", ros1=True),
        height=48,
        width=64,
        distortion_model="plumb_bob",
        D=np.array([0.1, 0, 0, 0, 0.0]),
        K=K.reshape(9),
        R=np.eye(3).reshape(9),
        P=np.zeros(12),
        binning_x=0,
        binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )
    msgs = [
        ("/cam/camera_info", "sensor_msgs/msg/CameraInfo", ns0, info),
        ("/imu/data", "sensor_msgs/msg/Imu", ns0, imu),
    ]
    msgs += [
        ("/velodyne_points", "sensor_msgs/msg/PointCloud2", ns0 + i * 10**8 + 10**7, c)
        for i, c in enumerate(clouds)
    ]
    write_ros1(tmp_path / "x.bag", msgs, ts)
    assert detect(tmp_path / "x.bag").kind == "ros1-bag"
    with open_input(tmp_path / "x.bag") as r:
        assert r.kind == "ros1-bag"
        out = list(r.messages())
        cam = r.camera_model()
    scans = [m for m in out if isinstance(m, Scan)]
    assert [s.stamp for s in scans] == [EPOCH + 0.25 + i * 0.1 for i in range(3)]
    np.testing.assert_array_equal(scans[0].points, xyz)
    np.testing.assert_array_equal(scans[0].time_offsets, offs.astype(np.float64))
    (batch,) = [m for m in out if isinstance(m, ImuBatch)]
    np.testing.assert_array_equal(batch.gyro, [[0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(cam.K, K)  # ROS 1 upper-case K, D fields
    assert cam.dist[0] == 0.1


# -- PointCloud2 layouts and per-point time --------------------------------------------------
def test_unusual_layout_big_endian_padded_organised():
    """float64 x, float32 y/z at odd offsets, uint16 intensity, uint32 ns time, uint8 ring,
    junk padding in point_step and row_step, big-endian, 2 x 3 organised."""
    layout = [
        ("x", 0, "f8"),
        ("intensity", 8, "u2"),
        ("y", 12, "f4"),
        ("z", 16, "f4"),
        ("t", 20, "u4"),
        ("ring", 25, "u1"),
    ]
    cols = {
        "x": [1.5, -2.25, 3.0, 4.125, 5.0, -6.5],
        "y": [0.5, 1.0, 1.5, 2.0, 2.5, 3.0],
        "z": [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0],
        "intensity": [0, 10, 200, 65535, 7, 8],
        "t": [0, 20_000_000, 40_000_000, 60_000_000, 80_000_000, 99_000_000],
        "ring": [0, 1, 2, 0, 1, 2],
    }
    ns = EPOCH * 10**9 + 5
    msg = pack_cloud(layout, cols, ns, point_step=32, width=3, height=2, row_pad=12, bigendian=True)
    scan = scan_from_cloud(msg, "/ouster/points", max_sweep=0.15)
    want = np.array([cols["x"], cols["y"], cols["z"]]).T
    np.testing.assert_array_equal(scan.points, want.astype(np.float32))
    np.testing.assert_array_equal(scan.intensity, cols["intensity"])
    np.testing.assert_array_equal(scan.ring, cols["ring"])
    np.testing.assert_allclose(scan.time_offsets, np.array(cols["t"]) * 1e-9, rtol=0, atol=1e-15)
    assert scan.stamp == EPOCH + 5e-9


def test_unusual_layout_through_a_bag(tmp_path):
    layout = [
        ("t", 0, "u4"),
        ("x", 4, "f8"),
        ("y", 12, "f8"),
        ("z", 20, "f8"),
        ("reflectivity", 28, "u1"),
    ]
    cols = {
        "t": [3, 1000, 50_000_000],
        "x": [1.0, 2.0, 3.0],
        "y": [0.0, -1.0, 1e-3],
        "z": [2.0, 2.5, 3.0],
        "reflectivity": [9, 99, 255],
    }
    ns = EPOCH * 10**9
    msgs = [
        (
            "/points",
            "sensor_msgs/msg/PointCloud2",
            ns + i * 10**8,
            pack_cloud(layout, cols, ns + i * 10**8, point_step=30, width=3),
        )
        for i in range(5)
    ]
    write_ros2_raw(tmp_path / "bag", msgs, "sqlite3")
    with RosbagReader(tmp_path / "bag") as r:
        scans = list(r.scans())
    assert len(scans) == 5
    np.testing.assert_array_equal(scans[2].points[:, 0], [1, 2, 3])
    np.testing.assert_array_equal(scans[2].intensity, [9, 99, 255])
    np.testing.assert_allclose(scans[2].time_offsets, [3e-9, 1e-6, 0.05], rtol=1e-12)


@pytest.mark.parametrize(
    "values, header_ns, max_sweep, stamp, offsets",
    [
        # Ouster t: uint32 ns relative to the header stamp
        (np.array([0, 50_000_000, 99_000_000], np.uint32), 10**18, 0.15, 1e9, [0, 0.05, 0.099]),
        # Livox offset_time in a 100 Hz packet: uint32 ns spanning only 0.1 ms
        (np.array([1000, 51_000, 101_000], np.uint32), 10**18, 0.015, 1e9, [1e-6, 5.1e-5, 1.01e-4]),
        # Velodyne time: float32 s relative (negative: header stamped at the end of the sweep)
        (np.array([-0.1, -0.05, 0.0], np.float32), 10**18, 0.15, 1e9, [-0.1, -0.05, 0.0]),
        # microseconds as uint32
        (np.array([0, 40_000, 99_000], np.uint32), 10**18, 0.15, 1e9, [0, 0.04, 0.099]),
        # Hesai timestamp: float64 absolute seconds
        (np.array([1e9 + 0.01, 1e9 + 0.06]), 10**18, 0.15, 1e9, [0.01, 0.06]),
        # absolute uint64 ns; header stamp zero → stamp is the earliest point time
        (np.array([10**18 + 7, 10**18 + 20_000_007], np.uint64), 0, 0.15, 1e9 + 7e-9, [0, 0.02]),
        # small simulator clock: relative seconds while the header is at 5 s
        (np.array([0.0, 0.05], np.float32), 5 * 10**9, 0.15, 5.0, [0, 0.05]),
    ],
)
def test_time_units_are_normalised(values, header_ns, max_sweep, stamp, offsets):
    got_stamp, got = normalise_times(values, header_ns, max_sweep=max_sweep)
    assert got_stamp == pytest.approx(stamp, abs=1e-9)
    np.testing.assert_allclose(got, offsets, rtol=1e-6, atol=1e-12)


def test_nan_points_dropped_and_counted(caplog):
    layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")]
    cols = {"x": [1.0, np.nan, 3.0, np.inf], "y": [0.0] * 4, "z": [1.0, 1.0, np.nan, 1.0]}
    msg = pack_cloud(layout, cols, EPOCH * 10**9, point_step=12, width=4)
    with caplog.at_level(logging.WARNING):
        scan = scan_from_cloud(msg, "/pts")
    np.testing.assert_array_equal(scan.points, [[1, 0, 1]])
    assert "dropped 3 of 4 points" in caplog.text


def test_cloud_without_xyz_names_topic_and_fields():
    msg = pack_cloud(
        [("range", 0, "f4"), ("intensity", 4, "u2")],
        {"range": [1.0], "intensity": [3]},
        0,
        point_step=8,
        width=1,
    )
    with pytest.raises(InputError, match=r"/scan.*no x/y/z.*range, intensity"):
        scan_from_cloud(msg, "/scan")


# -- bad input ------------------------------------------------------------------------------
def test_empty_duplicated_and_out_of_order_clouds(tmp_path, caplog):
    layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")]
    one = {"x": [1.0], "y": [2.0], "z": [3.0]}
    base = EPOCH * 10**9
    # (header ns, bag ns, points)
    plan = [
        (0, 1, 1),
        (2, 3, 1),
        (1, 4, 1),
        (3, 5, 0),
        (4, 6, 1),
        (4, 7, 1),
        (0, 30, 1),
        (31, 32, 1),
    ]
    msgs = [
        (
            "/p",
            "sensor_msgs/msg/PointCloud2",
            base + b * 10**8,
            pack_cloud(
                layout, {k: v * n for k, v in one.items()}, base + h * 10**8, point_step=12, width=n
            ),
        )
        for h, b, n in plan
    ]
    write_ros2_raw(tmp_path / "bag", msgs)
    with caplog.at_level(logging.WARNING), RosbagReader(tmp_path / "bag") as r:
        stamps = [round((s.stamp - EPOCH) * 10) for s in r.scans()]
    # 1 is re-sorted (within the 1 s window); 3 is empty; the duplicate 4 and the late 0 dropped
    assert stamps == [0, 1, 2, 4, 31]
    assert "skipped 1 empty PointCloud2" in caplog.text
    assert "dropped 2 messages on /p" in caplog.text


def _big_bag(path: Path, n=12):
    scans = make_scans(np.random.default_rng(7), n=n, pts=20_000)  # ~480 kB each, 1 MB chunks
    with Ros2BagWriter(path) as bag:
        for s in scans:
            bag.add_scan("/lidar", s)
    return scans


@pytest.mark.parametrize("bare", [True, False])
def test_cut_off_mcap_reads_complete_part(tmp_path, caplog, bare):
    scans = _big_bag(tmp_path / "bag")
    mcap = tmp_path / "bag" / "bag.mcap"
    data = mcap.read_bytes()
    target = tmp_path / "cut.mcap" if bare else tmp_path / "bag" / "bag.mcap"
    target.write_bytes(data[: int(len(data) * 0.7)])
    with caplog.at_level(logging.WARNING), open_input(target if bare else tmp_path / "bag") as r:
        got = list(r.scans())
        info = r.info()
    assert 2 <= len(got) < len(scans)
    for a, b in zip(got, scans, strict=False):
        np.testing.assert_array_equal(a.points, b.points)
    assert "cut off" in caplog.text
    assert any("cut off" in n for n in info.notes)


def test_cut_off_ros1_and_sqlite_give_clean_errors(tmp_path, ouster_bag):
    cut = tmp_path / "cut.bag"
    data = ouster_bag.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.bag.*reindex"):
        RosbagReader(cut)
    write_full_bag(tmp_path / "sq", "sqlite3", np.random.default_rng(8))
    db = tmp_path / "sq" / "sq.db3"
    db.write_bytes(db.read_bytes()[:20_000])
    with pytest.raises(InputError, match=r"sq.*sqlite3 storage is damaged or cut off"):
        list(RosbagReader(tmp_path / "sq").scans())


def test_ouster_bag_vendor_topics(ouster_bag, monkeypatch):
    """Without ouster-sdk the packet topics are listed and say how to read them (with it they
    are decoded: tests/test_ouster.py)."""
    from mapweave.io import ouster

    monkeypatch.setattr(ouster, "sdk", lambda: None)
    with open_input(ouster_bag) as r:
        info = r.info()
        with pytest.raises(InputError, match="ouster-sdk"):
            next(r.scans())
    streams = {s.name: s for s in info.streams}
    assert info.kind == "ros1-bag"
    assert streams["/os_node0/lidar_packets"].count == 32
    assert streams["/os_node0/imu_packets"].count == 10
    assert streams["/os_node0/metadata"].msgtype == "std_msgs/msg/String"
    assert streams["/os_node0/lidar_packets"].msgtype == "ouster_ros/msg/PacketMsg"
    assert not streams["/os_node0/lidar_packets"].usable
    assert "ouster-sdk" in streams["/os_node0/lidar_packets"].note


def test_topic_choice(tmp_path):
    scans = make_scans(np.random.default_rng(9), n=2, pts=10)
    with Ros2BagWriter(tmp_path / "bag") as bag:
        for s in scans:
            bag.add_scan("/a/points", s)
            bag.add_scan("/b/points", s.select(np.arange(5)))
    with pytest.raises(InputError, match=r"/a/points, /b/points.*--lidar-topic"):
        RosbagReader(tmp_path / "bag").require_lidar()
    with pytest.raises(InputError, match=r"/nope.*candidates: /a/points, /b/points"):
        RosbagReader(tmp_path / "bag", lidar_topic="/nope")
    with RosbagReader(tmp_path / "bag", lidar_topic="/b/points") as r:
        assert [len(s) for s in r.scans()] == [5, 5]


# -- writer ---------------------------------------------------------------------------------
def test_writer_is_atomic(tmp_path):
    with pytest.raises(RuntimeError), Ros2BagWriter(tmp_path / "bag") as bag:
        bag.add_scan("/lidar", make_scans(np.random.default_rng(1), n=1)[0])
        raise RuntimeError("simulated failure")
    assert os.listdir(tmp_path) == []
    with Ros2BagWriter(tmp_path / "bag", storage="sqlite3") as bag:
        bag.add_imu("/imu", ImuBatch([1.0], [[0, 0, 0]], [[0, 0, 9.81]]))
    assert sorted(os.listdir(tmp_path / "bag")) == [".mapweave.json", "bag.db3", "metadata.yaml"]
    assert "mapweave_format_version" in (tmp_path / "bag" / "metadata.yaml").read_text()
    with pytest.raises(InputError, match="already exists"), Ros2BagWriter(tmp_path / "bag"):
        pass
    with (
        pytest.raises(InputError, match="does not fit encoding mono8"),
        Ros2BagWriter(tmp_path / "other") as bag,
    ):
        bag.add_image("/img", CameraFrame(1.0, np.zeros((4, 4, 3), np.uint8)), "mono8")
    assert sorted(os.listdir(tmp_path)) == ["bag"]


def _compressed_png_bag(path, datas) -> None:
    """A ROS 2 bag of one CompressedImage ('png') per byte array on topic /c, 1 s apart."""
    t = TS2.types
    msgs = [
        (
            "/c",
            "sensor_msgs/msg/CompressedImage",
            (EPOCH + i) * 10**9,
            t["sensor_msgs/msg/CompressedImage"](
                header=header(TS2, (EPOCH + i) * 10**9, "c"), format="png", data=d
            ),
        )
        for i, d in enumerate(datas)
    ]
    write_ros2_raw(path, msgs)


def test_corrupt_compressed_image_is_skipped(tmp_path, caplog):
    ok, png = cv2.imencode(".png", np.full((4, 4, 3), 7, np.uint8))
    _compressed_png_bag(tmp_path / "bag", [png.reshape(-1), np.frombuffer(b"garbage", np.uint8)])
    with caplog.at_level(logging.WARNING), RosbagReader(tmp_path / "bag") as r:
        frames = list(r.frames())
    assert len(frames) == 1 and frames[0].image.shape == (4, 4, 3)
    assert "undecodable png image" in caplog.text


# -- CLI ------------------------------------------------------------------------------------
def test_cli_info(tmp_path, ouster_bag):
    from typer.testing import CliRunner

    from mapweave.cli import app

    write_full_bag(tmp_path / "bag", "mcap", np.random.default_rng(2))
    runner = CliRunner()
    res = runner.invoke(app, ["info", str(tmp_path / "bag")], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "/lidar/points" in res.output and "sensor_msgs/msg/PointCloud2" in res.output
    assert "tf_static: cam -> lidar" in res.output
    res = runner.invoke(app, ["info", str(ouster_bag)], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "/os_node0/lidar_packets" in res.output and "ouster_ros/msg/PacketMsg" in res.output


def test_compressed_twin_of_a_raw_image_topic_is_not_ambiguous(tmp_path):
    rgb = np.random.default_rng(10).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    with Ros2BagWriter(tmp_path / "bag") as bag:
        bag.add_camera_info("/cam/camera_info", 1.0, camera())
        bag.add_image("/cam/image_raw", CameraFrame(1.0, rgb, frame_id="cam"))
        bag.add_compressed_image("/cam/image_raw/compressed", CameraFrame(1.0, rgb), "jpeg")
    with RosbagReader(tmp_path / "bag") as r:
        assert r.topic("camera") == "/cam/image_raw"
        assert r.camera_info_topic() == "/cam/camera_info"
        (frame,) = list(r.frames())
    np.testing.assert_array_equal(frame.image, rgb)
    assert frame.camera.T_cam_lidar is None  # no tf_static, no LiDAR


SIZES = {"i1": 1, "u1": 1, "i2": 2, "u2": 2, "i4": 4, "u4": 4, "f4": 4, "f8": 8}


@st.composite
def cloud_layouts(draw):
    """Random PointCloud2 layouts: field order, types, gaps, endianness, organised shape."""
    names = ["x", "y", "z"] + draw(
        st.lists(st.sampled_from(["intensity", "ring", "ambient"]), unique=True, max_size=3)
    )
    names = draw(st.permutations(names))
    types = {n: draw(st.sampled_from(["f4", "f8"] if n in "xyz" else list(SIZES))) for n in names}
    layout, off = [], 0
    for n in names:
        off += draw(st.integers(0, 3))
        layout.append((n, off, types[n]))
        off += SIZES[types[n]]
    step = off + draw(st.integers(0, 5))
    h, w = draw(st.integers(1, 3)), draw(st.integers(1, 5))
    coord = st.floats(-1e4, 1e4, allow_nan=False, width=32)
    cols = {
        n: draw(
            st.lists(coord if n in "xyz" else st.integers(0, 100), min_size=h * w, max_size=h * w)
        )
        for n in names
    }
    return layout, cols, step, h, w, draw(st.integers(0, 7)), draw(st.booleans())


@settings(max_examples=40, deadline=None)
@given(cloud_layouts())
def test_any_layout_decodes_to_the_packed_values(case):
    layout, cols, step, h, w, row_pad, big = case
    msg = pack_cloud(
        layout,
        cols,
        EPOCH * 10**9,
        point_step=step,
        width=w,
        height=h,
        row_pad=row_pad,
        bigendian=big,
    )
    scan = scan_from_cloud(msg, "/p")
    np.testing.assert_array_equal(
        scan.points, np.array([cols["x"], cols["y"], cols["z"]], np.float32).T
    )
    if "intensity" in cols:
        np.testing.assert_array_equal(scan.intensity, cols["intensity"])
    if "ring" in cols:
        np.testing.assert_array_equal(scan.ring, cols["ring"])


def test_info_notes_header_stamps_on_another_clock(tmp_path):
    layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")]
    cloud = pack_cloud(
        layout, {"x": [1.0], "y": [2.0], "z": [3.0]}, 100 * 10**9, point_step=12, width=1
    )  # sensor clock: 100 s after boot
    write_ros2_raw(tmp_path / "bag", [("/p", "sensor_msgs/msg/PointCloud2", EPOCH * 10**9, cloud)])
    with RosbagReader(tmp_path / "bag") as r:
        (stream,) = r.info().streams
        (scan,) = list(r.scans())
    assert "another clock" in stream.note
    assert scan.stamp == 100.0


def test_imu_batches_hold_the_samples_between_scans(tmp_path):
    write_full_bag(tmp_path / "bag", "mcap", np.random.default_rng(11))
    with RosbagReader(tmp_path / "bag") as r:
        out = list(r.messages(("lidar", "imu")))
    kinds = [type(m).__name__ for m in out]
    assert kinds == ["Scan", "ImuBatch"] * 4
    for scan, batch in zip(out[::2], out[1::2], strict=True):
        assert len(batch) == 10  # 80 Hz IMU, 8 Hz scans
        assert scan.stamp <= batch.stamps.min() and batch.stamps.max() < scan.stamp + 0.125


def _png_header(width: int, height: int) -> bytes:
    """A PNG holding only its signature and IHDR chunk: Pillow reads the size from it."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


def test_compressed_image_above_the_pixel_limit_is_skipped_before_decoding(tmp_path, caplog):
    """A 20000 x 20000 PNG is a few bytes in a bag and gigabytes decoded: skipped from its
    header, with its size and the limit in the warning."""
    ok, png = cv2.imencode(".png", np.full((4, 4, 3), 7, np.uint8))
    _compressed_png_bag(
        tmp_path / "bag", [np.frombuffer(_png_header(20000, 20000), np.uint8), png.ravel()]
    )
    with caplog.at_level(logging.WARNING), RosbagReader(tmp_path / "bag") as r:
        frames = list(r.frames())
    assert len(frames) == 1 and frames[0].image.shape == (4, 4, 3)
    assert "20000x20000 image" in caplog.text and "50-megapixel limit" in caplog.text
