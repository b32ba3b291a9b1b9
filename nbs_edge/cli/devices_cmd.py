"""`nbs-edge devices`: every registered backend, whether it is usable here, and detected devices."""

from __future__ import annotations

import json
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from nbs_edge import registry


def backend_report() -> list[dict[str, Any]]:
    """Per backend: kind, type, real (a device driver) or twin, usable, detected devices, reason."""
    out = []
    for backend in registry.backends():
        res = registry.probe(backend)
        out.append({"kind": backend.kind, "type": backend.type, "real": backend.real, "usable": res.usable,
                    "devices": list(res.devices), "reason": res.reason, "extra": backend.extra})
    return out


def devices(as_json: bool = typer.Option(False, "--json", help="print JSON (one object per backend)")) -> None:
    """List every device backend with its availability and the devices it detects."""
    rows = backend_report()
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="nbs-edge device backends")
    for col in ("kind", "type", "real", "usable", "devices / reason"):
        table.add_column(col)
    for r in rows:
        detail = ", ".join(r["devices"]) if r["devices"] else (r["reason"] or ("none found" if r["real"] else ""))
        table.add_row(r["kind"], r["type"], "yes" if r["real"] else "twin",
                      "[green]yes[/]" if r["usable"] else "[red]no[/]", detail)
    Console().print(table)


def register(app: typer.Typer) -> None:
    app.command("devices")(devices)
