"""``mapweave report RUN``: one self-contained HTML report of a run folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("report")(report)


def report(
    run: Annotated[Path, typer.Argument(help="Run folder (summary.json, agents/, map.ply ...).")],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="HTML file to write (default RUN/report.html)."),
    ] = None,
    map_quality: Annotated[
        bool,
        typer.Option("--map-quality", help="Also compute MME/MPV of the map (slow for big maps)."),
    ] = False,
) -> None:
    """HTML report: trajectory errors and plots, map by class, metric tables, stage timings."""
    from mapweave.io.outputs import FILE, check_output
    from mapweave.report.render import write_report

    # before any work; the report may replace an earlier report in RUN, never a file it reads
    read = (
        [p for p in run.iterdir() if p.suffix.lower() not in (".html", ".htm")]
        if run.is_dir()
        else []
    )
    check_output(out or run / "report.html", FILE, inputs=read)
    path = write_report(run, out, map_quality=map_quality)
    typer.echo(str(path))
