"""`nbs-edge record info|recover`: inspect and repair session recordings."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from nbs_edge.errors import DataError
from nbs_edge.recording import SessionReader, recover

app = typer.Typer(help="Inspect and repair session recordings (MCAP).", no_args_is_help=True)


def _fail(exc: Exception) -> typer.Exit:
    typer.echo(f"error: {exc}", err=True)
    return typer.Exit(2)


@app.command("info")
def info(file: Path = typer.Argument(..., help="session MCAP file")) -> None:
    """Topics, message counts, time span and schemas; says whether the file was truncated."""
    try:
        reader = SessionReader(file)
    except DataError as exc:
        raise _fail(exc) from None
    console = Console(width=120)
    with reader:
        start, end = reader.time_span_ns
        table = Table(title=f"{file}")
        table.add_column("topic")
        table.add_column("schema")
        table.add_column("encoding")
        table.add_column("messages", justify="right")
        for t in reader.topic_info():
            table.add_row(t.topic, t.schema_name, t.encoding, str(t.count))
        console.print(table)
        console.print(f"messages: {reader.message_count}  time span: {start} .. {end} ns "
                      f"({reader.duration_s:.3f} s)")
        console.print("schemas: " + ", ".join(f"{name} ({enc})" for name, enc in sorted(reader.schemas.items())))
        meta = reader.metadata()
        if meta:
            console.print("metadata: " + ", ".join(f"{name} ({len(v)} keys)" for name, v in sorted(meta.items())))
        if reader.complete:
            console.print("status: complete")
        else:
            console.print(f"status: TRUNCATED ({reader.stop_reason}); recovered {reader.recovered} messages "
                          f"from complete chunks, {reader.lost_bytes} bytes after them lost; "
                          f"run 'nbs-edge record recover' to rewrite it")


@app.command("recover")
def recover_cmd(
    in_file: Path = typer.Argument(..., help="truncated or unfinished MCAP"),
    out_file: Path = typer.Argument(..., help="where to write the repaired file"),
    skip_corrupt: bool = typer.Option(False, "--skip-corrupt", help="skip corrupt chunks instead of failing"),
) -> None:
    """Rewrite a truncated file into a valid, indexed one (every complete chunk kept)."""
    try:
        stats = recover(in_file, out_file, skip_corrupt=skip_corrupt)
    except DataError as exc:
        raise _fail(exc) from None
    state = "was already complete" if stats.was_complete else f"was truncated ({stats.stop_reason})"
    typer.echo(f"{in_file} {state}; wrote {stats.messages} messages on {stats.channels} channels to {out_file}"
               f" ({stats.lost_bytes} bytes lost, {stats.corrupt_chunks} corrupt chunks skipped)")
