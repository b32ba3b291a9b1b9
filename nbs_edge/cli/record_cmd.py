"""`nbs-edge record info|recover`: inspect and repair session recordings."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from nbs_edge.errors import DataError
from nbs_edge.recording import SessionReader, recover

app = typer.Typer(help="Inspect and repair session recordings (MCAP).", no_args_is_help=True)


def _fail(exc: Exception) -> typer.Exit:
    typer.echo(f"error: {exc}", err=True)
    return typer.Exit(2)


def _wall(t_ns: int) -> str:
    return dt.datetime.fromtimestamp(t_ns / 1e9, dt.UTC).isoformat(timespec="milliseconds")


def info_dict(reader: SessionReader) -> dict[str, Any]:
    """What ``record info --json`` prints (after :meth:`SessionReader.verify`)."""
    start, end = reader.time_span_ns
    w0, w1 = reader.wall_time_span_ns
    return {"file": str(reader.path), "complete": reader.complete, "messages": reader.message_count,
            "recovered": reader.recovered, "start_ns": start, "end_ns": end, "duration_s": reader.duration_s,
            "start_utc": _wall(w0) if reader.clock_offset_ns else None,
            "end_utc": _wall(w1) if reader.clock_offset_ns else None,
            "topics": [{"topic": t.topic, "schema": t.schema_name, "encoding": t.encoding, "messages": t.count}
                       for t in reader.topic_info()],
            "schemas": reader.schemas, "metadata": reader.metadata(),
            "damage": [{"offset": d.offset, "length": d.length, "what": d.what, "lost_messages": d.lost_messages}
                       for d in reader.damage],
            "status": status_lines(reader)}


@app.command("info")
def info(file: Path = typer.Argument(..., help="session MCAP file"),
         as_json: bool = typer.Option(False, "--json", help="print JSON (topics, counts, span, metadata, status)")) -> None:
    """Topics, message counts, time span and schemas; says whether the file was truncated."""
    try:
        reader = SessionReader(file, skip_corrupt=True)  # report damage rather than stop at it
    except DataError as exc:
        raise _fail(exc) from None
    if as_json:
        with reader:
            reader.verify()
            typer.echo(json.dumps(info_dict(reader), indent=2))
        return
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
        wall = (f", {_wall(reader.wall_time_span_ns[0])} .. {_wall(reader.wall_time_span_ns[1])}"
                if reader.clock_offset_ns else "")
        console.print(f"messages: {reader.message_count}  time span: {start} .. {end} ns "
                      f"({reader.duration_s:.3f} s{wall})")
        console.print("schemas: " + ", ".join(f"{name} ({enc})" for name, enc in sorted(reader.schemas.items())))
        meta = reader.metadata()
        if meta:
            console.print("metadata: " + ", ".join(f"{name} ({len(v)} keys)" for name, v in sorted(meta.items())))
        reader.verify()
        for line in status_lines(reader):
            console.print(line, soft_wrap=True)


def _damage_text(reader: SessionReader) -> str:
    parts = []
    for d in reader.damage:
        lost = "messages lost: unknown" if d.lost_messages is None else f"{d.lost_messages} messages lost"
        parts.append(f"offset {d.offset} ({d.length} bytes, {d.what}; {lost})")
    return "; ".join(parts)


def status_lines(reader: SessionReader) -> list[str]:
    """The status report of ``record info``: complete / CORRUPT / TRUNCATED, in lost messages."""
    layout = reader.layout
    hint = "run 'nbs-edge record recover' to rewrite it with every intact message"
    lines = []
    if reader.damage:
        lost = layout.lost_messages
        lost_text = "an unknown number of" if lost is None else str(lost)
        lines.append(f"status: CORRUPT: {len(reader.damage)} damaged region(s), {lost_text} messages lost, "
                     f"{reader.recovered} readable; {hint}")
        lines.append("damage: " + _damage_text(reader))
    if reader.complete:
        if not reader.damage:
            lines.append(f"status: complete ({len(layout.chunks)} chunks, every CRC verified)")
        return lines
    if layout.data_section_ended:
        tail = f"recovered all {reader.recovered} messages of its data section, 0 messages lost"
    elif reader.stop_reason.startswith(("torn", "incomplete record (opcode 0x06)")):
        tail = f"recovered {reader.recovered} messages; the messages of the cut chunk are lost (count unknown)"
    else:
        tail = (f"recovered {reader.recovered} messages; any written after offset {layout.valid_until} "
                "are lost")
    lines.append(f"status: TRUNCATED ({reader.stop_reason}); {tail}; {hint}")
    return lines


@app.command("recover")
def recover_cmd(
    in_file: Path = typer.Argument(..., help="truncated or unfinished MCAP"),
    out_file: Path = typer.Argument(..., help="where to write the repaired file"),
    skip_corrupt: bool = typer.Option(True, "--skip-corrupt/--fail-on-corrupt",
                                      help="skip corrupt chunks (default) or fail on the first one"),
) -> None:
    """Rewrite a truncated, unfinished or damaged file into a valid, indexed one (every intact message kept)."""
    try:
        stats = recover(in_file, out_file, skip_corrupt=skip_corrupt)
    except DataError as exc:
        raise _fail(exc) from None
    state = "was complete" if stats.was_complete else f"was truncated ({stats.stop_reason})"
    lost = "an unknown number of" if stats.lost_messages is None else str(stats.lost_messages)
    damage = f"; {stats.corrupt_chunks} damaged region(s) skipped, {lost} messages lost there" \
        if stats.corrupt_chunks else ""
    tail = "; messages after the cut are missing" if stats.tail_lost else ""
    typer.echo(f"{in_file} {state}; wrote {stats.messages} messages on {stats.channels} channels to {out_file}"
               f"{damage}{tail}")
