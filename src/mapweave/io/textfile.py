"""Reading a user's text file (configuration, trajectories, calibration, JSON metadata) safely.

:func:`read_text` reads at most :data:`TEXT_LIMIT` bytes, so an endless or huge input (a
device such as ``/dev/zero``, a pipe that never ends, a binary file named by mistake) is
refused with a message naming it instead of filling the memory, and every failure the
system or the decoder reports becomes an :class:`~mapweave.errors.InputError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

from mapweave.errors import InputError

#: The largest text file mapweave reads (256 MiB: a TUM trajectory of about 2.5 million
#: poses); its text inputs are far smaller.
TEXT_LIMIT = 256 * 2**20


def read_text(
    path: str | Path, *, what: str = "text file", limit: int | None = None, encoding="utf-8"
) -> str:
    """The text of ``path`` (``what`` names it in messages), at most ``limit`` bytes
    (default :data:`TEXT_LIMIT`).

    InputError (exit 2) when it is missing, a folder, unreadable, larger than ``limit`` (read
    no further than that) or not ``encoding`` text."""
    path = Path(path)
    limit = TEXT_LIMIT if limit is None else int(limit)
    try:
        with path.open("rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise InputError(f"no such {what}", path=path) from None
    except IsADirectoryError:
        raise InputError(f"is a folder; expected a {what}", path=path) from None
    except OSError as e:
        raise InputError(f"cannot read this {what} ({e.strerror or e})", path=path) from None
    if len(data) > limit:
        raise InputError(
            f"larger than {limit // 2**20} MiB (or endless: a device or pipe?); expected a {what}",
            path=path,
        )
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as e:
        raise InputError(
            f"not a {what}: byte {e.start} is not {encoding} text", path=path
        ) from None


def _size(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n >= 2**20 else f"{n} bytes"
