"""``mapweave agent INPUT --connect tcp/127.0.0.1:7447 --agent uav0 --budget 20kB/s``.

Streams one agent's session (INPUT a session folder; a bag is mapped into ``--work`` first)
to a ``mapweave serve`` server within a byte budget: at most the budget + 10 % over any 10 s.
Parts go in recorded time order (``--rate realtime``) or as fast as the budget lets
(``--rate max``), new voxels before clouds and keyframes with landmarks first; every chunk is
acknowledged by the server and sent again when it is not (docs/live.md). Prints the summary
(JSON): bytes per interval, the most in any 10 s, chunks resent.

The work is :class:`mapweave.live.agent.LiveAgent`; this module parses and prints.
"""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated

import typer


class Rate(enum.StrEnum):
    realtime = "realtime"
    max = "max"


def register(app: typer.Typer) -> None:
    app.command("agent")(agent_command)


def agent_command(
    input: Annotated[Path, typer.Argument(help="Session folder (mapweave map), or a bag.")],
    connect: Annotated[
        str, typer.Option("--connect", help="The server's zenoh endpoint.")
    ] = "tcp/127.0.0.1:7447",
    agent: Annotated[
        str | None, typer.Option("--agent", help="Agent name (default: the session's).")
    ] = None,
    budget: Annotated[
        str, typer.Option("--budget", help="Byte budget, e.g. 20kB/s, 1MB/s.")
    ] = "20kB/s",
    rate: Annotated[
        Rate, typer.Option("--rate", help="realtime: parts at their recorded time; max: at once.")
    ] = Rate.realtime,
    work: Annotated[
        Path | None, typer.Option("--work", help="Folder a bag is mapped into first.")
    ] = None,
    ack_timeout: Annotated[
        float, typer.Option("--ack-timeout", min=0.05, help="Seconds to wait for an ack.")
    ] = 2.0,
    inject: Annotated[
        str | None,
        typer.Option(
            "--inject",
            help="Test bench: faults on the link, e.g. lose=0.1,duplicate=0.1,reorder=0.1,"
            "corrupt=0.1,seed=0.",
        ),
    ] = None,
    drop_after: Annotated[
        float | None,
        typer.Option("--drop-after", help="Test bench: stop streaming after this many seconds."),
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Progress lines on stderr.")
    ] = True,
) -> None:
    """Stream a session to the live fusion server within a byte budget."""
    import json

    from mapweave.commands._common import get_config
    from mapweave.errors import InputError
    from mapweave.fusion.messages import check_agent_name
    from mapweave.live import require_zenoh
    from mapweave.live.agent import LiveAgent, prepare_input
    from mapweave.live.budget import parse_budget
    from mapweave.live.link import FaultyLink, check_endpoint
    from mapweave.pipeline.session import Session

    zenoh = require_zenoh("mapweave agent")
    check_endpoint(connect, "--connect")
    rate_b = parse_budget(budget)
    link = FaultyLink.parse(inject)
    if agent is not None:
        check_agent_name(agent, field="--agent")
    session, notes = prepare_input(input, get_config(), agent=agent, work=work)
    name = Session.load(session).agent
    if agent is not None and agent != name:
        raise InputError(
            f"the session is agent {name!r}, not {agent!r}", path=session, field="agent"
        )

    def show(a, done, total, sent):
        typer.echo(f"{a}: {done}/{total} parts, {sent} B sent", err=True)

    live = LiveAgent(
        name, rate_b, realtime=rate is Rate.realtime, ack_timeout=ack_timeout, link=link,
        stop_after=drop_after,
    )  # fmt: skip
    summary = live.run(zenoh, session, connect, show if progress else None)
    typer.echo(json.dumps(summary | notes, indent=1))
