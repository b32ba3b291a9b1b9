"""Running `nbs-edge calibrate ...` in-process and reading its last-line JSON."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from typer.testing import CliRunner

from nbs_edge.cli.app import app

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "calibrate.toml"


def calibrate(*args: str) -> tuple[Any, dict[str, Any] | None]:
    """(click result, the JSON object printed last on stdout or None)."""
    res = CliRunner().invoke(app, ["calibrate", *map(str, args)])
    lines = [ln for ln in res.stdout.strip().splitlines() if ln.strip()]
    if "--json" in args:  # stdout holds the JSON document alone (tables and progress go to stderr)
        assert len(lines) <= 1 and all(ln.startswith("{") for ln in lines), res.stdout[-2000:]
    lines = [ln for ln in lines if ln.startswith("{")]
    return res, (json.loads(lines[-1]) if lines else None)


def example_config(tmp_path: Path, **sections: dict[str, Any]) -> Path:
    """examples/calibrate.toml with ``sections`` merged in (one level deep), written under tmp_path."""
    data = tomllib.loads(EXAMPLE.read_text())
    for k, v in sections.items():
        data[k] = {**data.get(k, {}), **v}
    p = tmp_path / "calibrate.toml"
    p.write_text(tomli_w.dumps(data))
    return p
