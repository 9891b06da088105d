"""Prior maps for localization: labelled point clouds (PLY / PCD) into a :class:`MapGrid`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.localization.render import MapGrid

LABEL_FIELDS = ("label", "class", "semantic", "scalar_label", "labels")


def read_labelled_cloud(
    path: str | Path, *, need_labels: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) float64 and labels (M,) int64 of a PLY/PCD file.

    Labels come from the first field named label, class, semantic or scalar_label (SemanticKITTI
    packing, instance << 16 | label, is undone). Without such a field, an InputError when
    ``need_labels`` else all zeros.
    """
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
    lower = {k.lower(): k for k in fields}
    name = next((lower[n] for n in LABEL_FIELDS if n in lower), None)
    if name is None:
        if need_labels:
            raise InputError(
                f"no per-point label field ({'/'.join(LABEL_FIELDS)}); semantic "
                "localization needs a labelled map (or use --mode range)",
                path=path,
                field="label",
            )
        return pts, np.zeros(len(pts), dtype=np.int64)
    lab = np.asarray(fields[name])
    if not np.issubdtype(lab.dtype, np.integer):
        if not np.all(np.isfinite(lab)) or np.any(lab != np.round(lab)):
            raise InputError(
                f"labels must be integers, got {lab.dtype} values", path=path, field=name
            )
    lab = lab.astype(np.int64)
    if lab.min(initial=0) < 0:
        raise InputError("labels must be non-negative", path=path, field=name)
    if np.any(lab >> 16):
        lab = lab & 0xFFFF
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
