"""One exception family for the whole library.

Library code raises these; the CLI turns any ``MapweaveError`` into a one-line message and a
non-zero exit code in a single place (:func:`mapweave.cli.main`). Messages name the file, the
field and what was expected, so a user can fix the input without reading a traceback.
"""

from __future__ import annotations

import re
from pathlib import Path


class MapweaveError(Exception):
    """Base of every error mapweave raises on purpose.

    Exit codes (:func:`mapweave.cli.main`): 2 for anything the user can fix (input, options,
    configuration, a missing optional package: this class and :class:`InputError`,
    :class:`ConfigError`), 3 when a stage cannot produce a trustworthy result
    (:class:`ProcessingError`). 1 is left to crashes (an uncaught exception, a traceback) and
    130 / 143 to SIGINT / SIGTERM.
    """

    exit_code = 2

    def __str__(self) -> str:
        return plain_numbers(super().__str__())


#: numpy's scalar reprs (numpy >= 2), e.g. ``np.float64(0.5)``, ``np.True_``, ``np.str_('a')``.
_NUMPY_REPR = re.compile(r"np\.(?:float|int|uint|complex|longdouble|str_|bytes_)\d*\(([^()]*)\)")
_NUMPY_BOOL = re.compile(r"np\.(True|False)_")


def plain_numbers(text: str) -> str:
    """``text`` with numpy scalar reprs written as plain values: ``np.float64(0.5)`` -> ``0.5``.

    A message that formats a numpy scalar with ``!r`` (or a tuple / list of them) reads as
    the number, wherever the message is shown (the CLI, the UI's status panel, logs).
    """
    return _NUMPY_BOOL.sub(r"\1", _NUMPY_REPR.sub(r"\1", text))


class InputError(MapweaveError):
    """Input data is missing, malformed or inconsistent.

    ``path`` is the offending file (or folder) and ``field`` the part of it that is wrong.
    """

    exit_code = 2

    def __init__(self, message: str, *, path: str | Path | None = None, field: str | None = None):
        self.path = None if path is None else Path(path)
        self.field = field
        where = ""
        if self.path is not None:
            where = f"{self.path}"
            if field:
                where += f" [{field}]"
            where += ": "
        elif field:
            where = f"[{field}]: "
        super().__init__(where + message)
        self.bare_message = plain_numbers(message)


class CalibrationError(InputError):
    """Calibration (intrinsics, extrinsics) is missing or malformed."""


class ConfigError(MapweaveError):
    """A configuration file or override is invalid."""

    exit_code = 2


class ProcessingError(MapweaveError):
    """A stage could not produce a trustworthy result (e.g. registration diverged)."""

    exit_code = 3


#: The stop signal (SIGINT / SIGTERM number) the CLI received, if any (:func:`request_stop`).
_stop: list[int] = []


def request_stop(signum: int) -> None:
    """Remember that the process was asked to stop (the CLI's signal handler calls this).

    The handler also raises KeyboardInterrupt, but a signal that lands inside a C callback
    (numba's JIT cache hook, a ctypes callback, a ``__del__``) has that exception printed and
    swallowed there, and the command would run on to the end. :func:`raise_if_stopped` at
    the progress updates and before every atomic commit stops it after all."""
    if not _stop:
        _stop.append(int(signum))


def stop_requested() -> int | None:
    """The stop signal received since :func:`clear_stop`, else None."""
    return _stop[0] if _stop else None


def raise_if_stopped() -> None:
    """Raise KeyboardInterrupt when a stop was requested: an interrupted command commits no
    output, even when the first KeyboardInterrupt was swallowed."""
    if _stop:
        raise KeyboardInterrupt


def clear_stop() -> None:
    _stop.clear()
