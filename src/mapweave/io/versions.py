"""Format versions of the files mapweave reads, checked in one place; JSON documents read safely.

Every reader of a versioned file calls :func:`check_format_version`: a version newer than the one
this build knows (a file from a later mapweave) is refused with a message naming the file, the
version found and the newest supported one, instead of being read as if it were current.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mapweave.errors import InputError


def check_format_version(
    found: Any,
    newest: int,
    *,
    path: str | Path | None,
    oldest: int | None = None,
    field: str = "format_version",
    what: str = "file",
) -> int:
    """``found`` as an int in ``[oldest, newest]`` (``oldest`` defaults to ``newest``).

    Guarantees: returns the version, or raises InputError(path, field) saying what was found and
    which versions this build reads -- "newer than this mapweave" for a future version.
    """
    oldest = newest if oldest is None else oldest
    supported = f"{newest}" if oldest == newest else f"{oldest} to {newest}"
    try:
        v = int(found)
        if v != found and not (isinstance(found, str) and found.strip().isdigit()):
            raise ValueError
    except (TypeError, ValueError):
        raise InputError(
            f"{what} has no valid {field} (found {found!r}; this mapweave reads {supported})",
            path=path,
            field=field,
        ) from None
    if v > newest:
        raise InputError(
            f"{what} {field} {v} is newer than this mapweave supports (newest supported: "
            f"{newest}); upgrade mapweave to read it",
            path=path,
            field=field,
        )
    if v < oldest:
        raise InputError(
            f"{what} {field} {v} is no longer supported (this mapweave reads {supported})",
            path=path,
            field=field,
        )
    return v


def read_json(path: str | Path, *, what: str = "JSON file") -> Any:
    """The parsed JSON document at ``path``.

    Guarantees: InputError(path) -- never a traceback -- for a missing, unreadable, non-UTF-8 or
    malformed file, with the line and column of a syntax error.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found", path=path)
    from mapweave.io.textfile import read_text

    text = read_text(path, what=what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(
            f"corrupt {what}: {e.msg} at line {e.lineno} column {e.colno}", path=path
        ) from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"unreadable {what} ({e})", path=path) from None
