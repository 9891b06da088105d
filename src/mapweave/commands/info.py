"""``mapweave info INPUT``: what a bag, folder or session holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("info")(info)


def info(
    input: Annotated[Path, typer.Argument(help="Bag, .mcap, KITTI folder, PCD/PLY folder.")],
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    metadata: Annotated[
        Path | None,
        typer.Option(
            "--metadata",
            help="Ouster sensor metadata JSON for a bag of Ouster packets without its metadata "
            "topic (docs/ouster.md).",
        ),
    ] = None,
) -> None:
    """Kind of input, streams with types, counts, rates, duration, fields, frames, calibration."""
    from mapweave.io import open_input
    from mapweave.pipeline.session import is_session

    if is_session(input):
        _session_info(input, as_json)
        return
    with open_input(input, **_metadata_option(input, metadata)) as reader:
        summary = reader.info()
    if as_json:
        typer.echo(json.dumps(summary.to_dict(), indent=2, default=str))
        return
    _print_info(summary)


def _metadata_option(input: Path, metadata: Path | None) -> dict:
    from mapweave.errors import InputError
    from mapweave.io import detect

    if metadata is None:
        return {}
    if not detect(input).load().takes_topics:
        raise InputError("only a bag of Ouster packets takes it", path=input, field="--metadata")
    return {"metadata": metadata}


def _print_info(summary) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(
        f"[bold]{summary.path}[/bold]  kind: {summary.kind}  duration: {summary.duration:.2f} s"
    )
    table = Table(show_lines=False)
    for col in ("stream", "kind", "type", "count", "rate Hz", "frame", "fields", "note"):
        table.add_column(col, overflow="fold")  # wrap long topic/type names, never cut them
    for s in summary.streams:
        note = s.note if s.usable else f"[yellow]unusable[/yellow] {s.note}".strip()
        table.add_row(
            s.name,
            s.kind,
            s.msgtype,
            str(s.count),
            f"{s.rate:.1f}" if s.rate else "",
            s.frame_id,
            ",".join(s.fields),
            note,
        )
    console.print(table)
    for c in summary.calibration:
        console.print(f"calibration: {c}")
    for n in summary.notes:
        console.print(f"note: {n}")


def _session_info(path: Path, as_json: bool) -> None:
    """Summary of a session folder (``mapweave map`` output); exits 2 (after the summary) when
    a keyframe cloud or submap the manifest lists is missing."""
    from mapweave.pipeline.session import Session

    s = Session.load(path)
    m = s.manifest
    missing = s.missing_files()
    if as_json:
        doc = {k: v for k, v in m.items() if k != "keyframes"}
        typer.echo(json.dumps({**doc, "missing_files": missing}, indent=2))
    else:
        _print_session(path, s, missing)
    _refuse_missing(path, missing)


def _refuse_missing(path: Path, missing: list[str]) -> None:
    """InputError (exit 2) naming the listed files that are not in the session folder."""
    from mapweave.errors import InputError
    from mapweave.pipeline.session import MANIFEST

    if missing:
        shown = ", ".join(missing[:5]) + (
            f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        )
        raise InputError(
            f"{len(missing)} file(s) listed in the manifest are missing: {shown}",
            path=path / MANIFEST,
            field="keyframes",
        )


def _print_session(path: Path, s, missing: list[str]) -> None:
    from rich.console import Console
    from rich.table import Table

    m = s.manifest
    console = Console()
    console.print(
        f"[bold]{path}[/bold]  session of agent {m['agent']} from {m['input']} "
        f"({m['kind']}), created {m['created']}, format {m['format_version']}"
    )
    table = Table(show_header=False)
    gone = {
        "keyframes": sum(f.startswith("keyframes/") for f in missing),
        "submaps": sum(f.startswith("submaps/") for f in missing),
    }
    rows = [
        *(
            (k, f"{v} ({gone[k]} missing)" if gone.get(k) else str(v))
            for k, v in m["counts"].items()
        ),
        ("duration", f"{m['duration_s']:.2f} s"),
        ("real-time factor", f"{m['realtime_factor']:.2f}"),
        ("path length", f"{s.trajectory.path_length():.1f} m"),
        ("labelset", str(m.get("labelset"))),
    ]
    if m.get("ate"):
        rows.append(("ATE rmse", f"{m['ate']['rmse']:.3f} m"))
    rows += [(f"time: {k}", f"{v:.2f} s") for k, v in m["timings"].items()]
    for k, v in rows:
        table.add_row(k, v)
    console.print(table)
    for n in m.get("notes", []):
        console.print(f"note: {n}")
