"""What the case modules are written with: :func:`C` (a case from its command line), the common
inputs, checks a case may add, and steps shared by several commands' cases."""

from __future__ import annotations

import json
import os
import re
import shlex
from collections.abc import Callable

from bench.faults.case import Case, Step
from bench.faults.runner import Workspace
from bench.faults.steps import data, edit_json, text, use

W = "{ws}"
SEQ, SESS, RUN = use("agent/seq"), use("sess"), use("run")
NAN_ROW = "0.5 nan 0 0 0 0 0 1\n"


def C(name: str, line: str, *make: Step, expect: str | tuple[str, ...] = (), **kw) -> Case:
    """A case from its command line as typed (split like a shell; ``{ws}`` is the workspace)
    and the steps that make its inputs."""
    expect = (expect,) if isinstance(expect, str) else tuple(expect)
    return Case(name, tuple(shlex.split(line)), make, expect=expect, **kw)


def folder_complete(rel: str, marker: str) -> Callable[[Workspace, str], list[str]]:
    """A check: ``rel`` was written and holds ``marker`` (its manifest / summary)."""

    def check(ws: Workspace, out: str) -> list[str]:
        return [] if ws.path(rel).joinpath(marker).is_file() else [f"{rel}/{marker} not written"]

    return check


def json_has(rel: str, *keys: str) -> Callable[[Workspace, str], list[str]]:
    """A check: the JSON file ``rel`` holds the nested key path ``keys``."""

    def check(ws: Workspace, out: str) -> list[str]:
        try:
            doc = json.loads(ws.path(rel).read_text())
            for k in keys:
                doc = doc[k]
        except (OSError, ValueError, KeyError, TypeError):
            return [f"{rel} lacks {'.'.join(keys)}"]
        return []

    return check


def token_url(ws: Workspace, out: str) -> list[str]:
    """A check: the printed URL carries a token path (``http://HOST:PORT/TOKEN/``)."""
    if re.search(r"http://[^/\s]+:\d+/[A-Za-z0-9_-]{16,}", out):
        return []
    return ["the printed URL has no token"]


def manifest_edit(fn) -> Step:
    return edit_json("sess/manifest.json", fn)


def set_keyframe(doc, key, value):
    doc["keyframes"][0][key] = value


def common_path_cases(cmd: str, after: str = "", what: str = "") -> list[Case]:
    """The input of ``cmd`` missing, empty, or garbage (``what``: its suffix)."""
    p = cmd.replace(" ", "-")
    return [
        C(f"{p}-missing-input", f"{cmd} {W}/nope{what} {after}", expect=f"nope{what}"),
        C(
            f"{p}-empty-file",
            f"{cmd} {W}/empty{what} {after}",
            text(f"empty{what}", ""),
            expect=f"empty{what}",
        ),
        C(
            f"{p}-garbage-file",
            f"{cmd} {W}/junk{what} {after}",
            data(f"junk{what}", os.urandom(3000)),
            expect=f"junk{what}",
        ),
    ]


def ascii_pcd(fields: str, rows: str, points: int | None = None) -> str:
    """An ascii PCD of float ``fields`` ("x y z") holding ``rows``; its header says ``points``
    (default: the number of rows; a different number makes a header that lies)."""
    n = rows.count("\n") if points is None else points
    k = len(fields.split())
    size, kind, count = " ".join("4" * k), " ".join("F" * k), " ".join("1" * k)
    return (
        f"VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {kind}\nCOUNT {count}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n" + rows
    )


def nan_pcd(rel: str) -> Step:
    """An ascii PCD of a few points, one of them NaN."""
    body = "".join(f"{x} {y} 0\n" for x in range(5) for y in range(5)) + "nan 1 0\n"
    return text(rel, ascii_pcd("x y z", body))


def nan_intensity_pcd(rel: str) -> Step:
    """An ascii PCD with intensity: a grid of points, a NaN point and a NaN intensity."""
    rows = (
        "".join(f"{x} {y} 0 20\n" for x in range(6) for y in range(6))
        + "nan 1 0 250\n1 nan 0 nan\n"
    )
    return text(rel, ascii_pcd("x y z intensity", rows))
