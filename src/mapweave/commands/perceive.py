"""``mapweave perceive IMAGE...``: text, detections and per-stage timing for images.

Three layers (as in evo): :func:`mapweave.perception.perceive.perceive_image` runs the stages
on one array and returns a plain result; :func:`~mapweave.perception.perceive.perceive_files`
reads files and builds the stages from the configuration; the typer command here parses options
and prints (a rich table, or ``--json``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from mapweave.perception.perceive import ImagePerception


def register(app: typer.Typer) -> None:
    app.command("perceive")(perceive)


def perceive(
    images: Annotated[
        list[Path],
        typer.Argument(help="Image files (jpg, png, ...; at most 50 megapixels each)."),
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    no_preprocess: Annotated[
        bool, typer.Option("--no-preprocess", help="Skip smoothing/equalisation.")
    ] = False,
    engine: Annotated[str | None, typer.Option(help="OCR engine: rapidocr or tesseract.")] = None,
    no_ocr: Annotated[bool, typer.Option("--no-ocr", help="Skip text recognition.")] = False,
    detector: Annotated[
        str | None,
        typer.Option(
            help="YOLO-style ONNX model, or builtin:NAME (builtin:urban_detector is shipped)."
        ),
    ] = None,
    classes: Annotated[Path | None, typer.Option(help="Class names (.txt or .yaml).")] = None,
    fiducials: Annotated[
        str | None, typer.Option(help="Marker dictionary, e.g. DICT_APRILTAG_36h11 or DICT_4X4_50.")
    ] = None,
    min_confidence: Annotated[
        float | None, typer.Option(help="OCR confidence threshold (0-1).")
    ] = None,
) -> None:
    """Read text, detect objects/markers in images and time each stage (try your own models)."""
    from mapweave.commands._common import get_config

    over: dict = {"ocr": {}, "detector": {}}
    options = [
        ("ocr", "engine", engine),
        ("ocr", "min_confidence", min_confidence),
        ("detector", "model", detector),
        ("detector", "fiducials", fiducials),
        ("detector", "classes", None if classes is None else str(classes)),
    ]
    for section, key, value in options:
        if value is not None:
            over[section][key] = value
    cfg = get_config({"landmarks": over}).landmarks
    results = _run_with_progress(images, cfg, not no_preprocess, not no_ocr, quiet=as_json)
    if as_json:
        typer.echo(json.dumps([r.to_dict() for r in results], indent=2))
    else:
        _print(results)


def _run_with_progress(images, cfg, preprocess: bool, ocr: bool, quiet: bool):
    from rich.progress import Progress

    from mapweave.perception.perceive import perceive_files

    with Progress(transient=True, disable=quiet or len(images) < 2) as bar:
        task = bar.add_task("perceiving", total=len(images))
        return perceive_files(
            images, cfg, preprocess=preprocess, ocr=ocr, progress=lambda: bar.advance(task)
        )


def _print(results: list[ImagePerception]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for r in results:
        timing = "  ".join(f"{k} {v * 1000:.0f} ms" for k, v in r.timings.items())
        console.print(f"[bold]{r.path}[/bold]  {r.size[0]}x{r.size[1]}  {timing}")
        table = Table(show_lines=False)
        for col in ("kind", "text / class", "confidence", "box (x0, y0, x1, y1)"):
            table.add_column(col)
        for t in r.texts:
            table.add_row("text", t.text, f"{t.confidence:.2f}", _box(t.box))
        for d in r.detections:
            kind = "marker" if d.polygon is not None else "object"
            table.add_row(kind, d.class_name, f"{d.score:.2f}", _box(d.box))
        if r.texts or r.detections:
            console.print(table)
        else:
            console.print("  nothing found above the thresholds")


def _box(b) -> str:
    return ", ".join(f"{v:.0f}" for v in b)
