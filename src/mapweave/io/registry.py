"""The explicit registry of input formats.

Each entry names a format, a cheap detection function (names and magic bytes only) and the
module and class that read it. ``open_input`` tries entries in order; the first whose detector
accepts the path wins. New formats are added here, nowhere else.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mapweave.errors import InputError


def _has_bins(folder: Path) -> bool:
    return folder.is_dir() and any(folder.glob("*.bin"))


def is_kitti_object(p: Path) -> bool:
    """A KITTI object/raw frame folder: velodyne/, image_2/ and calib/ side by side."""
    return (
        p.is_dir()
        and _has_bins(p / "velodyne")
        and (p / "calib").is_dir()
        and (p / "image_2").is_dir()
    )


def is_kitti_sequence(p: Path) -> bool:
    """A KITTI odometry / SemanticKITTI sequence: velodyne/*.bin (labels/, poses, calib, times).

    Checked after :func:`is_kitti_object`, so a folder with image_2/ and calib/ is an object set.
    """
    return p.is_dir() and _has_bins(p / "velodyne")


POINT_SUFFIXES = (".pcd", ".ply")


def is_point_files(p: Path) -> bool:
    """A single PCD/PLY file, or a folder holding them."""
    if p.is_file():
        return p.suffix.lower() in POINT_SUFFIXES
    return p.is_dir() and any(f.suffix.lower() in POINT_SUFFIXES for f in p.iterdir())


def _magic(p: Path, n: int) -> bytes:
    try:
        with p.open("rb") as f:
            return f.read(n)
    except OSError:
        return b""


def is_ros1_bag(p: Path) -> bool:
    return p.is_file() and _magic(p, 13) == b"#ROSBAG V2.0\n"


def is_ros2_bag(p: Path) -> bool:
    """A rosbag2 folder (metadata.yaml + .db3/.mcap files) or a bare .mcap / .db3 file."""
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.is_file() and (_magic(p, 8)[:5] == b"\x89MCAP" or p.suffix == ".db3")


@dataclass(frozen=True)
class ReaderEntry:
    kind: str
    detect: Callable[[Path], bool]
    module: str
    cls: str
    description: str

    def load(self) -> type:
        return getattr(importlib.import_module(self.module), self.cls)


READERS: tuple[ReaderEntry, ...] = (
    ReaderEntry("ros1-bag", is_ros1_bag, "mapweave.io.rosbag", "RosbagReader", "ROS 1 bag (.bag)"),
    ReaderEntry(
        "ros2-bag",
        is_ros2_bag,
        "mapweave.io.rosbag",
        "RosbagReader",
        "ROS 2 bag folder (sqlite3 or mcap storage) or a .mcap file",
    ),
    ReaderEntry(
        "kitti-object",
        is_kitti_object,
        "mapweave.io.kitti",
        "KittiObjectReader",
        "KITTI object/raw frames: velodyne/, image_2/, calib/ (label_2/)",
    ),
    ReaderEntry(
        "kitti-sequence",
        is_kitti_sequence,
        "mapweave.io.kitti",
        "KittiSequenceReader",
        "KITTI odometry / SemanticKITTI sequence: velodyne/, labels/, poses.txt, calib.txt",
    ),
    ReaderEntry(
        "point-files",
        is_point_files,
        "mapweave.io.pointfiles",
        "PointFileReader",
        "a PCD/PLY file or a folder of them (optional poses file)",
    ),
)


def detect(path: str | Path) -> ReaderEntry:
    """The registry entry for ``path``, or an InputError listing what is understood."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", path=p)
    for entry in READERS:
        if entry.detect(p):
            return entry
    known = "; ".join(f"{e.kind}: {e.description}" for e in READERS)
    raise InputError(f"unrecognised input (understood: {known})", path=p)


def open_input(path: str | Path, **options):
    """Open ``path`` with the reader its format needs; ``options`` go to the reader."""
    entry = detect(path)
    return entry.load()(path, **options)
