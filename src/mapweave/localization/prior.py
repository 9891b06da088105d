"""Prior maps for localization: labelled point clouds (PLY / PCD) or the map of a session folder
(``mapweave map``'s ``map.npz``) into a :class:`MapGrid`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.localization.render import MapGrid

LABEL_FIELDS = ("label", "class", "semantic", "scalar_label", "labels")
#: The label of a map point without class evidence (mapweave's fused map.ply writes it); such
#: a point is solid, and its label matches no observed class.
UNLABELLED = -1


def read_labelled_cloud(
    path: str | Path, *, need_labels: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) float64 and labels (M,) int64 of a PLY/PCD file.

    Labels come from the first field named label, class, semantic or scalar_label (SemanticKITTI
    packing, instance << 16 | label, is undone); :data:`UNLABELLED` (-1) marks a point without
    a class. Without such a field, an InputError when ``need_labels``; without ``need_labels``
    (range mode) the labels are all zeros, whatever the file holds. NaN/inf coordinates are
    refused (InputError naming the file).
    """
    from mapweave.io.kitti import require_finite
    from mapweave.io.pointfiles import read_point_file

    path = Path(path)
    if not path.is_file():
        raise InputError("no such prior-map file", path=path)
    fields = read_point_file(path)
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise InputError(
            f"prior map needs x, y, z fields (has {', '.join(fields)})", path=path, field="fields"
        )
    pts = np.stack([np.asarray(fields[c], np.float64).reshape(-1) for c in "xyz"], axis=1)
    require_finite(pts, path=path, field="x, y, z", what="map points")
    lower = {k.lower(): k for k in fields}
    name = next((lower[n] for n in LABEL_FIELDS if n in lower), None)
    if not need_labels:  # range mode: the labels are not compared, whatever they hold
        return pts, np.zeros(len(pts), dtype=np.int64)
    if name is None:
        raise InputError(
            f"no per-point label field ({'/'.join(LABEL_FIELDS)}); semantic "
            "localization needs a labelled map (or use --mode range)",
            path=path,
            field="label",
        )
    lab = np.asarray(fields[name])
    if not np.issubdtype(lab.dtype, np.integer):
        if not np.all(np.isfinite(lab)) or np.any(lab != np.round(lab)):
            raise InputError(
                f"labels must be integers, got {lab.dtype} values", path=path, field=name
            )
    lab = lab.astype(np.int64)
    if lab.min(initial=0) < UNLABELLED:
        raise InputError(
            f"labels must be class ids >= 0 or {UNLABELLED} (unlabelled), found {int(lab.min())}",
            path=path,
            field=name,
        )
    packed = lab >= 0
    if np.any(lab[packed] >> 16):
        lab[packed] &= 0xFFFF
    return pts, lab


@dataclass
class PriorMap:
    """A prior map's points (M, 3) float64 and labels (M,) int64 (:data:`UNLABELLED` = no
    class), the label set its labels are in (None when the file does not say: PLY / PCD), and
    ``session``: True for a session folder's map, whose frame is the mapping LiDAR's first
    pose (so its sensor height is 0 for a query LiDAR mounted as the mapping one)."""

    points: np.ndarray
    labels: np.ndarray
    labelset: str | None = None
    session: bool = False


def read_prior_map(path: str | Path, *, need_labels: bool = True) -> PriorMap:
    """A PLY/PCD file (:func:`read_labelled_cloud`; its label set from the ``summary.json``
    beside it when that is a run folder's, as ``mapweave fuse`` writes with ``map.ply``) or a
    session folder of ``mapweave map`` (its ``map.npz``: voxel centres with their most probable
    class, -1 for none; the label set from its ``manifest.json``)."""
    path = Path(path)
    if not path.is_dir():
        pts, lab = read_labelled_cloud(path, need_labels=need_labels)
        return PriorMap(pts, lab, _run_folder_labelset(path.parent / "summary.json"))
    from mapweave.io.kitti import require_finite
    from mapweave.io.npzfile import load_npz
    from mapweave.pipeline.session import read_manifest

    manifest = read_manifest(path)
    z = load_npz(
        path / "map.npz",
        required=("points", "label"),
        dtypes={"points": "float", "label": "int"},
        what="session map",
    )
    pts = np.asarray(z["points"], np.float64).reshape(-1, 3)
    require_finite(pts, path=path / "map.npz", field="points", what="map points")
    lab = np.asarray(z["label"], np.int64).reshape(-1)
    if len(lab) != len(pts):
        raise InputError(
            f"{len(lab)} labels for {len(pts)} points", path=path / "map.npz", field="label"
        )
    if need_labels and not np.any(lab >= 0):
        raise InputError(
            "the session's map has no labelled voxel (mapped without semantics?); semantic "
            "localization needs a labelled map (or use --mode range)",
            path=path / "map.npz",
            field="label",
        )
    if not need_labels:
        lab = np.zeros(len(pts), np.int64)
    return PriorMap(pts, lab, manifest.get("labelset"), session=True)


def prior_grid(
    points: np.ndarray,
    labels: np.ndarray,
    cfg=None,
    *,
    cell: float | None = None,
    dz: float | None = None,
) -> MapGrid:
    """The MCL grid of a prior map, sizes from a ``LocalizationConfig`` or the arguments."""
    c = getattr(cfg, "localization", cfg)
    cell = cell or (c.grid_cell if c is not None else 0.25)
    dz = dz or (c.grid_dz if c is not None else 0.1)
    return MapGrid.from_points(points, labels, cell=cell, dz=dz)


def _run_folder_labelset(summary: Path) -> str | None:
    """The ``labelset`` of a run folder's ``summary.json`` (docs/run_folder.md), None when there
    is none or it cannot be read (a map file does not need one)."""
    import json

    if not summary.is_file():
        return None
    try:
        doc = json.loads(summary.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    name = doc.get("labelset") if isinstance(doc, dict) else None
    return name if isinstance(name, str) and name else None
