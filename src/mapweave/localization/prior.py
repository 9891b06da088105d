"""Prior maps for localization: labelled point clouds (PLY / PCD) into a :class:`MapGrid`."""

from __future__ import annotations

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
