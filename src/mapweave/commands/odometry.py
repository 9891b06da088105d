"""``mapweave odometry INPUT --out traj.tum``: the trajectory of one recording.

Also holds what ``mapweave map`` shares with it: topic options, the progress bar and the
end-of-run summary table.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer


class TrajFormat(StrEnum):
    tum = "tum"
    kitti = "kitti"


LidarTopic = Annotated[str | None, typer.Option("--lidar-topic", help="PointCloud2 topic.")]
ImuTopic = Annotated[str | None, typer.Option("--imu-topic", help="Imu topic.")]
CameraTopic = Annotated[str | None, typer.Option("--camera-topic", help="Image topic.")]
MetadataFile = Annotated[
    Path | None,
    typer.Option(
        "--metadata",
        help="Ouster sensor metadata JSON for a bag of Ouster packets without its metadata "
        "topic (docs/ouster.md). Default: the bag's metadata topic.",
    ),
]
NoImu = Annotated[bool, typer.Option("--no-imu", help="LiDAR-only odometry (ignore any IMU).")]
MaxFrames = Annotated[
    int | None, typer.Option("--max-frames", min=1, help="Stop after this many scans.")
]
Rate = Annotated[
    float | None,
    typer.Option(
        "--rate",
        min=1e-3,
        help="Scans per second of a PCD/PLY folder without stamps (no times.txt, no stamps in "
        "the names). Default: the stamps of a stamped poses file beside the scans (TUM, or "
        "BALM's 4x4 rows), else 10 Hz.",
    ),
]
PosesFile = Annotated[
    Path | None,
    typer.Option(
        "--poses",
        help="Poses file of a PCD/PLY folder (TUM, KITTI or 4x4 matrix rows with the stamp in "
        "the last row): ground truth, and the scans' stamps when it has one per scan. "
        "Default: poses.txt / poses.tum / poses.csv / alidarPose.csv beside the scans.",
    ),
]


def register(app: typer.Typer) -> None:
    app.command("odometry")(odometry)


def odometry(
    input: Annotated[Path, typer.Argument(help="Bag, .mcap, KITTI sequence, PCD/PLY folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Trajectory file to write.")],
    fmt: Annotated[TrajFormat, typer.Option("--format", help="tum or kitti.")] = TrajFormat.tum,
    lidar_topic: LidarTopic = None,
    imu_topic: ImuTopic = None,
    no_imu: NoImu = False,
    max_frames: MaxFrames = None,
    rate: Rate = None,
    poses: PosesFile = None,
    metadata: MetadataFile = None,
) -> None:
    """LiDAR(-inertial) odometry: poses of every scan; a summary (ATE when ground truth known,
    failed / recovered registrations)."""
    from mapweave.eval.local_map import add_ate
    from mapweave.io.outputs import FILE, check_output
    from mapweave.io.trajectory import write_trajectory
    from mapweave.pipeline.agent import AgentPipeline

    check_output(out, FILE, inputs=[input])  # before any work
    cfg = pipeline_config(no_imu)
    pipe = AgentPipeline.from_config(
        cfg,
        mapping=False,
        perception=False,
        max_frames=max_frames,
        reader_options={
            "lidar_topic": lidar_topic,
            "imu_topic": imu_topic,
            "rate": rate,
            "poses": poses,
            "metadata": metadata,
        },
        evaluate=add_ate,
    )
    result = run_with_progress(pipe, input)
    write_trajectory(out, result.trajectory, fmt.value)
    print_summary(result, out)


def pipeline_config(no_imu: bool, overrides: dict | None = None):
    from mapweave.commands._common import get_config

    overrides = dict(overrides or {})
    if no_imu:
        overrides.setdefault("odometry", {})["use_imu"] = False
        overrides.setdefault("sync", {})["expect_imu"] = False
    return get_config(overrides)


def run_with_progress(pipe, input: Path, **kwargs):
    """``pipe.run(input, ...)`` under a rich progress bar (frames; total when known)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    from mapweave.errors import raise_if_stopped

    cols = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*cols, transient=True) as bar:
        task = bar.add_task("scans", total=None)

        def progress(done: int, total: int | None) -> None:
            raise_if_stopped()  # a Ctrl-C that a C callback swallowed stops here
            bar.update(task, completed=done, total=total)

        return pipe.run(input, progress=progress, **kwargs)


def summary_rows(result) -> list[tuple[str, str]]:
    rows = [
        ("input", f"{result.input_path} ({result.kind})"),
        ("frames", str(result.frames)),
        ("keyframes", str(len(result.keyframes))),
        ("duration", f"{result.duration:.2f} s"),
        ("wall time", f"{result.wall_s:.2f} s"),
        ("real-time factor", f"{result.realtime_factor:.2f}"),
        ("degenerate frames", str(len(result.degenerate_frames))),
        ("lost frames", str(sum(d.lost for d in result.diagnostics))),
        (
            "failed / recovered registrations",
            f"{len(result.failed_frames)} / {len(result.recovered_frames)}",
        ),
        ("mode", ", ".join(sorted({d.mode for d in result.diagnostics} - {"init"})) or "init"),
    ]
    if result.ate:
        rows.append(
            (
                "ATE (SE(3) aligned)",
                f"rmse {result.ate['rmse']:.3f} m, max "
                f"{result.ate['max']:.3f} m over {result.ate['count']} poses",
            )
        )
    for stage, sec in result.timings.items():
        rows.append((f"time: {stage}", f"{sec:.2f} s"))
    return rows


def print_summary(result, out: Path, extra: list[tuple[str, str]] = ()) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(show_header=False)
    table.add_column("what", style="bold")
    table.add_column("value", overflow="fold")
    for k, v in [*summary_rows(result), *extra]:
        table.add_row(k, v)
    console = Console()
    console.print(table)
    for note in result.notes:
        console.print(f"[yellow]note:[/yellow] {note}")
    console.print(f"wrote {out}")
