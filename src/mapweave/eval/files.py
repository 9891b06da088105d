"""Reading evaluation inputs: marker files, measured pair distances, label files.

Thin readers kept apart from the metric code (which takes arrays). Every error names the file
and the field.

* markers JSON (the simulator's ``markers.json``, or a user's named rough positions)::

      {"format_version": 1,
       "markers": [{"name": "M1", "position": [x, y, z]}, ...],
       "pairs": [["M1", "M2"], ...]}            # optional: the pairs to evaluate

* measured distances CSV (a real site, laser rangefinder)::

      name_a,name_b,distance_m
      M1,M2,5.56
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.kitti import read_label_words, require_finite
from mapweave.io.textfile import read_text
from mapweave.io.versions import check_format_version, read_json

#: The newest markers-file version this reader knows (the simulator writes it).
MARKERS_FORMAT_VERSION = 1


def read_markers_json(
    path: str | Path,
) -> tuple[dict[str, np.ndarray], list[tuple[str, str]] | None]:
    """Named marker positions and the optional list of pairs."""
    path = Path(path)
    doc = read_json(path, what="markers file")
    if not isinstance(doc, dict) or not isinstance(doc.get("markers"), list):
        raise InputError('expected an object with a "markers" list', path=path, field="markers")
    if "format_version" in doc:  # a hand-written file may leave it out: read as the current one
        check_format_version(
            doc["format_version"], MARKERS_FORMAT_VERSION, path=path, what="markers file"
        )
    out: dict[str, np.ndarray] = {}
    for k, m in enumerate(doc["markers"]):
        try:
            name = str(m["name"])
            pos = np.asarray(m["position"], dtype=np.float64).reshape(3)
        except (KeyError, TypeError, ValueError):
            raise InputError(
                'each marker needs "name" and a 3-element "position"',
                path=path,
                field=f"markers[{k}]",
            ) from None
        if not np.isfinite(pos).all():
            raise InputError(
                f"marker {name!r} position {pos.tolist()} is not finite",
                path=path,
                field=f"markers[{k}].position",
            )
        if name in out:
            raise InputError(f"marker name {name!r} appears twice", path=path, field="markers")
        out[name] = pos
    pairs = doc.get("pairs")
    if pairs is not None:
        try:
            pairs = [(str(a), str(b)) for a, b in pairs]
        except (TypeError, ValueError):
            raise InputError(
                "pairs must be a list of [name_a, name_b]", path=path, field="pairs"
            ) from None
    return out, pairs


def read_pair_distances_csv(path: str | Path) -> dict[tuple[str, str], float]:
    """Measured true distances {(name_a, name_b): metres} from a name_a,name_b,distance_m CSV."""
    path = Path(path)
    text = read_text(path, what="distances CSV file")
    reader = csv.DictReader(line for line in text.splitlines() if line.strip())
    need = {"name_a", "name_b", "distance_m"}
    if reader.fieldnames is None or not need <= {f.strip() for f in reader.fieldnames}:
        raise InputError(
            f"expected a header with {', '.join(sorted(need))}, got {reader.fieldnames}",
            path=path,
            field="header",
        )
    out = {}
    for line, row in enumerate(reader, start=2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k}
        try:
            d = float(row["distance_m"])
        except ValueError:
            raise InputError(
                f"line {line}: distance_m {row['distance_m']!r} is not a number",
                path=path,
                field="distance_m",
            ) from None
        if not np.isfinite(d) or d <= 0:
            raise InputError(
                f"line {line}: distance_m must be positive, got {d}", path=path, field="distance_m"
            )
        out[(row["name_a"], row["name_b"])] = d
    if not out:
        raise InputError("no distances in the file", path=path)
    return out


def read_label_file(path: str | Path, *, semantic_only: bool = True) -> np.ndarray:
    """Per-point labels: SemanticKITTI ``.label`` (uint32), ``.npy``, or text (one id a line)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("no such label file", path=path)
    if path.stat().st_size == 0:
        raise InputError("the label file is empty", path=path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".label":
            words = read_label_words(path)
            arr = (words & 0xFFFF) if semantic_only else words
        elif suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        else:
            arr = np.loadtxt(path, dtype=np.int64, ndmin=1)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read labels ({e})", path=path) from None
    arr = np.asarray(arr).reshape(-1)
    if len(arr) == 0:
        raise InputError("the label file holds no labels", path=path)
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"labels must be integers, got {arr.dtype}", path=path)
    return arr.astype(np.int64)


INTENSITY_FIELDS = ("intensity", "remission", "reflectivity", "scalar_intensity", "i")
LABEL_FIELDS = ("label", "class", "semantic", "scalar_label")


def read_cloud(path: str | Path) -> dict[str, np.ndarray]:
    """A PLY/PCD/NPZ cloud as {"points": (N, 3) float64, <other fields>: (N,)}.

    Intensity and label fields, under any of their usual names, are also given as
    ``"intensity"`` and ``"label"``. An ``.npz`` must hold ``points`` (N, 3) and may hold more.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("no such point-cloud file", path=path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        from mapweave.io.ply import read_ply

        fields = read_ply(path)
    elif suffix == ".pcd":
        from mapweave.io.pcd import read_pcd

        fields = read_pcd(path)
    elif suffix == ".npz":
        from mapweave.io.npzfile import load_npz

        fields = load_npz(path, dtypes={"points": "number"}, what="point-cloud file")
        if "points" in fields:
            pts = np.asarray(fields.pop("points"), dtype=np.float64).reshape(-1, 3)
            fields.update(x=pts[:, 0], y=pts[:, 1], z=pts[:, 2])
    else:
        raise InputError("expected a .ply, .pcd or .npz point cloud", path=path)
    if not {"x", "y", "z"} <= set(fields):
        need = "a 'points' (N, 3) array or x, y, z" if suffix == ".npz" else "x, y, z fields"
        raise InputError(
            f"needs {need}, has {', '.join(fields) or 'nothing'}", path=path, field="points"
        )
    out = {
        "points": np.stack([np.asarray(fields[k], np.float64).reshape(-1) for k in "xyz"], axis=1)
    }
    require_finite(out["points"], path=path, field="x, y, z", what="points")
    for k, v in fields.items():
        if k not in ("x", "y", "z"):
            a = np.asarray(v)
            out[k] = a.reshape(-1) if a.ndim > 1 and a.shape[1] == 1 else a
    for alias, names in (("intensity", INTENSITY_FIELDS), ("label", LABEL_FIELDS)):
        for n in names:
            if n in out and alias not in out:
                out[alias] = out[n]
    if "intensity" in out and out["intensity"].dtype.kind == "f":
        require_finite(out["intensity"], path=path, field="intensity", what="intensities")
    return out
