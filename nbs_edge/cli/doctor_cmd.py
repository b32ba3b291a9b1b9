"""`nbs-edge doctor`: check this host against the config (udev rules, USB devices, the arm's address,
disk space, CPU kernel and threads, extras, calibration files) and print what to fix."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from nbs_edge.cli.doctor_checks import run_checks
from nbs_edge.config import load_config
from nbs_edge.errors import NbsEdgeError

STYLE = {"ok": "[green]ok[/]", "warn": "[yellow]warn[/]", "fail": "[red]FAIL[/]", "skip": "[dim]-[/]"}


def doctor(config: Path | None = typer.Option(None, "--config", "-c", help="the cell's TOML config"),
           runs_dir: Path | None = typer.Option(None, "--runs-dir", help="where sessions will be written "
                                                "(default supervisor.out_dir)"),
           timeout_s: float = typer.Option(2.0, "--timeout", help="seconds the arm's TCP connect may take"),
           as_json: bool = typer.Option(False, "--json", help="print JSON")) -> None:
    """Check the host against the config and print what to fix; exit 1 when a check fails."""
    try:
        cfg = load_config(config)
        checks = run_checks(cfg, runs_dir, timeout_s)
    except NbsEdgeError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    failed = [c for c in checks if c.status == "fail"]
    if as_json:
        typer.echo(json.dumps([c.as_dict() for c in checks], indent=2))
    else:
        table = Table(title=f"nbs-edge doctor ({config or 'default config'})")
        for col in ("check", "", "finding", "to fix"):
            table.add_column(col)
        for c in checks:
            table.add_row(escape(c.name), STYLE[c.status], escape(c.detail),
                          escape(c.fix) if c.status in ("fail", "warn") else "")
        Console(width=160).print(table)
        typer.echo(f"{len(failed)} check(s) failed" if failed else "ready: no check failed")
    raise typer.Exit(1 if failed else 0)


def register(app: typer.Typer) -> None:
    app.command("doctor")(doctor)
