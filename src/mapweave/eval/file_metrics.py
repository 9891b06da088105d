"""The metrics of ``mapweave eval`` computed from files: read, evaluate, lay out as a table.

Each function reads its inputs (trajectories, clouds, label files, marker files), calls one
metric of this package and returns a :class:`MetricTable`: the JSON data (``--json``) and the
rows the command prints. Nothing here prints; InputErrors raised by a metric about data without
a file name get the file's name (:func:`about`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.eval.files import (
    read_cloud,
    read_label_file,
    read_markers_json,
    read_pair_distances_csv,
)
from mapweave.eval.trajectory import Alignment, DeltaUnit, PoseRelation
from mapweave.types import Trajectory

#: ``--relation`` names -> :class:`~mapweave.eval.trajectory.PoseRelation` members
RELATIONS = {
    "trans": "translation_part",
    "angle_deg": "rotation_angle_deg",
    "angle_rad": "rotation_angle_rad",
    "rot": "rotation_part",
    "full": "full_transformation",
    "point_distance": "point_distance",
}


@dataclass
class MetricTable:
    """A metric's result as ``mapweave eval`` shows it: ``data`` for ``--json``; a ``title``,
    key-value ``rows`` and/or a ``table`` (column names, body rows) of formatted strings."""

    data: dict
    title: str
    rows: list[tuple[str, str]] | None = None
    table: tuple[list[str], list[list[str]]] | None = None


@contextlib.contextmanager
def about(path: Path) -> Iterator[None]:
    """Library InputErrors raised inside name ``path`` (the file whose data they are about)."""
    try:
        yield
    except InputError as e:
        if e.path is not None:
            raise
        raise InputError(e.bare_message, path=path, field=e.field) from None


def read_trajectory_pair(ref: Path, est: Path, fmt: str | None) -> tuple[Trajectory, Trajectory]:
    """The reference and estimated trajectories (TUM or KITTI; ``fmt`` None: detected)."""
    from mapweave.io.trajectory import read_trajectory

    return read_trajectory(ref, fmt), read_trajectory(est, fmt)


def stats_rows(res) -> list[tuple[str, str]]:
    """Key-value rows of an ATE/RPE result: statistics (with unit), count, alignment."""
    unit = f" {res.unit}" if res.unit else ""
    rows = [
        (k, f"{getattr(res.stats, k):.6f}{unit}")
        for k in ("rmse", "mean", "median", "std", "min", "max")
    ]
    rows += [
        ("sse", f"{res.stats.sse:.6f}"),
        ("compared", str(res.stats.count)),
        ("alignment", res.alignment.value),
    ]
    if res.alignment.value == "sim3":
        rows.append(("scale", f"{res.scale:.6f}"))
    return rows


def ate_of_files(
    ref: Path,
    est: Path,
    fmt: str | None,
    *,
    relation: str,
    align: str,
    max_diff: float,
    offset: float,
) -> MetricTable:
    """Absolute trajectory error (evo's APE) after timestamp association and alignment;
    ``relation`` a key of :data:`RELATIONS`, ``align`` an :class:`Alignment` value."""
    from mapweave.eval.trajectory import ate

    r, e = read_trajectory_pair(ref, est, fmt)
    res = ate(
        r,
        e,
        relation=PoseRelation[RELATIONS[relation]],
        align=Alignment(align),
        max_diff=max_diff,
        offset=offset,
    )
    return MetricTable(res.to_dict(), f"ATE ({res.relation.value})", stats_rows(res))


def rpe_of_files(
    ref: Path,
    est: Path,
    fmt: str | None,
    *,
    delta: float,
    unit: str,
    all_pairs: bool,
    relation: str,
    align: str,
    max_diff: float,
    offset: float,
) -> MetricTable:
    """Relative pose error over pairs ``delta`` frames or metres (``unit``) apart."""
    from mapweave.eval.trajectory import rpe

    if unit not in ("frames", "m"):
        raise InputError(f"--unit must be frames or m, got {unit!r}", field="unit")
    r, e = read_trajectory_pair(ref, est, fmt)
    res = rpe(
        r,
        e,
        delta=delta,
        delta_unit=DeltaUnit(unit),
        all_pairs=all_pairs,
        relation=PoseRelation[RELATIONS[relation]],
        align=Alignment(align),
        max_diff=max_diff,
        offset=offset,
    )
    data = {**res.to_dict(), "delta": delta, "delta_unit": unit}
    title = f"RPE ({res.relation.value}, delta {delta:g} {unit})"
    return MetricTable(data, title, stats_rows(res))


def markers_of_cloud(
    cloud: Path,
    markers: Path | None,
    distances: Path | None,
    *,
    threshold: float,
    cluster_radius: float,
    min_points: int,
    max_distance: float,
    align: bool,
) -> MetricTable:
    """Marker pair distances in the map vs truth: paper 000's absolute/relative error table.

    ``markers``: markers.json naming the markers (known or rough positions); ``distances``: a
    CSV of measured true pair distances (default: from the known positions)."""
    from mapweave.eval import markers as mk

    if markers is None:
        raise InputError("--markers is needed to name the detected markers", field="markers")
    fields = read_cloud(cloud)
    if "intensity" not in fields:
        raise InputError("the cloud has no intensity field", path=cloud, field="intensity")
    known, pairs = read_markers_json(markers)
    with about(cloud):
        det = mk.detect_markers(
            fields["points"],
            fields["intensity"],
            threshold=threshold,
            cluster_radius=cluster_radius,
            min_points=min_points,
        )
    match = mk.match_markers(det.centroids, known, max_distance=max_distance, align=align)
    truth = (
        read_pair_distances_csv(distances)
        if distances is not None
        else mk.truth_from_positions(known, pairs)
    )
    rows = mk.pair_errors(match.as_dict(), truth)
    summary = mk.summarize(rows)
    data = {
        "detected": len(det),
        "matched": len(match.names),
        "unmatched": match.unmatched,
        "pairs": [r.as_dict() for r in rows],
        "summary": summary,
    }
    body = [
        [
            f"{r.a}-{r.b}",
            f"{r.truth:.3f}",
            f"{r.measured:.3f}",
            f"{r.signed:+.3f}",
            f"{r.absolute:.3f}",
            f"{r.relative:.2f}",
        ]
        for r in rows
    ]
    head = [("detected markers", str(len(det))), ("matched", str(len(match.names)))]
    head += [(k, f"{v:.4f}" if isinstance(v, float) else str(v)) for k, v in summary.items()]
    cols = ["pair", "truth (m)", "map (m)", "signed (m)", "abs error (m)", "rel error (%)"]
    return MetricTable(data, "Marker distances", head, (cols, body))


def map_quality_of_cloud(
    cloud: Path, voxels: str, *, radius: float | None, solitary: str
) -> MetricTable:
    """Mean Map Entropy and Mean Plane Variance (paper 003, Table 3) of a cloud, raw
    (``voxels`` "none") or at each of the comma-separated voxel sizes in ``voxels``."""
    from mapweave.eval.map_quality import map_quality, map_quality_table

    pts = read_cloud(cloud)["points"]
    if voxels.strip().lower() == "none":
        sizes = None
    else:
        try:
            sizes = [float(v) for v in voxels.split(",") if v.strip()]
        except ValueError:
            raise InputError(f"--voxels must be numbers, got {voxels!r}", field="voxels") from None
    with about(cloud):
        results = (
            [map_quality(pts, radius=radius or 0.3, solitary=solitary)]
            if sizes is None
            else map_quality_table(pts, sizes, radius=radius, solitary=solitary)
        )
    body = [
        [
            "raw" if q.voxel is None else f"{q.voxel:g}",
            str(q.points),
            f"{q.radius:g}",
            f"{q.mme:.4f}",
            f"{q.mpv:.4f}",
            str(q.solitary),
        ]
        for q in results
    ]
    cols = ["voxel (m)", "points", "radius (m)", "MME", "MPV (m)", "solitary"]
    return MetricTable(
        {"results": [q.to_dict() for q in results]}, "Map quality", None, (cols, body)
    )


def miou_of_files(gt: Path, pred: Path, *, labelset: str, raw: bool) -> MetricTable:
    """Per-class IoU and mIoU (paper 003, eq. 3), ignored classes left out; ``raw``: map the
    files' raw ids (SemanticKITTI) to training ids where the label set has a learning map."""
    from mapweave.eval.segmentation import evaluate_labelset
    from mapweave.labels import load_labelset

    ls = load_labelset(labelset)
    g, p = read_label_pairs(gt, pred)
    res = evaluate_labelset(g, p, ls, raw=raw and bool(ls.learning_map))
    body = [[name, "-" if np.isnan(v) else f"{100 * v:.2f}"] for name, v in res.per_class().items()]
    head = [
        ("mIoU (%)", f"{100 * res.miou:.2f}"),
        ("accuracy (%)", f"{100 * res.accuracy:.2f}"),
        ("points", str(int(res.confusion.sum()))),
    ]
    return MetricTable(
        res.to_dict(), f"Segmentation ({ls.name})", head, (["class", "IoU (%)"], body)
    )


def read_label_pairs(gt: Path, pred: Path) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth and predicted labels, concatenated: two files, or every label file of the
    folder ``gt`` with its namesake in the folder ``pred`` (each pair of equal length)."""
    if gt.is_dir():
        files = sorted(f for f in gt.iterdir() if f.suffix in (".label", ".npy", ".txt"))
        if not files:
            raise InputError("no label files in the folder", path=gt)
        missing = [f.name for f in files if not (pred / f.name).is_file()]
        if missing:
            raise InputError(
                f"prediction missing for {len(missing)} files (e.g. {missing[0]})", path=pred
            )
        names = [(f, pred / f.name) for f in files]
    else:
        names = [(gt, pred)]
    pairs = [(read_label_file(g), read_label_file(p)) for g, p in names]
    for (g, p), (g_file, p_file) in zip(pairs, names, strict=True):
        if len(g) != len(p):
            raise InputError(
                f"{len(p)} predicted labels but {len(g)} ground-truth labels in {g_file}",
                path=p_file,
            )
    return np.concatenate([g for g, _ in pairs]), np.concatenate([p for _, p in pairs])
