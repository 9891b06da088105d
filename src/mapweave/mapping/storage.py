"""Saving and loading voxel maps and submap collections as versioned ``.npz`` files.

One file holds one map or a whole collection: a ``format`` string, a ``format_version``, the
map parameters (JSON) and the arrays of :meth:`SemanticVoxelMap.state` (for a collection,
concatenated over submaps with per-submap counts, keyframe ids and anchor poses). Files are
written atomically and deflated at level 1 (:func:`mapweave.io.atomic.atomic_write_npz`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_npz
from mapweave.io.npzfile import load_npz, require_arrays
from mapweave.io.versions import check_format_version
from mapweave.mapping.submaps import SubmapCollection
from mapweave.mapping.voxel_map import SemanticVoxelMap

FORMAT_MAP = "mapweave.voxel_map"
FORMAT_SUBMAPS = "mapweave.submaps"
FORMAT_VERSION = 1
_STATE = ("keys", "log_odds", "sem_index", "sem_rows")
_COLLECTION = ("keyframe_ids", "anchors", "counts", "sem_counts", "scans")


def _meta(m: SemanticVoxelMap) -> str:
    return json.dumps(
        {"voxel_size": m.voxel_size, "num_classes": m.num_classes, "params": m.params}
    )


def save_map(path: str | Path, m: SemanticVoxelMap) -> None:
    """Write one map to ``path`` (.npz)."""
    atomic_write_npz(
        path,
        format=FORMAT_MAP,
        format_version=FORMAT_VERSION,
        meta=_meta(m),
        scans=m.scans,
        **m.state(),
    )


def save_submaps(path: str | Path, sc: SubmapCollection) -> None:
    """Write a submap collection to ``path`` (.npz)."""
    kfs = sorted(sc.submaps)
    states = [sc.submaps[k].state() for k in kfs]
    cat = {
        name: np.concatenate([s[name] for s in states])
        if states
        else np.zeros((0, sc.num_classes) if name == "sem_rows" else 0)
        for name in _STATE
    }
    atomic_write_npz(
        path,
        format=FORMAT_SUBMAPS,
        format_version=FORMAT_VERSION,
        meta=_meta(sc._template),
        keyframe_ids=np.array(kfs, dtype=np.int64),
        anchors=np.array([sc.anchors[k] for k in kfs]).reshape(-1, 4, 4),
        counts=np.array([len(s["keys"]) for s in states], dtype=np.int64),
        sem_counts=np.array([len(s["sem_rows"]) for s in states], dtype=np.int64),
        scans=np.array([sc.submaps[k].scans for k in kfs], dtype=np.int64),
        **cat,
    )


def _open(path: Path, expected: str) -> dict:
    """The arrays of a map file, checked for its format tag, version and state arrays."""
    what = "voxel map" if expected == FORMAT_MAP else "submap file"
    data = load_npz(path, what=what)
    fmt = str(data.get("format", ""))
    if fmt != expected:
        raise InputError(
            f"expected a {expected!r} file, found {fmt or 'no format tag'!r}",
            path=path,
            field="format",
        )
    check_format_version(data.get("format_version"), FORMAT_VERSION, path=path, what=what)
    require_arrays(data, ("meta", *_STATE), path=path, what=what)
    return data


def _read_meta(data: dict, path: Path) -> dict:
    """The JSON map parameters of a map file (InputError(field="meta") when corrupt)."""
    try:
        meta = json.loads(str(data["meta"]))
    except json.JSONDecodeError as e:
        raise InputError(f"corrupt map parameters ({e})", path=path, field="meta") from None
    if not isinstance(meta, dict):
        raise InputError("map parameters are not a JSON object", path=path, field="meta")
    return meta


def _new_map(meta: dict, path: Path) -> SemanticVoxelMap:
    try:
        return SemanticVoxelMap(meta["voxel_size"], meta["num_classes"], **meta["params"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"bad map parameters ({e})", path=path, field="meta") from None


def _fill(m: SemanticVoxelMap, data: dict, path: Path, k0=0, k1=None, s0=0, s1=None) -> None:
    try:
        m.load_state(
            data["keys"][k0:k1],
            data["log_odds"][k0:k1],
            data["sem_index"][k0:k1],
            data["sem_rows"][s0:s1],
        )
    except InputError as e:
        raise InputError(e.bare_message, path=path, field=e.field) from None


def load_map(path: str | Path) -> SemanticVoxelMap:
    """Read a map written by :func:`save_map`."""
    path = Path(path)
    data = _open(path, FORMAT_MAP)
    m = _new_map(_read_meta(data, path), path)
    _fill(m, data, path)
    m.scans = int(data.get("scans", 0))
    return m


def load_submaps(path: str | Path) -> SubmapCollection:
    """Read a collection written by :func:`save_submaps`."""
    path = Path(path)
    data = _open(path, FORMAT_SUBMAPS)
    require_arrays(data, _COLLECTION, path=path, what="submap file")
    meta = _read_meta(data, path)
    try:
        sc = SubmapCollection(
            voxel_size=meta["voxel_size"], num_classes=meta["num_classes"], **meta["params"]
        )
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"bad map parameters ({e})", path=path, field="meta") from None
    counts, sem_counts = data["counts"], data["sem_counts"]
    if len(counts) != len(data["keyframe_ids"]) or counts.sum() != len(data["keys"]):
        raise InputError("submap counts do not match the voxel arrays", path=path, field="counts")
    k0 = s0 = 0
    for i, kf in enumerate(data["keyframe_ids"]):
        m = sc.add(int(kf), data["anchors"][i])
        _fill(m, data, path, k0, k0 + counts[i], s0, s0 + sem_counts[i])
        m.scans = int(data["scans"][i])
        k0, s0 = k0 + counts[i], s0 + sem_counts[i]
    return sc
