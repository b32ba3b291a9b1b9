"""`nbs-edge examples DIR`: copy the shipped example configs, the Foxglove layout, the systemd unit and
the udev rules into DIR (files already there are left alone unless --force)."""

from __future__ import annotations

from importlib import resources
from importlib.abc import Traversable
from pathlib import Path

import typer

from nbs_edge.errors import ConfigError

SHIPPED = {"examples": ("nbs_edge.examples", (".toml", ".json")),
           "systemd": ("nbs_edge.systemd", (".service", ".rules"))}


def shipped_files() -> list[tuple[str, Traversable]]:
    """(relative path, resource) of every shipped example, unit and rule file."""
    out: list[tuple[str, Traversable]] = []

    def walk(folder: Traversable, rel: str, suffixes: tuple[str, ...]) -> None:
        for item in sorted(folder.iterdir(), key=lambda t: t.name):
            if item.is_dir() and not item.name.startswith("__"):
                walk(item, f"{rel}/{item.name}", suffixes)
            elif item.is_file() and item.name.endswith(suffixes):
                out.append((f"{rel}/{item.name}", item))

    for name, (package, suffixes) in SHIPPED.items():
        walk(resources.files(package), name, suffixes)
    return out


def copy_examples(dest: Path, force: bool = False) -> tuple[list[Path], list[Path]]:
    """(written, skipped because present) under ``dest``; ConfigError when dest is a file."""
    if dest.exists() and not dest.is_dir():
        raise ConfigError(f"{dest}: exists and is not a folder")
    written, skipped = [], []
    for rel, item in shipped_files():
        target = dest / rel
        if target.exists() and not force:
            skipped.append(target)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(item.read_bytes())
        written.append(target)
    return written, skipped


def examples(dest: Path = typer.Argument(..., help="folder to copy them into (created if needed)"),
             force: bool = typer.Option(False, "--force", help="overwrite files that are already there")) -> None:
    """Copy the example configs, the Foxglove layout, the systemd unit and the udev rules into DEST."""
    try:
        written, skipped = copy_examples(dest, force)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    for p in written:
        typer.echo(f"wrote {p}")
    for p in skipped:
        typer.echo(f"kept {p} (already there; --force overwrites)")


def register(app: typer.Typer) -> None:
    app.command("examples")(examples)
