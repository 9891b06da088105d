"""Two global maps compared cell by cell: does the live server's map equal an offline fuse?

:func:`compare_global_maps` reads two ``global_map.npz`` files (:class:`GlobalMap` format) and
matches their voxels by lattice cell: the share of the union's cells both hold, the share of
common cells whose labels agree, and the largest class-probability difference (to compare with
the map messages' quantisation step, :data:`mapweave.fusion.messages.PROB_STEP`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapweave.fusion.lattice import cell_index, encode
from mapweave.io.npzfile import load_npz


def compare_global_maps(a: str | Path, b: str | Path, voxel: float) -> dict:
    """Cell-by-cell agreement of the global maps in run folders (or npz files) ``a`` and
    ``b`` on the lattice of ``voxel`` metres."""
    da, db = (_arrays(p) for p in (a, b))
    ka = encode(cell_index(da["centers"], voxel))
    kb = encode(cell_index(db["centers"], voxel))
    common, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    union = len(np.union1d(ka, kb))
    pa, pb = da["class_probs"][ia], db["class_probs"][ib]
    agree = pa.argmax(axis=1) == pb.argmax(axis=1) if len(common) else np.zeros(0, bool)
    return {
        "voxels_a": int(len(ka)),
        "voxels_b": int(len(kb)),
        "common_share": float(len(common) / union) if union else 1.0,
        "label_agreement": float(agree.mean()) if len(agree) else 1.0,
        "max_prob_diff": float(np.abs(pa - pb).max()) if len(common) else 0.0,
        "max_occupancy_diff": (
            float(np.abs(da["occupancy"][ia] - db["occupancy"][ib]).max()) if len(common) else 0.0
        ),
    }


def _arrays(p: str | Path) -> dict:
    p = Path(p)
    f = p / "global_map.npz" if p.is_dir() else p
    return load_npz(f, required=("centers", "occupancy", "class_probs"), what="global map")
