"""Which results files still describe the code: every ``bench/results/*.json`` with its commit and staleness.

    python -m bench.stale            (a table; exit 1 when a file is stale)
    python -m bench.stale --write    (also bench/results/INDEX.md)

A file is stale when it records no commit, its commit is not an ancestor of HEAD, a code tree changed since
(``bench.common.stale_reason``) or it was made with local changes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from bench.common import RESULTS_DIR, stale_reason


def recorded_commit(doc: Any) -> tuple[str | None, bool | None]:
    """(commit, dirty) of a results document: a dict's own, or its first row's (lists, ``rows``)."""
    candidates = [doc]
    if isinstance(doc, dict) and isinstance(doc.get("rows"), list) and doc["rows"]:
        candidates.append(doc["rows"][0])
    if isinstance(doc, list) and doc and isinstance(doc[0], dict):
        candidates.append(doc[0])
    for c in candidates:
        if isinstance(c, dict):
            commit = c.get("commit") or c.get("git_commit")
            if commit:
                return str(commit).removesuffix("-dirty"), bool(c.get("dirty")) or str(commit).endswith("-dirty")
    return None, None


def survey(folder: Path = RESULTS_DIR) -> list[dict[str, Any]]:
    """One row per results file: name, commit, reason (None: current)."""
    rows = []
    for path in sorted(folder.glob("*.json")):
        try:
            commit, dirty = recorded_commit(json.loads(path.read_text()))
            reason = stale_reason(commit, dirty)
        except ValueError as exc:
            commit, reason = None, f"not JSON: {exc}"
        rows.append({"file": path.name, "commit": commit, "stale": reason})
    return rows


def index_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["# Results files and whether they describe the current code", "",
             "Made by `python -m bench.stale --write`. A stale file's figures describe an older commit.", "",
             "| file | commit | status |", "|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['file']} | {(r['commit'] or '-')[:10]} | {('STALE: ' + r['stale']) if r['stale'] else 'current'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write bench/results/INDEX.md")
    args = ap.parse_args(argv)
    rows = survey()
    table = Table("file", "commit", "status")
    for r in rows:
        table.add_row(r["file"], (r["commit"] or "-")[:10], f"[red]STALE: {r['stale']}[/red]" if r["stale"] else "current")
    Console().print(table)
    if args.write:
        (RESULTS_DIR / "INDEX.md").write_text(index_markdown(rows))
    return 1 if any(r["stale"] for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
