"""``mapweave train-seg DATASET... --out model.onnx``: train a LiDAR segmentation model → ONNX.

DATASET: SemanticKITTI-layout roots (``sequences/NN/{velodyne,labels}``). Training and
validation are split by whole sequences (``--val``; by default the last sequence of each root).
Writes the ONNX model and ``<model>.json``; needs the ``learn`` extra (torch). ``--init``
fine-tunes a model (its projection, width, classes; docs/learning.md "Fine-tuning").
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("train-seg")(train_seg)


def train_seg(
    datasets: Annotated[list[Path], typer.Argument(help="SemanticKITTI-layout root(s).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="ONNX model to write.")],
    epochs: Annotated[int, typer.Option(min=1, max=100_000, help="Training epochs.")] = 8,
    val: Annotated[
        list[str] | None,
        typer.Option(help="Validation sequence (NN or ROOT/NN); repeat for several."),
    ] = None,
    labelset: Annotated[
        str | None,
        typer.Option(
            help="garage8 | cityscapes19 | semantickitti | a YAML file (default: the one the "
            "sequences record)."
        ),
    ] = None,
    width: Annotated[
        int | None,
        typer.Option(min=1, max=512, help="Network width (channels of the first stage) [8]."),
    ] = None,
    cols: Annotated[
        int | None,
        typer.Option(min=8, max=16_384, help="Range-image columns (multiple of 8) [1024]."),
    ] = None,
    rows: Annotated[
        int | None, typer.Option(min=2, max=1024, help="Range-image rows (beams) [16].")
    ] = None,
    fov_up: Annotated[float | None, typer.Option(help="Upper vertical FOV, degrees [15].")] = None,
    fov_down: Annotated[
        float | None, typer.Option(help="Lower vertical FOV, degrees [-15].")
    ] = None,
    sensor_projection: Annotated[
        bool,
        typer.Option(
            "--sensor-projection",
            help="Rows and vertical FOV from the first training scan's sensor (its ring field, "
            "scan order or elevation histogram); a Livox-like pattern gets square pixels of "
            "about one point each (docs/learning.md).",
        ),
    ] = False,
    init: Annotated[
        str | None,
        typer.Option(
            "--init",
            help="Fine-tune this model: a shipped name (as map --segmenter takes) or MODEL.onnx "
            "with its .json; projection, width and classes come from it (a single labelled "
            "sequence is then allowed: it trains and validates).",
        ),
    ] = None,
    beam_rows: Annotated[
        bool | None,
        typer.Option(
            "--beam-rows/--elevation-rows", help="Rows from the beams or eq. 1 [beams iff --init]."
        ),
    ] = None,
    # fmt: skip
    batch_size: Annotated[int, typer.Option(min=1, max=4096, help="Scans per batch.")] = 8,
    lr: Annotated[
        float,
        typer.Option(help="Peak learning rate (also with --init: measured in docs/learning.md)."),
    ] = 4e-3,
    seed: Annotated[int, typer.Option(min=0, max=2**32 - 1, help="Random seed.")] = 0,
    threads: Annotated[int, typer.Option(min=1, max=256, help="torch CPU threads.")] = 1,
) -> None:
    """Train a range-image segmentation network; print per-epoch validation mIoU."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from mapweave.errors import InputError
    from mapweave.io.outputs import FILE, check_output
    from mapweave.learning.run import train_from_datasets

    check_output(out, FILE, inputs=datasets)  # before any work (and the model's .json)
    check_output(out.with_suffix(".json"), FILE, inputs=datasets)
    fixed = {"--width": width, "--cols": cols, "--rows": rows, "--fov-up": fov_up,
             "--fov-down": fov_down}  # fmt: skip
    given = [k for k, v in fixed.items() if v is not None]
    if init is not None and (given or sensor_projection):
        raise InputError(
            f"{', '.join(given) or '--sensor-projection'}: the --init model fixes the "
            "projection and width",
            field=(given or ["--sensor-projection"])[0],
        )
    data = [g for g in given if g not in ("--width", "--cols")]
    if sensor_projection and data:
        raise InputError(
            f"{', '.join(data)}: --sensor-projection takes them from the data", field=data[0]
        )
    if sensor_projection and cols is not None and cols % 8:
        raise InputError(f"cols must be a multiple of 8 (got {cols})", field="--cols")
    if not 0 < lr <= 10:  # also NaN, which click's FloatRange lets through
        raise InputError(f"must be in (0, 10], got {lr}", field="--lr")
    own = init is not None or sensor_projection  # the projection comes from the model / data
    spec = None if own else _spec(rows or 16, cols or 1024, fov_up, fov_down)
    steps = 1  # batches per epoch: set by on_plan, once the training frames are counted
    cols_ = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*cols_, console=Console(stderr=True)) as bar:
        tasks: dict[str, int] = {}

        def on_plan(p) -> None:
            nonlocal steps
            bar.console.print(
                f"label set {p.labelset.name}: train {len(p.train)} sequences "
                f"({p.train_frames} scans), val {', '.join(s.key for s in p.val)} "
                f"({p.val_frames} scans)"
                + (" = the training scans (one sequence)" if p.val == p.train else "")
            )
            steps = -(-p.train_frames // batch_size)
            tasks["load"] = bar.add_task("loading", total=p.train_frames + p.val_frames, info="")
            tasks["fit"] = bar.add_task("training", total=steps * epochs, info="")

        def on_step(epoch: int, batch: int, loss: float) -> None:
            bar.update(
                tasks["fit"],
                completed=epoch * steps + batch,
                info=f"epoch {epoch + 1}/{epochs} loss {loss:.3f}",
            )

        def on_epoch(rec: dict) -> None:
            bar.console.print(
                f"epoch {rec['epoch']}: loss {rec['loss']:.4f}  val mIoU "
                f"{100 * rec['miou']:.1f}%  ({rec['seconds']:.0f} s)"
            )

        record = train_from_datasets(
            datasets,
            out,
            spec,
            val=val,
            labelset=labelset,
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            width=width or 8,
            seed=seed,
            threads=threads,
            on_plan=on_plan,
            on_load=lambda n: bar.advance(tasks["load"], n),
            on_step=on_step,
            on_epoch=on_epoch,
            init=init,
            sensor_cols=cols if sensor_projection else None,
            beam_rows=beam_rows,
        )
    best = record["val_miou"]
    typer.echo(
        f"{out}: val mIoU {100 * best:.1f}% after {record['seconds']:.0f} s "
        f"({record['train_frames']} training scans)"
    )


def _spec(rows: int, cols: int, fov_up: float | None, fov_down: float | None):
    from mapweave.errors import InputError
    from mapweave.perception.range_projection import ProjectionSpec

    fov_up, fov_down = 15.0 if fov_up is None else fov_up, -15.0 if fov_down is None else fov_down
    if not -90 <= fov_down < fov_up <= 90:
        raise InputError(
            f"need -90 <= fov-down < fov-up <= 90 degrees, got {fov_down}, {fov_up}",
            field="--fov-down/--fov-up",
        )
    if cols % 8 or rows % 2:
        raise InputError(
            f"cols must be a multiple of 8 and rows even (got {rows}x{cols})", field="cols/rows"
        )
    return ProjectionSpec(rows=rows, cols=cols, fov_up_deg=fov_up, fov_down_deg=fov_down)
