"""``mapweave config dump``: print the effective configuration."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    config_app = typer.Typer(help="Inspect the configuration.", no_args_is_help=True)

    @config_app.command("dump")
    def dump() -> None:
        """Print the effective configuration (defaults, --config file, MAPWEAVE__* env) as YAML."""
        from mapweave.commands._common import get_config
        from mapweave.config import dump_config

        typer.echo(dump_config(get_config()), nl=False)

    app.add_typer(config_app, name="config")
