"""`nbs-edge config show|check`."""

from __future__ import annotations

from pathlib import Path

import typer

from nbs_edge.config import config_to_toml, load_config
from nbs_edge.errors import ConfigError

app = typer.Typer(help="Show or validate the runtime configuration.", no_args_is_help=True)


@app.command("show")
def show(config: Path | None = typer.Option(None, "--config", "-c", help="TOML file (defaults when absent)")) -> None:
    """Print the effective config (file merged over defaults) as TOML."""
    try:
        cfg = load_config(config)
    except ConfigError as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(2) from None
    typer.echo(config_to_toml(cfg))


@app.command("check")
def check(file: Path = typer.Argument(..., help="TOML file to validate")) -> None:
    """Validate a config file; exit 2 with every problem listed."""
    try:
        load_config(file)
    except ConfigError as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(2) from None
    typer.echo(f"{file}: ok")
