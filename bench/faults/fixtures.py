"""The fixtures: small real inputs (a KITTI sequence, its session and run, a simulated mission
with a ROS 2 bag, clouds, markers, images) built once per run by :func:`build_fixtures`."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Fixtures:
    """Small real inputs, built once per run in ``root`` (never modified by a case: workspaces
    get hard links, and every step that changes a file replaces it)."""

    root: Path

    def __getitem__(self, name: str) -> Path:
        return self.root / name


def _scene(rng, n: int = 6000):
    """A 30 x 12 m hall: floor, four walls, four boxes (world frame, metres)."""
    import numpy as np

    parts = [np.c_[rng.uniform([-5, -6], [25, 6], (n, 2)), np.zeros(n)]]
    for y in (-6.0, 6.0):
        g = rng.uniform([-5, 0], [25, 4], (n // 2, 2))
        parts.append(np.c_[g[:, 0], np.full(len(g), y), g[:, 1]])
    for x in (-5.0, 25.0):
        g = rng.uniform([-6, 0], [6, 4], (n // 4, 2))
        parts.append(np.c_[np.full(len(g), x), g])
    for cx, cy in ((3, 2), (8, -3), (13, 3), (18, -2)):
        parts.append(rng.uniform([cx - 0.5, cy - 0.5, 0], [cx + 0.5, cy + 0.5, 1.5], (n // 8, 3)))
    return np.concatenate(parts)


def write_sequence(seq: Path, scans: int = 6, step: float = 0.5, points: int = 6000) -> Path:
    """A KITTI/SemanticKITTI sequence of a LiDAR moving along x in :func:`_scene`: velodyne/,
    labels/ (raw id 40, road), times.txt, poses.txt (identity ``Tr``) and calib.txt."""
    import numpy as np

    rng = np.random.default_rng(0)
    world = _scene(rng, points)
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    poses = []
    for i in range(scans):
        t = np.array([i * step, 0.0, 1.0])
        p = world - t
        p = p[np.linalg.norm(p, axis=1) < 30] + rng.normal(0, 0.01, (1, 3))
        np.c_[p, rng.uniform(0, 1, len(p))].astype("<f4").tofile(seq / "velodyne" / f"{i:06d}.bin")
        np.full(len(p), 40, "<u4").tofile(seq / "labels" / f"{i:06d}.label")
        poses.append(" ".join(f"{v:.6f}" for v in np.c_[np.eye(3), t].ravel()))
    (seq / "poses.txt").write_text("\n".join(poses) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(scans)))
    (seq / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    return seq


def _tum_from_poses(seq: Path) -> str:
    """The sequence's poses.txt as TUM lines (the LiDAR frame: ``Tr`` is the identity)."""
    rows = []
    for k, line in enumerate(seq.joinpath("poses.txt").read_text().split("\n")):
        if line.strip():
            v = [float(x) for x in line.split()]
            rows.append(f"{0.1 * k:.6f} {v[3]} {v[7]} {v[11]} 0 0 0 1")
    return "\n".join(rows) + "\n"


def _huge_png(path: Path, side: int = 20000) -> None:
    """A valid all-black ``side`` x ``side`` greyscale PNG (about 0.6 MB on disk, 400 MB
    decoded), written as a stream so building it costs no memory."""
    import struct

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    z = zlib.compressobj(9)
    rows = (b"\x00" * (side + 1)) * 100
    body = b"".join(z.compress(rows) for _ in range(side // 100)) + z.flush()
    head = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", body) + chunk(b"IEND", b"")
    )


def _marker_cloud(fx: Path) -> None:
    """icloud.ply: a floor (intensity 20) with four bright tape markers (intensity 250) at
    known places; markers.json (format 1) and distances.csv name them."""
    import numpy as np

    from mapweave.io.ply import write_ply

    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(0, 10, (4000, 2)), np.zeros(4000)]
    centres = np.array([[1.0, 1, 0], [8, 1, 0], [8, 8, 0], [1, 8, 0]])
    tape = np.concatenate([c + rng.normal(0, 0.02, (40, 3)) for c in centres])
    pts = np.concatenate([floor, tape]).astype(np.float32)
    inten = np.r_[np.full(len(floor), 20.0), np.full(len(tape), 250.0)].astype(np.float32)
    write_ply(
        fx / "icloud.ply", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": inten}
    )
    names = ["M1", "M2", "M3", "M4"]
    doc = {
        "format_version": 1,
        "markers": [
            {"name": n, "position": c.tolist()} for n, c in zip(names, centres, strict=True)
        ],
        "pairs": [["M1", "M2"], ["M2", "M3"], ["M1", "M3"]],
    }
    (fx / "markers.json").write_text(json.dumps(doc, indent=1))
    (fx / "distances.csv").write_text("name_a,name_b,distance_m\nM1,M2,7.0\nM2,M3,7.0\n")


