"""Cases of ``info`` and of the readers it shares: PCD folders and ROS 2 bags."""

from __future__ import annotations

import os

from bench.faults.case import Case
from bench.faults.kit import (
    SEQ,
    SESS,
    C,
    W,
    ascii_pcd,
    common_path_cases,
    manifest_edit,
    set_keyframe,
)
from bench.faults.steps import append, data, delete, mkdir, symlink, text, truncate, use


# -- info -----------------------------------------------------------------------------------------
def info_cases() -> list[Case]:
    cases = common_path_cases("info")
    cases += [
        C("info-empty-folder", "info {ws}/emptydir", mkdir("emptydir"), expect="emptydir"),
        C("info-good-sequence", "info {ws}/seq", SEQ, exit=0, expect="kitti"),
        C("info-good-session", "info {ws}/sess", SESS, exit=0, expect="seq"),
        C("info-good-session-json", "info {ws}/sess --json", SESS, exit=0),
        C(
            "info-truncated-scan",
            "info {ws}/seq",
            SEQ,
            append("seq/velodyne/000003.bin", b"\0\0\0"),
            exit=(0, 2),
            expect=("000003.bin", "truncated"),
            defect=21,
            note="info may report (exit 0) or refuse (exit 2); it must name the scan as truncated",
        ),
        C(
            "info-session-deleted-submap",
            "info {ws}/sess",
            SESS,
            delete("sess/submaps/000000.npz"),
            expect="000000.npz",
            defect=16,
        ),
        C(
            "info-session-deleted-keyframe",
            "info {ws}/sess",
            SESS,
            delete("sess/keyframes/000000.npz"),
            expect="000000.npz",
            defect=16,
        ),
        C(
            "info-session-path-escapes",
            "info {ws}/sess",
            SESS,
            manifest_edit(lambda d: set_keyframe(d, "cloud", "../../../../etc/passwd")),
            expect="etc/passwd",
            defect=16,
        ),
        C(
            "info-session-absolute-path",
            "info {ws}/sess",
            SESS,
            manifest_edit(lambda d: set_keyframe(d, "submap", "/etc/passwd")),
            expect="/etc/passwd",
            defect=16,
        ),
        C(
            "info-session-symlink-escapes",
            "info {ws}/sess",
            SESS,
            symlink("sess/submaps/000000.npz", "/etc/hostname"),
            expect="000000.npz",
            defect=16,
            note="a file the manifest names is a link leading out of the session",
        ),
        C(
            "info-session-manifest-not-json",
            "info {ws}/sess",
            SESS,
            text("sess/manifest.json", "{not json"),
            expect="manifest.json",
        ),
        C(
            "info-session-manifest-empty",
            "info {ws}/sess",
            SESS,
            text("sess/manifest.json", ""),
            expect="manifest.json",
        ),
        C(
            "info-session-manifest-list",
            "info {ws}/sess",
            SESS,
            text("sess/manifest.json", "[1, 2]"),
            expect="manifest.json",
        ),
        C(
            "info-session-future-version",
            "info {ws}/sess",
            SESS,
            manifest_edit(lambda d: d.update(format_version=99)),
            expect=("manifest.json", "99"),
            defect=18,
        ),
        C(
            "info-session-missing-counts",
            "info {ws}/sess",
            SESS,
            manifest_edit(lambda d: d.pop("counts")),
            expect="manifest.json",
        ),
        C(
            "info-session-keyframes-not-list",
            "info {ws}/sess",
            SESS,
            manifest_edit(lambda d: d.update(keyframes=7)),
            expect=("manifest.json", "keyframes"),
        ),
        C(
            "info-sequence-short-times",
            "info {ws}/seq",
            SEQ,
            text("seq/times.txt", "0.0\n0.1\n"),
            expect="times.txt",
        ),
        C(
            "info-sequence-bad-times",
            "info {ws}/seq",
            SEQ,
            text("seq/times.txt", "a\nb\nc\nd\ne\nf\n"),
            expect="times.txt",
        ),
        C(
            "info-sequence-no-scans",
            "info {ws}/seq",
            SEQ,
            delete("seq/velodyne"),
            mkdir("seq/velodyne"),
            expect="velodyne",
        ),
        C(
            "info-bag-not-a-bag",
            "info {ws}/x.bag",
            data("x.bag", b"#ROSBAG V2.0\n" + os.urandom(500)),
            expect="x.bag",
        ),
        C(
            "info-mcap-truncated",
            "info {ws}/x.mcap",
            data("x.mcap", b"\x89MCAP0\r\n" + os.urandom(200)),
            expect="x.mcap",
        ),
    ]
    return cases


