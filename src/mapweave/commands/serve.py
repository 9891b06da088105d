"""``mapweave serve --listen tcp/127.0.0.1:7447 --out DIR``: the live fusion server.

Agents (``mapweave agent``) stream their sessions over zenoh; the server fuses after every
completed part, writes DIR as ``mapweave fuse`` does (map.ply, global_map.npz, summary.json,
agents/<a>/trajectory.tum, ...) for each new global map version, keeps its inbox and state
under DIR/live/ (restart it on the same DIR after a crash: nothing acknowledged is lost) and
publishes the version, the agents' poses and the compact global map (docs/live.md).

The work is :class:`mapweave.live.server.LiveServer`; this module parses and prints.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_command)


def serve_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder to write (and resume).")],
    listen: Annotated[
        str,
        typer.Option(
            "--listen", help="zenoh endpoint to listen on; loopback unless you mean otherwise."
        ),
    ] = "tcp/127.0.0.1:7447",
    expect: Annotated[
        int | None,
        typer.Option(
            "--expect", min=1, help="Exit once this many agents' sessions are complete and fused."
        ),
    ] = None,
    evaluate: Annotated[
        bool,
        typer.Option(
            "--evaluate/--no-evaluate",
            help="Evaluate each version against ground truth when the inputs carry it.",
        ),
    ] = True,
) -> None:
    """Receive agents' map streams, fuse them as they arrive, write every global map version."""
    import json
    import logging

    from mapweave.commands._common import get_config
    from mapweave.io.outputs import RUN, check_output
    from mapweave.live import require_zenoh
    from mapweave.live.link import check_endpoint
    from mapweave.live.server import LiveServer

    zenoh = require_zenoh("mapweave serve")
    if not check_endpoint(listen, "--listen"):
        logging.getLogger("mapweave").warning(
            "serve: listening on %s, not loopback: anyone who reaches it can send maps", listen
        )
    if out.exists():
        check_output(out, RUN, update=True)  # resume: only a run folder mapweave wrote
    server = LiveServer(out, get_config(), evaluate=evaluate)
    server.open(zenoh, listen)
    typer.echo(f"serving on {listen}, writing {out} (version {server.version})", err=True)
    try:
        server.run(expect=expect)
    except KeyboardInterrupt:
        typer.echo("stopped", err=True)
    finally:
        server.close()
    s = server.summary()
    s.pop("arrivals")
    s.pop("latency_s")
    typer.echo(json.dumps(s, indent=1))
