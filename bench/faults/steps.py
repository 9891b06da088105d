"""Steps: each returns a function of the workspace that builds part of a case's inputs (links to
fixtures, then edits that replace files, never writing through a link to a fixture)."""

from __future__ import annotations

import io
import json
import os
import shlex
import shutil
import subprocess
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from bench.faults.case import Step
from bench.faults.runner import Workspace, entry_command


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system
        shutil.copy2(src, dst)


def _link_tree(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst, copy_function=_link_or_copy)
    else:
        _link_or_copy(src, dst)


def replace_file(path: Path, data: bytes) -> None:
    """Write ``data`` to a NEW file at ``path`` (never through a hard link to a fixture)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_file() or path.is_symlink():
        path.unlink()
    path.write_bytes(data)


def use(name: str, as_: str | None = None) -> Step:
    """Link fixture ``name`` into the workspace (as ``as_``)."""
    return lambda ws: _link_tree(ws.fx[name], ws.path(as_ or Path(name).name))


def text(rel: str, content: str) -> Step:
    return lambda ws: replace_file(ws.path(rel), content.encode())


def data(rel: str, content: bytes) -> Step:
    return lambda ws: replace_file(ws.path(rel), content)


def mkdir(rel: str, files: Iterable[str] = ()) -> Step:
    """A folder (with empty ``files`` in it)."""

    def step(ws: Workspace) -> None:
        ws.path(rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            replace_file(ws.path(rel) / f, b"user data\n")

    return step


def delete(rel: str) -> Step:
    def step(ws: Workspace) -> None:
        p = ws.path(rel)
        shutil.rmtree(p) if p.is_dir() else p.unlink()

    return step


def truncate(rel: str, keep: float | int = 0.5) -> Step:
    """Cut a file to ``keep`` bytes (int) or that fraction of its size (float)."""

    def step(ws: Workspace) -> None:
        raw = ws.path(rel).read_bytes()
        n = keep if isinstance(keep, int) else int(len(raw) * keep)
        replace_file(ws.path(rel), raw[:n])

    return step


def append(rel: str, extra: bytes) -> Step:
    return lambda ws: replace_file(ws.path(rel), ws.path(rel).read_bytes() + extra)


def edit_text(rel: str, fn: Callable[[str], str]) -> Step:
    return lambda ws: replace_file(ws.path(rel), fn(ws.path(rel).read_text()).encode())


def edit_json(rel: str, fn: Callable[[object], object]) -> Step:
    """Replace a JSON file by ``fn(doc)`` (``fn`` may change ``doc`` in place and return None)."""

    def step(ws: Workspace) -> None:
        doc = json.loads(ws.path(rel).read_text())
        new = fn(doc)
        body = json.dumps(doc if new is None else new, indent=1, allow_nan=True)
        replace_file(ws.path(rel), body.encode())

    return step


def edit_npz(rel: str, fn: Callable[[dict], dict]) -> Step:
    """Replace an .npz by ``fn(arrays)`` (a dict of numpy arrays)."""

    def step(ws: Workspace) -> None:
        import numpy as np

        with np.load(ws.path(rel), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        buf = io.BytesIO()
        np.savez(buf, **fn(arrays))
        replace_file(ws.path(rel), buf.getvalue())

    return step


def symlink(rel: str, target: str) -> Step:
    """``rel`` becomes a symbolic link to ``target`` (``{ws}`` = the workspace)."""

    def step(ws: Workspace) -> None:
        p = ws.path(rel)
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        p.parent.mkdir(parents=True, exist_ok=True)
        p.symlink_to(target.replace("{ws}", str(ws.root)))

    return step


def stale(rel: str) -> Step:
    """A temp folder as a process killed by ``kill -9`` left it (a day old, a dead PID)."""

    def step(ws: Workspace) -> None:
        p = ws.path(rel)
        p.mkdir(parents=True)
        (p / "half.npz").write_bytes(b"PK\x03\x04 half-written")
        old = time.time() - 86400
        for q in (p / "half.npz", p):
            os.utime(q, (old, old))

    return step


def killed(line: str, when: str, timeout: float = 60.0) -> Step:
    """Run ``mapweave LINE`` and ``kill -9`` it once the workspace glob ``when`` matches (what
    a crash or an OOM kill leaves behind)."""

    def step(ws: Workspace) -> None:
        argv = shlex.split(line.replace("{ws}", str(ws.root)))
        proc = subprocess.Popen(
            [*entry_command(), *argv],
            cwd=ws.root,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        t0 = time.monotonic()
        while proc.poll() is None and not any(ws.root.glob(when)):
            if time.monotonic() - t0 > timeout:
                break
            time.sleep(0.05)
        proc.kill()
        proc.wait()
        if not any(ws.root.glob(when)):
            raise RuntimeError(f"`mapweave {line}` left no {when} to clean up")

    return step


def bound_port(port: int) -> Step:
    """Hold ``port`` on 127.0.0.1 while the command runs (a port already in use)."""

    def step(ws: Workspace) -> None:
        import socket

        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen(1)
        ws.keep.append(s)

    return step
