"""``mapweave segment INPUT --out DIR``: LiDAR segmentation drawn into the camera images.

Parses the options, calls :func:`mapweave.report.segment_overlay.segment_to_images` and prints
what it wrote (a rich table, or ``--json``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("segment")(segment)


def segment(
    input: Annotated[
        Path,
        typer.Argument(
            help="LiDAR + camera input: KITTI object frames (velodyne/, image_2/, calib/), "
            "a ROS bag or a simulated bag."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the pictures.")],
    segmenter: Annotated[
        str | None,
        typer.Option(
            "--segmenter",
            help="Point segmentation model: auto (the shipped model that fits the input's "
            "LiDAR), a shipped name (garage, urban, urban_hdl64, ...) or MODEL.onnx (default: "
            "the config's point_segmentation.model, auto).",
        ),
    ] = None,
    every: Annotated[int, typer.Option(min=1, help="Draw every N-th scan.")] = 1,
    max_frames: Annotated[
        int | None, typer.Option("--max-frames", min=1, help="Stop after N pictures.")
    ] = None,
    radius: Annotated[
        int, typer.Option(min=0, max=10, help="Half size of a drawn point (pixels).")
    ] = 1,
    alpha: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="Opacity of the drawn points.")
    ] = 0.8,
    no_occlusion: Annotated[
        bool,
        typer.Option(
            "--no-occlusion", help="Also draw points the camera cannot see (hidden behind others)."
        ),
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace a folder this command wrote.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Segment each scan and paint its points' classes into the camera image they fall in
    (calibration from the input), one PNG per frame plus overlay.json."""
    from mapweave.commands._common import get_config
    from mapweave.report.segment_overlay import segment_to_images

    cfg = get_config({})
    run = segment_to_images(
        input,
        out,
        model=segmenter or cfg.point_segmentation.model,
        every=every,
        max_frames=max_frames,
        threads=cfg.point_segmentation.threads,
        radius=radius,
        alpha=alpha,
        occlusion=not no_occlusion,
        overwrite=overwrite,
    )
    if as_json:
        typer.echo((run.out / "overlay.json").read_text().rstrip())
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{run.model} ({run.labelset}) -> {run.out}")
    for c in ("picture", "points", "in view", "drawn", "classes drawn (points)"):
        t.add_column(c, justify="left" if c in ("picture", "classes drawn (points)") else "right")
    for f in run.frames:
        top = sorted(f.classes.items(), key=lambda kv: -kv[1])[:5]
        t.add_row(f.file, str(f.points), str(f.in_view), str(f.drawn),
                  ", ".join(f"{k} {v}" for k, v in top))  # fmt: skip
    Console().print(t)
    if run.skipped_without_image:
        typer.echo(f"{run.skipped_without_image} scans had no camera frame within 0.05 s")
    typer.echo(f"wrote {len(run.frames)} pictures to {run.out} in {run.seconds:.1f} s")
