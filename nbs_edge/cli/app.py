"""Root typer app. Command groups live in their own modules and are attached here."""

from __future__ import annotations

import importlib

import typer

import nbs_edge
from nbs_edge import registry
from nbs_edge.errors import NbsEdgeError

app = typer.Typer(name="nbs-edge", help="Next Best Sense edge runtime.", no_args_is_help=True,
                  pretty_exceptions_enable=False)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"nbs-edge {nbs_edge.__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                       help="print the version and exit")) -> None:
    """Next Best Sense edge runtime."""

# (module, attribute, group name or None for top-level commands registered by the module itself)
_GROUPS: list[tuple[str, str | None]] = [
    ("nbs_edge.cli.config_cmd", "config"),
    ("nbs_edge.cli.devices_cmd", None),
    ("nbs_edge.cli.record_cmd", "record"),
    ("nbs_edge.cli.plan_cmd", "plan"),
    ("nbs_edge.cli.run_cmd", None),
    ("nbs_edge.cli.calibrate", "calibrate"),
    ("nbs_edge.cli.view_cmd", None),
    ("nbs_edge.cli.examples_cmd", None),
    ("nbs_edge.cli.doctor_cmd", None),
]


def _attach() -> None:
    for module_name, group in _GROUPS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # group not built yet
            raise
        if group is None:
            module.register(app)
        else:
            app.add_typer(module.app, name=group)
    for group, sub in registry.command_groups().items():  # what the twins contribute (nbs-edge sim ...)
        app.add_typer(sub, name=group)


_attach()


def main() -> None:
    """Console entry point: typed errors become one clear line and exit code 2."""
    try:
        app()
    except NbsEdgeError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise SystemExit(2) from None
