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

Class ids are the session label set's ids, or, with ``to_raw`` (a label set's inverse map,
:meth:`mapweave.labels.LabelSet.to_raw` of ``semantickitti``), its training ids written back
as raw ids: a point whose class is the one its original raw id (``raw_labels``) maps to keeps
that raw id and its instance id exactly; any other point gets the class's canonical raw id
(the smallest non-``moving-`` raw id mapping to it: car -> 10) and instance 0.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv
from mapweave.io.atomic import atomic_dir, atomic_open, atomic_write_text
from mapweave.io.outputs import DATASET

FORMAT = "mapweave.semantickitti_export"
FORMAT_VERSION = 1

#: ``to_raw(ids, original_raw_or_None) -> raw ids``: a label set's inverse map (labels are
#: above io in the layers, so the writer takes the function, not the set).
ToRaw = Callable[[np.ndarray, np.ndarray | None], np.ndarray]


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
    to_raw: ToRaw | None = None,
    raw_labels: list[np.ndarray] | None = None,
) -> Path:
    """Writes the dataset folder atomically; returns its path (``instances``: upper 16 bits;
    ``to_raw``/``raw_labels``: training ids written back as raw ids, see the module)."""
    n = len(points)
    if to_raw is not None:
        labels, instances = _raw_ids(to_raw, labels, raw_labels, instances)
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


def _raw_ids(to_raw: ToRaw, labels, raw_labels, instances):
    """(raw ids, instance ids) per frame of label-set ``labels``; see the module docstring."""
    out_lab, out_inst = [], []
    for i, lab in enumerate(labels):
        lab = np.asarray(lab).reshape(-1)
        orig = None if raw_labels is None else np.asarray(raw_labels[i]).reshape(-1)
        if orig is not None and len(orig) != len(lab):
            raise InputError(
                f"frame {i}: {len(orig)} original raw ids for {len(lab)} labels", field="labels"
            )
        raw = np.asarray(to_raw(lab, orig), np.int64)
        inst = np.zeros(len(lab), np.int64)
        if orig is not None and instances is not None:
            kept = raw == orig  # unchanged class: the original raw id, so its instance too
            inst[kept] = np.asarray(instances[i], np.int64).reshape(-1)[kept]
        out_lab.append(raw)
        out_inst.append(inst)
    return out_lab, out_inst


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
