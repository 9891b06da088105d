"""SemanticKITTI-layout dataset writer: the app's dataset export, the simulator's training scans.

Layout (read back by :class:`mapweave.io.kitti.KittiSequenceReader`)::

    OUT/velodyne/NNNNNN.bin   float32 x y z remission per point, LiDAR frame
    OUT/labels/NNNNNN.label   uint32 per point: class id in the lower 16 bits, instance id
                              (the input's, else 0) in the upper 16; unlabelled points get
                              ``unlabelled_id``
    OUT/poses.txt             3x4 row-major poses of camera 0 (KITTI convention):
                              ``P_i = Tr @ inv(T_0) @ T_i @ inv(Tr)`` with ``T_i`` the
                              corrected ``T_world_lidar`` — the first pose is the identity
    OUT/calib.txt             P0..P3 (identity intrinsics placeholder ``[I|0]``) and Tr
                              (LiDAR -> camera 0; identity unless ``T_cam_lidar`` is given, so
                              then camera 0 = LiDAR frame)
    OUT/times.txt             seconds since the first frame
    OUT/mapweave_export.json  format ``mapweave.semantickitti_export``, version, label set

Class ids are the session label set's ids (SemanticKITTI's raw ids for ``semantickitti``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv
from mapweave.io.atomic import atomic_dir, atomic_open, atomic_write_text
from mapweave.io.outputs import DATASET

FORMAT = "mapweave.semantickitti_export"
FORMAT_VERSION = 1


def _rows(mats: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.9e}" for v in M[:3, :4].reshape(-1)) + "\n" for M in mats)


def export_semantickitti(
    out: str | Path,
    points: list[np.ndarray],
    intensity: list[np.ndarray],
    poses: np.ndarray,
    labels: list[np.ndarray],
    stamps: np.ndarray,
    *,
    T_cam_lidar: np.ndarray | None = None,
    unlabelled_id: int = 0,
    labelset: str | None = None,
    overwrite: bool = False,
    instances: list[np.ndarray] | None = None,
) -> Path:
    """Writes the dataset folder atomically; returns its path (``instances``: upper 16 bits)."""
    n = len(points)
    if not (len(intensity) == len(poses) == len(labels) == len(stamps) == n):
        raise InputError(
            "export: points, intensity, poses, labels and stamps differ in length", field="frames"
        )
    Tr = np.eye(4) if T_cam_lidar is None else np.asarray(T_cam_lidar, float)
    rel = inv(poses[0]) @ np.asarray(poses, float)
    P_cam = Tr @ rel @ inv(Tr)
    with atomic_dir(Path(out), kind=DATASET, overwrite=overwrite) as tmp:
        for i in range(n):
            inst = None if instances is None else instances[i]
            _write_scan(tmp, i, points[i], intensity[i], labels[i], unlabelled_id, inst)
        atomic_write_text(tmp / "poses.txt", _rows(P_cam))
        atomic_write_text(tmp / "calib.txt", _calib_text(Tr))
        t = np.asarray(stamps, float) - float(stamps[0])
        atomic_write_text(tmp / "times.txt", "".join(f"{v:.6e}\n" for v in t))
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "frames": n,
            "labelset": labelset,
            "unlabelled_id": unlabelled_id,
            "stamp0": float(stamps[0]),
            "T_world_first_lidar": np.asarray(poses[0]).tolist(),
        }
        atomic_write_text(tmp / "mapweave_export.json", json.dumps(meta, indent=1))
    return Path(out)


def _write_scan(folder: Path, i: int, pts, inten, lab, unlabelled_id: int, inst=None) -> None:
    pts = np.asarray(pts, np.float32).reshape(-1, 3)
    lab = np.asarray(lab).reshape(-1)
    if len(lab) != len(pts):
        raise InputError(f"frame {i}: {len(lab)} labels for {len(pts)} points", field="labels")
    data = np.column_stack([pts, np.asarray(inten, np.float32).reshape(-1)]).astype("<f4")
    raw = np.where(lab < 0, unlabelled_id, lab).astype(np.int64)
    if raw.size and (raw.min() < 0 or raw.max() > 0xFFFF):
        raise InputError(f"frame {i}: class ids must fit in 16 bits", field="labels")
    if inst is not None:
        raw |= (np.asarray(inst, np.int64).reshape(-1) & 0xFFFF) << 16
    with atomic_open(folder / "velodyne" / f"{i:06d}.bin", "wb") as f:
        f.write(data.tobytes())
    with atomic_open(folder / "labels" / f"{i:06d}.label", "wb") as f:
        f.write(raw.astype("<u4").tobytes())


def _calib_text(Tr: np.ndarray) -> str:
    P = np.hstack([np.eye(3), np.zeros((3, 1))])
    lines = [f"P{k}: " + " ".join(f"{v:.9e}" for v in P.reshape(-1)) for k in range(4)]
    lines.append("Tr: " + " ".join(f"{v:.9e}" for v in Tr[:3, :4].reshape(-1)))
    return "\n".join(lines) + "\n"
