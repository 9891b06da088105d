"""``mapweave ui SESSION``: the browser app (viser) to fix poses, add loop closures, label the map.

SESSION is a session folder (``mapweave map``; several, one per agent, for a multi-agent
correction) or any reader input with poses: a KITTI / SemanticKITTI sequence (poses.txt),
or a PCD/PLY folder with ``--poses FILE`` (TUM/KITTI).
Serves on 127.0.0.1 unless ``--host`` names another interface; off loopback only the printed
URL (it carries a random token) gets in. Edits are saved into the
session folder (``ui_edits.json``, ``ui_labels.npz``) or, for other inputs, beside them in
``INPUT.mapweave-edits/``. See docs/ui.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("ui")(ui)


def ui(
    session: Annotated[
        list[Path],
        typer.Argument(
            metavar="SESSION...",
            help="Session folder(s) (one per agent), a KITTI sequence or a PCD/PLY folder.",
        ),
    ],
    port: Annotated[
        int, typer.Option(help="Port to serve on (0 = any free port); a taken port is an error.")
    ] = 8080,
    host: Annotated[
        str,
        typer.Option(
            help="Interface to bind (127.0.0.1 = this machine only; any other host needs "
            "the token in the printed URL)."
        ),
    ] = "127.0.0.1",
    poses: Annotated[
        Path | None,
        typer.Option(
            help="Poses file (TUM/KITTI) for a PCD/PLY folder or to override a reader's poses."
        ),
    ] = None,
    labelset: Annotated[
        str | None, typer.Option(help="Label set (built-in name or YAML); default: the session's.")
    ] = None,
    export_dir: Annotated[
        Path | None, typer.Option(help="Where 'Export dataset' writes the SemanticKITTI folder.")
    ] = None,
    every: Annotated[int, typer.Option(help="Use every n-th scan of a reader input.")] = 1,
    edits: Annotated[
        Path | None,
        typer.Option(
            help="Folder for saved edits (default: the session, or INPUT.mapweave-edits)."
        ),
    ] = None,
) -> None:
    """Serve the pose-graph / labelling app in the browser."""
    import time

    from mapweave.ui.app import serve

    server, app = serve(
        session,
        host=host,
        port=port,
        poses=poses,
        labelset=labelset,
        export_dir=export_dir,
        every=every,
        edits=edits,
    )
    if app.gate is not None:
        typer.secho(
            f"warning: --host {host} makes the editing app reachable from other machines"
            f"{' on every network of this one' if host in ('0.0.0.0', '::') else ''}; only "
            "the URL below gets in (it carries a random token: share it as a password). "
            "The connection is plain http, not encrypted: use trusted networks only.",
            err=True,
            fg=typer.colors.YELLOW,
        )
    n = len(app.ctl.model.frames)
    typer.echo(
        f"mapweave ui: {n} frames, {len(app.ctl.model.labels)} points; "
        f"open {app.url} (Ctrl-C to stop)"
    )
    try:
        while True:
            time.sleep(3600)
    finally:  # Ctrl-C: mapweave.cli.main reports the interrupt (exit 130)
        app.stop()
