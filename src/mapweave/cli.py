"""The ``mapweave`` command line: a typer app whose commands live in :mod:`mapweave.commands`.

Each command is thin (parse, call the library, print). Heavy modules are imported inside the
command functions, so ``mapweave --help`` answers at once. Every :class:`MapweaveError` becomes a
one-line message and its exit code here, in :func:`main`, and nowhere else.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated

import typer

from mapweave import __version__
from mapweave.commands import COMMAND_MODULES

app = typer.Typer(
    name="mapweave",
    help="Collaborative semantic 3D mapping: odometry, semantic voxel maps, multi-agent fusion.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


class State:
    """Options shared by every command (set by the top-level callback)."""

    config_path: Path | None = None
    verbose: int = 0


state = State()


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
        int, typer.Option("--verbose", "-v", count=True, help="More log output.")
    ] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Only warnings and errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    state.config_path = config
    state.verbose = verbose
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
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


def get_config(overrides: dict | None = None):
    """The effective configuration: defaults, ``--config`` file, overrides, environment."""
    from mapweave.config import load_config

    return load_config(state.config_path, overrides)


for _module in COMMAND_MODULES:
    _module.register(app)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, turning mapweave errors into clean messages and exit codes."""
    from mapweave.errors import MapweaveError

    try:
        app(args=argv, standalone_mode=False)
    except MapweaveError as e:
        typer.secho(f"error: {e}", err=True, fg=typer.colors.RED)
        return e.exit_code
    except KeyboardInterrupt:
        typer.secho("interrupted", err=True)
        return 130
    except typer.Exit as e:
        return e.exit_code
    except typer.Abort:
        typer.secho("aborted", err=True)
        return 1
    except Exception as e:
        # Usage errors (unknown option, bad value): click's or typer's vendored click
        # exception, which can print itself; anything else is a bug and keeps its traceback.
        if callable(getattr(e, "show", None)) and isinstance(getattr(e, "exit_code", None), int):
            e.show()
            return e.exit_code
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
