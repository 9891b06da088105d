"""``mapweave train-detector``: rebuild the shipped object detector → ONNX.

Renders the canyon frames of the training and validation seeds into ``--work`` (kept: a rerun
only trains), trains on 128 x 192 crops, keeps the epoch with the best validation mAP@0.5 and
writes ``--out`` (.onnx, .names, .json; default: the shipped ``urban_detector.onnx``). The
torch state is saved in ``--work`` after every epoch; ``--resume`` continues a cut run. Needs
the ``learn`` extra (torch). See docs/detector.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

# the defaults of mapweave.learning.detector_train (kept here so --help imports nothing heavy)
INPUT_HW, CROP_HW, CLASS_WEIGHT = (384, 512), (128, 192), (2.0, 1.0, 2.0, 1.5)


def register(app: typer.Typer) -> None:
    app.command("train-detector")(train_detector)


def train_detector(
    work: Annotated[Path, typer.Option(help="Dataset folder (rendered once).")] = Path("detdata"),
    out: Annotated[
        Path | None, typer.Option(help="ONNX model to write (default: the shipped detector).")
    ] = None,
    epochs: Annotated[int, typer.Option(min=1, max=100_000, help="Training epochs.")] = 15,
    width: Annotated[int, typer.Option(min=1, max=512, help="Network width.")] = 12,
    batch: Annotated[int, typer.Option(min=1, max=4096, help="Crops per batch.")] = 16,
    lr: Annotated[float, typer.Option(help="Peak learning rate.")] = 5e-3,
    input_hw: Annotated[
        tuple[int, int], typer.Option("--input", min=16, help="Model input H W.")
    ] = INPUT_HW,
    crop: Annotated[tuple[int, int], typer.Option(min=16, help="Training crop H W.")] = CROP_HW,
    focus: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="Share of sign/pole-centred crops.")
    ] = 0.5,
    class_weight: Annotated[
        tuple[float, float, float, float],
        typer.Option(help="Heatmap loss weight of traffic sign, car, pole, person."),
    ] = CLASS_WEIGHT,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --work.")] = False,
    threads: Annotated[int, typer.Option(min=1, max=256, help="torch CPU threads.")] = 2,
) -> None:
    """Render, train and export the detector; print its validation mAP@0.5."""
    from mapweave.errors import InputError
    from mapweave.io.outputs import FILE, check_output
    from mapweave.learning.detector_train import train_shipped

    if not 0 < lr <= 10:  # also NaN, which click's FloatRange lets through
        raise InputError(f"must be in (0, 10], got {lr}", field="--lr")
    if out is not None:
        check_output(out, FILE)  # before any work
        check_output(out.with_suffix(".json"), FILE)
    if work.exists() and not work.is_dir():
        raise InputError("exists and is not a folder", path=work)
    meta, map50 = train_shipped(
        work,
        out,
        epochs=epochs,
        width=width,
        batch=batch,
        lr=lr,
        input_hw=input_hw,
        crop_hw=crop,
        focus=focus,
        class_weight=class_weight,
        resume=resume,
        threads=threads,
    )
    typer.echo(f"{meta}: val mAP@0.5 {map50:.3f}")