# -- PCD folders ---------------------------------------------------------------------------------
def pcd_folder_cases() -> list[Case]:
    pcds = use("pcds")
    lying = ascii_pcd("x y z", "1 2 3\n", points=50)
    return [
        C("info-good-pcd-folder", "info {ws}/pcds", pcds, exit=0, expect="pcd"),
        C(
            "odometry-good-pcd-folder",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            exit=0,
            may_change=("t.tum",),
        ),
        C(
            "odometry-pcd-folder-truncated-scan",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            truncate("pcds/000002.pcd"),
            expect="000002.pcd",
        ),
        C(
            "odometry-pcd-folder-header-lies",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            text("pcds/000001.pcd", lying),
            expect="000001.pcd",
            note="the header promises 50 points, the body holds 1",
        ),
        C(
            "odometry-pcd-folder-garbage-scan",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            data("pcds/000001.pcd", os.urandom(2000)),
            expect="000001.pcd",
        ),
        C(
            "info-pcd-folder-with-other-files",
            "info {ws}/pcds",
            pcds,
            text("pcds/readme.txt", "scans from the garage\n"),
            exit=0,
            note="files that are not scans are left out",
        ),
    ]


# -- ROS 2 bags (the simulator's mcap: LiDAR, IMU, camera) ---------------------------------------
BAG = use("mission/uav0/bag")


def bag_cases() -> list[Case]:
    mcap, meta = "bag/bag.mcap", "bag/metadata.yaml"
    topics = [
        ("map", "lidar", f"map {W}/bag --out {W}/s --lidar-topic /nope"),
        ("odometry", "imu", f"odometry {W}/bag --out {W}/t.tum --imu-topic /nope"),
        ("map", "camera", f"map {W}/bag --out {W}/s --camera-topic /nope"),
        ("map", "camera_info", f"map {W}/bag --out {W}/s --camera-info-topic /nope"),
    ]
    cases = [
        C(
            f"{cmd}-bag-unknown-{t.replace('_', '-')}-topic",
            line,
            BAG,
            expect=("/nope", f"{t}_topic"),
        )
        for cmd, t, line in topics
    ]
    cases += [
        C("info-good-bag", "info {ws}/bag", BAG, exit=0, expect="/lidar/points"),
        C(
            "info-bag-cut-off",
            "info {ws}/bag",
            BAG,
            truncate(mcap),
            exit=(0, 2),
            expect="cut off",
            note="a bag cut short (no MCAP footer) is read up to the cut, said so, or refused",
        ),
        C("info-bag-without-mcap", "info {ws}/bag", BAG, delete(mcap), expect="bag"),
        C(
            "info-bag-metadata-garbage",
            "info {ws}/bag",
            BAG,
            text(meta, "rosbag2_bagfile_information: [\n"),
            expect="metadata.yaml",
        ),
        C(
            "map-bag-cut-off",
            "map {ws}/bag --out {ws}/s --no-perception",
            BAG,
            truncate(mcap),
            exit=(0, 2),
            may_change=("s",),
            expect="cut off",
            note="the scans before the cut are mapped with a warning that the rest is lost",
        ),
        C(
            "map-bag-interrupt",
            "map {ws}/bag --out {ws}/x",
            BAG,
            exit=130,
            expect="interrupted",
            interrupt_on="IMU not static",  # the first scan is in (printed then)
            interrupt=20.0,
            timeout=120,
            defect=2,
            note="the issue's reproduction: Ctrl-C during map of a bag",
        ),
    ]
    return cases
