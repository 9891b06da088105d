"""The ``mapweave`` command line: a typer app whose commands live in :mod:`mapweave.commands`.

Each command is thin (parse, call the library, print). Heavy modules are imported inside the
command functions, so ``mapweave --help`` answers at once. This module imports the commands,
never the reverse: what they share (the top-level options' ``state``, ``get_config``) lives in
:mod:`mapweave.commands._common`, filled in by the callback here. Every :class:`MapweaveError`
becomes a one-line message and its exit code here, in :func:`main`, and nowhere else.
"""

from __future__ import annotations

import logging
import re
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer

from mapweave import __version__
from mapweave.commands import COMMAND_MODULES
from mapweave.commands._common import state
from mapweave.errors import clear_stop, request_stop

app = typer.Typer(
    name="mapweave",
    help="Collaborative semantic 3D mapping: odometry, semantic voxel maps, multi-agent fusion.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"mapweave {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="YAML configuration file.")
    ] = None,
    verbose: Annotated[
        int,
        typer.Option(
            "--verbose",
            "-v",
            count=True,
            metavar="",  # a counted flag takes no value: help shows no <int>
            show_default=False,
            help="Debug messages too (-v; -vv is the same).",
        ),
    ] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Only warnings and errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    state.config_path = config
    state.verbose = verbose
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    setup_logging(level)


def setup_logging(level: int) -> None:
    from rich.logging import RichHandler

    root = logging.getLogger("mapweave")
    root.handlers.clear()
    handler = RichHandler(show_path=False, show_time=False, markup=False)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root.addHandler(handler)
    root.setLevel(level)
    root.propagate = False


for _module in COMMAND_MODULES:
    _module.register(app)


#: Signals that stop a command cleanly: the message printed and the exit code is 128 + signal.
STOP_SIGNALS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}


#: Python code that C calls back into (llvmlite's JIT cache hooks, run while numba compiles,
#: and the numba code they call): an exception raised there is printed with a traceback and
#: dropped, so the stop handler only records the signal, and the next progress update or
#: atomic commit raises it.
_IN_C_CALLBACK = re.compile(r"[/\\]llvmlite[/\\]binding[/\\]")


def _in_c_callback(frame) -> bool:
    """Whether ``frame`` or a caller is in llvmlite's binding: then the handler may be running
    inside a ctypes callback (numba code it calls included), where a raise is dropped."""
    while frame is not None:
        if _IN_C_CALLBACK.search(frame.f_code.co_filename):
            return True
        frame = getattr(frame, "f_back", None)
    return False


def _install_stop_handlers(received: list[int]) -> dict:
    """Make SIGINT and SIGTERM raise KeyboardInterrupt and remember which one came first.

    KeyboardInterrupt unwinds the command (``finally`` blocks and atomic writers clean up) for
    both signals. Signals the parent set to be ignored stay ignored (``nohup``, ``cmd &``).
    Returns the previous handlers for :func:`_restore_handlers`; a no-op off the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}

    def on_signal(signum, frame):
        received.append(signum)
        request_stop(signum)  # raised again at progress updates and commits
        if _in_c_callback(frame):
            return  # raised here it would be printed as a traceback and swallowed
        raise KeyboardInterrupt

    previous = {}
    for sig in STOP_SIGNALS:
        old = signal.getsignal(sig)
        if old is not signal.SIG_IGN:
            previous[sig] = old
            signal.signal(sig, on_signal)
    return previous


def _restore_handlers(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def _run(argv: list[str] | None) -> int:
    """The app's exit code: 0, a ``typer.Exit`` code, a usage error's 2, a MapweaveError's.

    An OSError about a file is a user error (2, one line). Raises KeyboardInterrupt when
    interrupted outside a command, and keeps the traceback of anything else (a bug: exit 1).
    """
    from mapweave.errors import MapweaveError

    try:
        # standalone_mode=False: typer returns the code of typer.Exit (130 for a
        # KeyboardInterrupt it caught) instead of calling sys.exit, and raises the rest.
        rc = app(args=argv, standalone_mode=False)
    except MapweaveError as e:
        typer.secho(f"error: {e}", err=True, fg=typer.colors.RED)
        return e.exit_code
    except typer.Exit as e:
        return e.exit_code
    except typer.Abort:
        typer.secho("aborted", err=True)
        return 130
    except OSError as e:
        # The system refused a file (no permission, no space, not a folder...): the user can
        # fix that; the traceback is kept for -v. Without a file name it may be a bug: raise.
        if e.filename is None:
            raise
        logging.getLogger("mapweave").debug("OSError", exc_info=True)
        typer.secho(f"error: {e.filename}: {e.strerror}", err=True, fg=typer.colors.RED)
        return 2
    except Exception as e:
        # Usage errors (unknown option, bad value): typer's vendored click exception, which
        # can print itself; anything else is a bug and keeps its traceback.
        if callable(getattr(e, "show", None)) and isinstance(getattr(e, "exit_code", None), int):
            e.show()
            return e.exit_code
        raise
    # A command returns None; an int here is a typer.Exit code (bool is no exit code).
    return rc if isinstance(rc, int) and not isinstance(rc, bool) else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning mapweave errors into clean messages and exit codes.

    Exit codes: 0 success, 2 bad input or usage, 3 processing failed, 130 interrupted
    (SIGINT, Ctrl-C), 143 terminated (SIGTERM), each signal with one line on stderr; 1 only
    for a crash (a traceback). A command that catches the interrupt to shut down (``ui``)
    still exits 130.
    """
    received: list[int] = []
    clear_stop()
    previous = _install_stop_handlers(received)
    try:
        rc = _run(argv)
    except KeyboardInterrupt:
        rc = 130
        received.append(received[0] if received else signal.SIGINT)
    finally:
        _restore_handlers(previous)
        clear_stop()
    if received:
        sig = signal.Signals(received[0])
        typer.secho(STOP_SIGNALS.get(sig, sig.name), err=True)
        return 128 + int(sig)
    return rc


def entry() -> int:
    """The process entry (the ``mapweave`` script, ``python -m mapweave``): :func:`main`, and
    once a stop signal has ended the command, further SIGINT / SIGTERM are ignored while the
    interpreter shuts down. A second delivery of the signal then (seen in 1 of about 50
    interrupted runs under load, re-raised late; LLVM's own signal handlers, which numba's JIT
    registers, are the suspect) would otherwise kill the process by the signal after it had
    cleaned up and said "interrupted" (exit -2 instead of 130)."""
    rc = main()
    if rc in (128 + int(signal.SIGINT), 128 + int(signal.SIGTERM)):
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
    return rc


if __name__ == "__main__":
    sys.exit(entry())
