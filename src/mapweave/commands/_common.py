"""What every command module shares: the top-level options' state, the effective configuration
and a progress bar.

It lives here, not in :mod:`mapweave.cli`, so that command modules never import the CLI: the
CLI imports the commands (to register them) and sets :data:`state` from its top-level callback;
the commands read it through :func:`get_config`. Only typer and the standard library are
imported at top level (``mapweave --help`` stays instant).
"""

from __future__ import annotations

from pathlib import Path


class State:
    """Options shared by every command (set by the top-level callback in :mod:`mapweave.cli`)."""

    config_path: Path | None = None
    verbose: int = 0


state = State()


def get_config(overrides: dict | None = None):
    """The effective configuration: defaults, ``--config`` file, overrides, environment."""
    from mapweave.config import load_config

    return load_config(state.config_path, overrides)


def progress_bar():
    """A context manager yielding ``progress(step, done, total)`` on a rich bar (one bar per
    step name; the bars vanish when it exits)."""
    from contextlib import contextmanager

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from mapweave.errors import raise_if_stopped

    @contextmanager
    def bar():
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            transient=True,
        ) as p:
            tasks: dict[str, int] = {}

            def prog(step, done, total):
                raise_if_stopped()  # a Ctrl-C that a C callback swallowed stops here
                if step not in tasks:
                    tasks[step] = p.add_task(step, total=total)
                p.update(tasks[step], completed=done, total=total)

            yield prog

    return bar()
