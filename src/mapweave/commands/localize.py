"""``mapweave localize MAP INPUT``: semantic Monte-Carlo localization against a prior map.

MAP is a labelled PLY/PCD point cloud or a session folder of ``mapweave map``; INPUT any reader
input (mapweave.io.open_input). In the semantic modes the query scans are labelled by the LiDAR
segmenter (``--segmenter``: auto, a shipped name or an .onnx model, in the map's label set), or
with ``--segmenter labels`` by their own labels (ground truth: the output says so); range mode
needs no labels.
Odometry between scans comes from ``--odometry FILE`` (TUM/KITTI trajectory) or, by default,
from mapweave's LiDAR odometry run on the same scans. Output: the trajectory from convergence
on (TUM, ``--out``) and a summary of the convergence.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer


class ModeChoice(StrEnum):
    semantic = "semantic"
    range = "range"
    labels = "labels"


def register(app: typer.Typer) -> None:
    app.command("localize")(localize)


def localize(
    map_path: Annotated[
        Path,
        typer.Argument(
            metavar="MAP",
            help="Prior map: a session folder of mapweave map, or a labelled PLY/PCD.",
        ),
    ],
    input_path: Annotated[Path, typer.Argument(metavar="INPUT", help="Scans (any reader).")],
    particles: Annotated[
        int | None, typer.Option(help="Particles for global localization.")
    ] = None,
    mode: Annotated[ModeChoice | None, typer.Option(help="Observation model.")] = None,
    segmenter: Annotated[
        str,
        typer.Option(
            metavar="NAME|MODEL.onnx",
            help="Labels the query scans (semantic modes): auto (the shipped LiDAR model that "
            "fits the input and the map's label set), a shipped name (garage, urban, ...), an "
            ".onnx model, or 'labels' (the scans' own labels: ground truth).",
        ),
    ] = "auto",
    labelset: Annotated[
        str | None,
        typer.Option(
            help="Label set of the map's labels (default: a session's own; needed by "
            "--segmenter auto with a PLY/PCD map)."
        ),
    ] = None,
    rows: Annotated[int | None, typer.Option(help="Range-image rows.")] = None,
    cols: Annotated[int | None, typer.Option(help="Range-image columns.")] = None,
    sensor_height: Annotated[
        float | None,
        typer.Option(
            help="LiDAR height above the map frame (m); default 0 for a session map (its "
            "first LiDAR pose), else localization.sensor_height."
        ),
    ] = None,
    odometry: Annotated[
        Path | None,
        typer.Option(
            help="Odometry trajectory (TUM/KITTI); default: run mapweave's LiDAR odometry."
        ),
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Write the trajectory here (TUM).")] = None,
    max_scans: Annotated[int | None, typer.Option(help="Stop after this many scans.")] = None,
) -> None:
    """Localize a scan sequence in a prior semantic map (global, then tracking); the query
    scans are labelled by the LiDAR segmenter unless --segmenter labels (ground truth)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from mapweave.commands._common import get_config
    from mapweave.io.trajectory import write_trajectory
    from mapweave.localization.files import localize_files

    if max_scans is not None and max_scans < 1:
        from mapweave.errors import InputError

        raise InputError(f"--max-scans must be at least 1, got {max_scans}", field="--max-scans")
    if out is not None:  # before any work
        from mapweave.io.outputs import FILE, check_output

        check_output(out, FILE, inputs=[map_path, input_path, *([odometry] if odometry else [])])
    over = {
        k: v
        for k, v in dict(
            particles=particles,
            mode=mode and mode.value,
            rows=rows,
            cols=cols,
            sensor_height=sensor_height,
            labelset=labelset,
        ).items()
        if v is not None
    }
    if sensor_height is None and map_path.is_dir():  # a session's frame: its first LiDAR pose
        over.setdefault("sensor_height", _session_height(get_config().localization))
    cfg = get_config({"localization": over} if over else None)
    c = cfg.localization
    console = Console(stderr=True)
    cols_ = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}"),
        TextColumn("{task.fields[state]}"),
        TimeElapsedColumn(),
    )
    with Progress(*cols_, console=console, transient=True) as bar:
        task = bar.add_task("localizing", total=max_scans, state="")

        def tick(k, est):
            state = (
                "converged"
                if est.converged
                else f"spread {est.spread_xy:.2f} m, {est.n_particles} particles"
            )
            bar.update(task, advance=1, state=state)

        run = localize_files(
            map_path,
            input_path,
            cfg,
            segmenter=segmenter,
            odometry=odometry,
            max_scans=max_scans,
            on_frame=tick,
        )
    _summary(console, run, c)
    if out is not None:
        write_trajectory(out, run.trajectory(c.sensor_height), "tum")
        console.print(f"wrote {out}")


def _session_height(c) -> float:
    """The query LiDAR's height above a session map's frame (the mapping LiDAR's first pose):
    0, unless the configuration sets another than the default."""
    default = type(c).model_fields["sensor_height"].default
    return c.sensor_height if c.sensor_height != default else 0.0


def _summary(console, run, c) -> None:
    if run.oracle:
        console.print(f"[bold yellow]{run.semantics}[/bold yellow]")  # "ground-truth ..."
    else:
        console.print(f"semantics: {run.semantics}")
    n = len(run.stamps)
    if run.converged_at is None:
        console.print(
            f"[yellow]did not converge in {n} scans "
            f"({run.compute_time:.2f} s of filter time)[/yellow]"
        )
        return
    est = run.estimates[run.converged_at]
    console.print(
        f"converged at scan {run.converged_at} ({run.scans_to_converge} scans, "
        f"{run.time_to_converge:.2f} s filter time, {c.mode} mode); pose x "
        f"{est.pose[0]:.2f} y {est.pose[1]:.2f} yaw {est.pose[2]:.3f} rad; "
        f"{n - run.converged_at} of {n} scans tracked; total filter time "
        f"{run.compute_time:.2f} s"
    )
