"""``mapweave train-imageseg``: rebuild the shipped camera image segmenters → ONNX.

Renders the simulator frames of each model's seeds into ``--work`` (kept: a rerun only
trains), trains, validates on the last seed and writes ``<name>_imageseg.onnx`` + ``.json``
into ``--out`` (default: the package's shipped models). Needs the ``learn`` extra (torch).
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("train-imageseg")(train_imageseg)


def train_imageseg(
    work: Annotated[Path, typer.Option(help="Dataset folder (rendered once).")] = Path(
        "imagesegdata"
    ),
    out: Annotated[
        Path | None, typer.Option(help="Folder of the models (default: the shipped models).")
    ] = None,
    only: Annotated[
        list[str] | None, typer.Option(help="urban | garage (repeat for both; default both).")
    ] = None,
    epochs: Annotated[
        int | None, typer.Option(min=1, max=100_000, help="Epochs (default: 10 urban, 5 garage).")
    ] = None,
    threads: Annotated[int, typer.Option(min=1, max=256, help="torch CPU threads.")] = 2,
) -> None:
    """Render, train and export the image segmenters; print each one's validation mIoU."""
    from mapweave.errors import InputError
    from mapweave.learning.imageseg_run import build_shipped

    for folder in (work, out):  # before any work
        if folder is not None and folder.exists() and not folder.is_dir():
            raise InputError("exists and is not a folder", path=folder)
    argv = ["mapweave", "train-imageseg", "--work", str(work)]
    argv += [] if out is None else ["--out", str(out)]
    argv += sum((["--only", n] for n in only or []), [])
    argv += [] if epochs is None else ["--epochs", str(epochs)]
    argv += [] if threads == 2 else ["--threads", str(threads)]
    records = build_shipped(
        work, out, only=only, epochs=epochs, threads=threads, command=shlex.join(argv)
    )
    for name, rec in records.items():
        typer.echo(
            f"{name}: val mIoU {100 * rec['val_miou']:.1f}% after {rec['train_seconds']:.0f} s "
            f"({rec['train_frames']} training frames)"
        )
