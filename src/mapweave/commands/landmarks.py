"""``mapweave landmarks SESSION [--json]``: list a session's landmarks.

Reads ``SESSION/landmarks.json`` (format ``mapweave.landmarks``, world frame; see
docs/session_format.md) with :func:`mapweave.perception.landmarks.load_landmarks` and prints a
rich table (kind, label/text, position, confidence, observations, keyframe; a landmark not
placed by LiDAR points has its ``source`` after its label, e.g. ``16 (triangulated)``) or JSON.
The JSON holds each landmark as in the file, less its descriptor (a long hash vector, not for
reading).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("landmarks")(landmarks_command)


def landmarks_command(
    session: Annotated[Path, typer.Argument(help="Session folder (from mapweave map).")],
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """List a session's landmarks: text signs, detected objects and fiducials (world frame)."""
    import json

    agent, landmarks = read_session_landmarks(session)
    if as_json:
        typer.echo(json.dumps(landmarks_doc(session, agent, landmarks), indent=2))
    else:
        _print_table(session, agent, landmarks)


def read_session_landmarks(session: Path) -> tuple[str, list]:
    """(agent, landmarks) of a session folder; InputError for a non-session folder, a missing
    or corrupt landmarks file."""
    from mapweave.errors import InputError
    from mapweave.perception.landmarks import load_landmarks
    from mapweave.pipeline.session import read_manifest

    manifest = read_manifest(session)
    path = session / "landmarks.json"
    if not path.is_file():
        raise InputError("session has no landmarks.json (written by mapweave map)", path=path)
    return str(manifest["agent"]), load_landmarks(path).landmarks


def landmarks_doc(session: Path, agent: str, landmarks: list) -> dict:
    from mapweave.perception.landmarks import landmark_to_dict

    rows = []
    for i, lm in enumerate(landmarks):
        d = landmark_to_dict(lm, i)
        d.pop("descriptor")
        rows.append(d)
    return {"session": str(session), "agent": agent, "landmarks": rows}


def _print_table(session: Path, agent: str, landmarks: list) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{len(landmarks)} landmarks of {agent} ({session})")
    for name in ("#", "kind", "label / text", "position (m)", "conf", "obs", "keyframe"):
        right = name in ("#", "conf", "obs", "keyframe")
        table.add_column(name, justify="right" if right else "left")
    for i, lm in enumerate(landmarks):
        label = f"{lm.label} / {lm.text!r}" if lm.text and lm.text != lm.label else lm.label
        if lm.source != "lidar":  # placed without LiDAR points in its box
            label += f" ({lm.source})"
        x, y, z = (float(v) for v in lm.position)
        table.add_row(
            str(i),
            lm.kind,
            label,
            f"{x:.2f}, {y:.2f}, {z:.2f}",
            f"{lm.confidence:.2f}",
            str(lm.observations),
            str(lm.keyframe),
        )
    Console().print(table)
