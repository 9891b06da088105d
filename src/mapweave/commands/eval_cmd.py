"""``mapweave eval ate|rpe|markers|map-quality|miou``: metrics on files, as tables or ``--json``.

Each subcommand reads its files, calls one function of :mod:`mapweave.eval` and prints. Heavy
modules are imported inside the functions so ``mapweave --help`` stays instant.
"""

from __future__ import annotations

import contextlib
import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable output.")]


class AlignChoice(StrEnum):
    none = "none"
    se3 = "se3"
    sim3 = "sim3"
    origin = "origin"


class RelationChoice(StrEnum):
    trans = "trans"
    angle_deg = "angle_deg"
    angle_rad = "angle_rad"
    rot = "rot"
    full = "full"
    point_distance = "point_distance"


_RELATIONS = {
    "trans": "translation_part",
    "angle_deg": "rotation_angle_deg",
    "angle_rad": "rotation_angle_rad",
    "rot": "rotation_part",
    "full": "full_transformation",
    "point_distance": "point_distance",
}


def register(app: typer.Typer) -> None:
    eval_app = typer.Typer(help="Evaluate trajectories, maps and labels.", no_args_is_help=True)
    eval_app.command("ate")(ate_cmd)
    eval_app.command("rpe")(rpe_cmd)
    eval_app.command("markers")(markers_cmd)
    eval_app.command("map-quality")(map_quality_cmd)
    eval_app.command("miou")(miou_cmd)
    app.add_typer(eval_app, name="eval")


def _emit(
    data: dict,
    as_json: bool,
    title: str,
    rows: list[tuple[str, str]] | None = None,
    table: tuple[list[str], list[list[str]]] | None = None,
) -> None:
    if as_json:
        typer.echo(json.dumps(data, indent=2, default=float))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if rows:
        t = Table(title=title, show_header=False)
        t.add_column("", style="bold")
        t.add_column("", justify="right")
        for k, v in rows:
            t.add_row(k, v)
        console.print(t)
    if table:
        cols, body = table
        t = Table(title=None if rows else title)
        for k, c in enumerate(cols):
            t.add_column(c, justify="left" if k == 0 else "right")
        for r in body:
            t.add_row(*r)
        console.print(t)


@contextlib.contextmanager
def _about(path: Path):
    """Library InputErrors raised inside name ``path`` (the file whose data they are about)."""
    from mapweave.errors import InputError

    try:
        yield
    except InputError as e:
        if e.path is not None:
            raise
        raise InputError(e.bare_message, path=path, field=e.field) from None


def _load_pair(ref: Path, est: Path, fmt: str | None):
    from mapweave.io.trajectory import read_trajectory

    return read_trajectory(ref, fmt), read_trajectory(est, fmt)


def _stats_rows(res) -> list[tuple[str, str]]:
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


Ref = Annotated[Path, typer.Argument(help="Reference trajectory (TUM or KITTI).")]
Est = Annotated[Path, typer.Argument(help="Estimated trajectory (TUM or KITTI).")]
Fmt = Annotated[str | None, typer.Option("--format", help="tum or kitti (default: detect).")]
MaxDiff = Annotated[float, typer.Option(help="Max time difference for association (s).")]
Offset = Annotated[float, typer.Option(help="Time offset added to the estimate's stamps (s).")]


def ate_cmd(
    ref: Ref,
    est: Est,
    fmt: Fmt = None,
    align: Annotated[AlignChoice, typer.Option(help="Alignment before errors.")] = AlignChoice.se3,
    relation: Annotated[RelationChoice, typer.Option(help="Error measure.")] = RelationChoice.trans,
    max_diff: MaxDiff = 0.01,
    offset: Offset = 0.0,
    as_json: JsonOpt = False,
) -> None:
    """Absolute trajectory error (evo's APE) after timestamp association and alignment."""
    from mapweave.eval.trajectory import Alignment, PoseRelation, ate

    r, e = _load_pair(ref, est, fmt)
    res = ate(
        r,
        e,
        relation=PoseRelation[_RELATIONS[relation.value]],
        align=Alignment(align.value),
        max_diff=max_diff,
        offset=offset,
    )
    _emit(res.to_dict(), as_json, f"ATE ({res.relation.value})", _stats_rows(res))


def rpe_cmd(
    ref: Ref,
    est: Est,
    fmt: Fmt = None,
    delta: Annotated[float, typer.Option(help="Pair spacing.")] = 1.0,
    unit: Annotated[str, typer.Option(help="Unit of delta: frames or m.")] = "frames",
    all_pairs: Annotated[
        bool, typer.Option("--all-pairs", help="All pairs, not consecutive.")
    ] = False,
    align: Annotated[AlignChoice, typer.Option(help="Alignment before errors.")] = AlignChoice.none,
    relation: Annotated[RelationChoice, typer.Option(help="Error measure.")] = RelationChoice.trans,
    max_diff: MaxDiff = 0.01,
    offset: Offset = 0.0,
    as_json: JsonOpt = False,
) -> None:
    """Relative pose error over pairs ``delta`` frames or metres apart."""
    from mapweave.errors import InputError
    from mapweave.eval.trajectory import Alignment, DeltaUnit, PoseRelation, rpe

    if unit not in ("frames", "m"):
        raise InputError(f"--unit must be frames or m, got {unit!r}", field="unit")
    r, e = _load_pair(ref, est, fmt)
    res = rpe(
        r,
        e,
        delta=delta,
        delta_unit=DeltaUnit(unit),
        all_pairs=all_pairs,
        relation=PoseRelation[_RELATIONS[relation.value]],
        align=Alignment(align.value),
        max_diff=max_diff,
        offset=offset,
    )
    data = {**res.to_dict(), "delta": delta, "delta_unit": unit}
    _emit(data, as_json, f"RPE ({res.relation.value}, delta {delta:g} {unit})", _stats_rows(res))


