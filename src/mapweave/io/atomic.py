"""Atomic file writing: temp file in the same folder, fsync, rename.

A reader never sees a half-written file, and an existing file is replaced only once the new
content is complete. Folders are made atomic by :func:`atomic_dir` (build in a sibling temp
folder, then rename into place); each gets a marker file naming its format
(:mod:`mapweave.io.outputs`), and temp names carry the writer's PID so that a later run can
clean what a killed one left.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from mapweave.errors import raise_if_stopped
from mapweave.io.outputs import (
    FOLDER,
    MARKER,
    OutputKind,
    check_replaceable,
    clean_stale,
    marker_text,
    old_name,
    temp_prefix,
)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temp file beside ``path``; on success it is fsynced and renamed to ``path``."""
    if "w" not in mode:
        raise ValueError("atomic_open is for writing")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(path), suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        raise_if_stopped()  # an interrupt a C callback swallowed: commit nothing
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def atomic_write_npz(path: str | Path, *, compresslevel: int = 1, **arrays) -> None:
    """``numpy.savez_compressed`` written atomically, deflated at ``compresslevel``.

    An ordinary ``.npz`` (``numpy.load`` reads it). Level 1 rather than numpy's 6: on the default
    demo's submap files it costs 5.6x less CPU for files 25 % larger (level 6 spent 18 s of each
    agent's 21 s session write). ``compresslevel=6`` writes what ``numpy.savez_compressed``
    does, for files written once and kept (global maps, datasets, label exports)."""
    import zipfile

    import numpy as np

    with (
        atomic_open(path, "wb") as f,
        zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED, compresslevel=compresslevel) as z,
    ):
        for name, value in arrays.items():
            with z.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def write_marker(folder: str | Path, kind: OutputKind) -> None:
    """``folder/.mapweave.json`` naming ``kind``'s format and version (written atomically).

    Here rather than in :mod:`mapweave.io.outputs` (which says what the marker holds) so that
    the output rules need no writer: outputs is below atomic, not in a circle with it."""
    atomic_write_text(Path(folder) / MARKER, marker_text(kind))


@contextlib.contextmanager
def atomic_dir(
    path: str | Path, *, kind: OutputKind = FOLDER, overwrite: bool = False
) -> Iterator[Path]:
    """Build a folder in a temp sibling and rename it to ``path`` when the block succeeds.

    The folder gets the marker file of ``kind`` first (:data:`mapweave.io.outputs.MARKER`:
    format and version), so mapweave can tell later that it wrote it. With ``overwrite`` an
    existing folder is replaced (after the new one is complete), but only when it is empty or
    mapweave wrote it as ``kind`` (:func:`mapweave.io.outputs.check_replaceable`); otherwise
    an existing folder is an error raised before any work starts. Stale temp siblings of
    ``path`` left by a killed process are cleaned first (:func:`mapweave.io.outputs.clean_stale`).
    """
    from mapweave.errors import InputError

    path = Path(path)
    clean_stale(path)
    if path.exists() and not overwrite:
        raise InputError("output folder already exists (use --overwrite to replace it)", path=path)
    if path.exists():
        if not path.is_dir():
            raise InputError("exists and is not a folder", path=path)
        check_replaceable(path, kind)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=temp_prefix(path), suffix=".tmp"))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; give what mkdir would
    try:
        write_marker(tmp, kind)
        yield tmp
        raise_if_stopped()  # an interrupt a C callback swallowed: commit nothing
        if path.exists():
            old = old_name(path)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
