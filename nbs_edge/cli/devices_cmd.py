"""`nbs-edge devices`: every registered backend, whether it is usable here, and detected devices."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from nbs_edge import registry


def devices() -> None:
    """List every device backend with its availability and the devices it detects."""
    table = Table(title="nbs-edge device backends")
    for col in ("kind", "type", "real", "usable", "devices / reason"):
        table.add_column(col)
    for backend in registry.backends():
        res = registry.probe(backend)
        detail = ", ".join(res.devices) if res.devices else (res.reason or ("none found" if backend.real else ""))
        table.add_row(backend.kind, backend.type, "yes" if backend.real else "twin",
                      "[green]yes[/]" if res.usable else "[red]no[/]", detail)
    Console().print(table)


def register(app: typer.Typer) -> None:
    app.command("devices")(devices)