def markers_cmd(
    cloud: Annotated[Path, typer.Argument(help="Map with an intensity field (PLY/PCD/NPZ).")],
    markers: Annotated[
        Path | None,
        typer.Option(
            help="markers.json: known (simulator) or rough user positions of named markers."
        ),
    ] = None,
    distances: Annotated[
        Path | None, typer.Option(help="CSV name_a,name_b,distance_m of measured true distances.")
    ] = None,
    threshold: Annotated[float, typer.Option(help="Intensity threshold of tape.")] = 200.0,
    cluster_radius: Annotated[float, typer.Option(help="Clustering radius (m).")] = 0.1,
    min_points: Annotated[int, typer.Option(help="Smallest marker cluster.")] = 5,
    max_distance: Annotated[float, typer.Option(help="Max match distance (m).")] = 0.5,
    align: Annotated[bool, typer.Option(help="Align the map to the known markers.")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Marker pair distances in the map vs truth: paper 000's absolute/relative error table."""
    from mapweave.errors import InputError
    from mapweave.eval import markers as mk
    from mapweave.eval.files import read_cloud, read_markers_json, read_pair_distances_csv

    if markers is None:
        raise InputError("--markers is needed to name the detected markers", field="markers")
    fields = read_cloud(cloud)
    if "intensity" not in fields:
        raise InputError("the cloud has no intensity field", path=cloud, field="intensity")
    known, pairs = read_markers_json(markers)
    with _about(cloud):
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
    _emit(
        data,
        as_json,
        "Marker distances",
        head,
        (["pair", "truth (m)", "map (m)", "signed (m)", "abs error (m)", "rel error (%)"], body),
    )


def map_quality_cmd(
    cloud: Annotated[Path, typer.Argument(help="Point cloud (PLY/PCD/NPZ).")],
    voxels: Annotated[
        str, typer.Option(help="Comma-separated voxel sizes (m); 'none' evaluates the raw cloud.")
    ] = "0.2,0.4,0.6",
    radius: Annotated[
        float | None,
        typer.Option(
            help="Neighbour radius (m); default 0.3 raw, max(0.3, 2.5 x voxel) voxelised."
        ),
    ] = None,
    solitary: Annotated[str, typer.Option(help="skip or reference (see docs).")] = "skip",
    as_json: JsonOpt = False,
) -> None:
    """Mean Map Entropy and Mean Plane Variance (paper 003, Table 3)."""
    from mapweave.errors import InputError
    from mapweave.eval.files import read_cloud
    from mapweave.eval.map_quality import map_quality, map_quality_table

    pts = read_cloud(cloud)["points"]
    if voxels.strip().lower() == "none":
        sizes = None
    else:
        try:
            sizes = [float(v) for v in voxels.split(",") if v.strip()]
        except ValueError:
            raise InputError(f"--voxels must be numbers, got {voxels!r}", field="voxels") from None
    with _about(cloud):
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
    _emit(
        {"results": [q.to_dict() for q in results]},
        as_json,
        "Map quality",
        None,
        (["voxel (m)", "points", "radius (m)", "MME", "MPV (m)", "solitary"], body),
    )


def miou_cmd(
    gt: Annotated[Path, typer.Argument(help="Ground-truth labels (.label/.npy/.txt or a folder).")],
    pred: Annotated[Path, typer.Argument(help="Predicted labels, same layout as GT.")],
    labelset: Annotated[str, typer.Option(help="Label set name or YAML file.")] = "semantickitti",
    raw: Annotated[bool, typer.Option(help="Map raw ids (SemanticKITTI) to training ids.")] = True,
    as_json: JsonOpt = False,
) -> None:
    """Per-class IoU and mIoU (paper 003, eq. 3), ignored classes left out."""
    import numpy as np

    from mapweave.eval.segmentation import evaluate_labelset
    from mapweave.labels import load_labelset

    ls = load_labelset(labelset)
    g, p = _read_label_pairs(gt, pred)
    res = evaluate_labelset(g, p, ls, raw=raw and bool(ls.learning_map))
    body = [[name, "-" if np.isnan(v) else f"{100 * v:.2f}"] for name, v in res.per_class().items()]
    head = [
        ("mIoU (%)", f"{100 * res.miou:.2f}"),
        ("accuracy (%)", f"{100 * res.accuracy:.2f}"),
        ("points", str(int(res.confusion.sum()))),
    ]
    _emit(res.to_dict(), as_json, f"Segmentation ({ls.name})", head, (["class", "IoU (%)"], body))


def _read_label_pairs(gt: Path, pred: Path):
    import numpy as np

    from mapweave.errors import InputError
    from mapweave.eval.files import read_label_file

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
