"""``mapweave eval ate|rpe|markers|map-quality|miou``: metrics on files, as tables or ``--json``.

Each subcommand parses its options, calls one function of :mod:`mapweave.eval.file_metrics`
(read the files, evaluate, lay the result out) and prints it. Heavy modules are imported inside
the functions so ``mapweave --help`` stays instant.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from mapweave.eval.file_metrics import MetricTable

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


def register(app: typer.Typer) -> None:
    eval_app = typer.Typer(help="Evaluate trajectories, maps and labels.", no_args_is_help=True)
    eval_app.command("ate")(ate_cmd)
    eval_app.command("rpe")(rpe_cmd)
    eval_app.command("markers")(markers_cmd)
    eval_app.command("map-quality")(map_quality_cmd)
    eval_app.command("miou")(miou_cmd)
    app.add_typer(eval_app, name="eval")


def _emit(res: MetricTable, as_json: bool) -> None:
    """``res`` as JSON, or as its key-value rows and its table."""
    if as_json:
        typer.echo(json.dumps(res.data, indent=2, default=float))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console()
    if res.rows:
        t = Table(title=res.title, show_header=False)
        t.add_column("", style="bold")
        t.add_column("", justify="right")
        for k, v in res.rows:
            t.add_row(k, v)
        console.print(t)
    if res.table:
        cols, body = res.table
        t = Table(title=None if res.rows else res.title)
        for k, c in enumerate(cols):
            t.add_column(c, justify="left" if k == 0 else "right")
        for r in body:
            t.add_row(*r)
        console.print(t)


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
    from mapweave.eval.file_metrics import ate_of_files

    res = ate_of_files(
        ref, est, fmt, relation=relation.value, align=align.value, max_diff=max_diff, offset=offset
    )
    _emit(res, as_json)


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
    from mapweave.eval.file_metrics import rpe_of_files

    res = rpe_of_files(
        ref,
        est,
        fmt,
        delta=delta,
        unit=unit,
        all_pairs=all_pairs,
        relation=relation.value,
        align=align.value,
        max_diff=max_diff,
        offset=offset,
    )
    _emit(res, as_json)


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
    from mapweave.eval.file_metrics import markers_of_cloud

    res = markers_of_cloud(
        cloud,
        markers,
        distances,
        threshold=threshold,
        cluster_radius=cluster_radius,
        min_points=min_points,
        max_distance=max_distance,
        align=align,
    )
    _emit(res, as_json)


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
    from mapweave.eval.file_metrics import map_quality_of_cloud

    _emit(map_quality_of_cloud(cloud, voxels, radius=radius, solitary=solitary), as_json)


def miou_cmd(
    gt: Annotated[Path, typer.Argument(help="Ground-truth labels (.label/.npy/.txt or a folder).")],
    pred: Annotated[Path, typer.Argument(help="Predicted labels, same layout as GT.")],
    labelset: Annotated[str, typer.Option(help="Label set name or YAML file.")] = "semantickitti",
    raw: Annotated[bool, typer.Option(help="Map raw ids (SemanticKITTI) to training ids.")] = True,
    as_json: JsonOpt = False,
) -> None:
    """Per-class IoU and mIoU (paper 003, eq. 3), ignored classes left out."""
    from mapweave.eval.file_metrics import miou_of_files

    _emit(miou_of_files(gt, pred, labelset=labelset, raw=raw), as_json)