def _run_quietly(argv: list[str], cwd: Path | None = None) -> None:
    """``mapweave ARGV`` in-process for a fixture; its output only shown if it fails."""
    from mapweave.cli import main

    buf = io.StringIO()
    old = Path.cwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            code = main(argv)
    finally:
        os.chdir(old)
    if code != 0:
        raise RuntimeError(f"fixture `mapweave {' '.join(argv)}` exited {code}:\n{buf.getvalue()}")


def build_fixtures(root: Path) -> Fixtures:
    """Build every fixture in ``root`` (once: a stamp file marks a complete build). ~15 s."""
    root = Path(root)
    if (root / ".complete").is_file():
        return Fixtures(root)
    root.mkdir(parents=True, exist_ok=True)
    seq = write_sequence(root / "agent" / "seq")
    (root / "agent" / "gt_lidar.tum").write_text(_tum_from_poses(seq))  # simulator-style GT
    write_sequence(root / "longseq", scans=150, step=0.2, points=2500)
    _run_quietly(["map", str(seq), "--out", str(root / "sess"), "--no-perception"])
    _run_quietly(["fuse", str(root / "sess"), "--out", str(root / "run")])
    # a ROS 2 bag (mcap) with LiDAR, IMU, camera: one simulated agent, 4 s
    _run_quietly(["simulate", "--quick", "--agents", "1", "--out", str(root / "mission")])
    _clouds(root)
    _sequence_files(root, seq)
    _point_folder(seq, root / "pcds")
    _marker_cloud(root)
    _image(root / "img.png")
    _huge_png(root / "huge.png")
    (root / ".complete").write_text("ok\n")
    return Fixtures(root)


def _clouds(root: Path) -> None:
    """cloud.ply (the fused map.ply: label -1 = unlabelled), lmap.ply (all labelled), and the
    same points as cloud.npz and cloud.pcd (x, y, z only)."""
    import numpy as np

    from mapweave.eval.files import read_cloud
    from mapweave.io.pcd import write_pcd

    shutil.copyfile(root / "run" / "map.ply", root / "cloud.ply")
    _labelled_map(root / "cloud.ply", root / "lmap.ply")
    pts = read_cloud(root / "cloud.ply")["points"].astype(np.float32)
    np.savez(root / "cloud.npz", points=pts)
    write_pcd(root / "cloud.pcd", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]})


def _point_folder(seq: Path, out: Path, scans: int = 4) -> None:
    """A PCD folder (one binary .pcd a scan: x, y, z, intensity) of the sequence's scans."""
    import numpy as np

    from mapweave.io.pcd import write_pcd

    out.mkdir()
    for i in range(scans):
        a = np.fromfile(seq / "velodyne" / f"{i:06d}.bin", "<f4").reshape(-1, 4)
        fields = {"x": a[:, 0], "y": a[:, 1], "z": a[:, 2], "intensity": a[:, 3]}
        write_pcd(out / f"{i:06d}.pcd", fields)


def _sequence_files(root: Path, seq: Path) -> None:
    """Single files taken from the sequence and its session: two scans, trajectories (TUM,
    KITTI), label files and folders."""
    for k in (0, 1):
        shutil.copyfile(seq / "velodyne" / f"{k:06d}.bin", root / f"scan{k}.bin")
    shutil.copyfile(root / "sess" / "trajectory.tum", root / "est.tum")
    (root / "ref.tum").write_text(_tum_from_poses(seq))
    shutil.copyfile(seq / "poses.txt", root / "ref.kitti")
    for d in ("gtl", "predl"):
        shutil.copytree(seq / "labels", root / d)
    for name in ("gt.label", "pred.label"):
        shutil.copyfile(seq / "labels" / "000000.label", root / name)


def _labelled_map(src: Path, dst: Path) -> None:
    """The fused map with every voxel labelled (unlabelled -1 -> 0)."""
    import numpy as np

    from mapweave.io.ply import read_ply, write_ply

    f = read_ply(src)
    f["label"] = np.maximum(np.asarray(f["label"]), 0).astype(np.int32)
    write_ply(dst, f)


def _image(path: Path) -> None:
    import cv2
    import numpy as np

    img = np.full((96, 128, 3), 200, np.uint8)
    cv2.rectangle(img, (20, 20), (60, 70), (30, 30, 220), -1)
    cv2.imwrite(str(path), img)
