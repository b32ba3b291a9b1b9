"""The fault matrix of issue 18: every fault injected against the twins on tiny configs, one row each.

    python -m bench.faults [--quick] [--only NAME ...] [--jobs N] [--work DIR] [--list]

Each case injects one fault (a damaged checkpoint, a full disk, a corrupt chunk, a secret in the run
folder, a lost cyclic session, signals, CLI misuse, twin abuse, wrong wire types, a silent camera, a
failed move, an arm fault, a lost connection, kill -9 at several phases, truncated recordings, a bad
model file, 10k fuzzed Kortex frames), runs what meets it, and records: what was injected, the exit
code, whether the arm was stopped first, the messages recovered against the independent ``mcap``
reader, the views and touches lost (recorded before vs after), and held / broke (bench/faults_logic.py).

Writes ``bench/results/faults.json`` and ``faults.md`` (``faults.png``; ``--quick``: ``faults_quick.*``; ``--only``
writes nothing unless ``--name`` is given). ``--jobs N`` runs independent cases in N processes: each
row's seconds are then measured under that contention, and the machine load is in the results.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from bench.common import RESULTS_DIR, provenance, write_results
from bench.faults_harness import CASES, Case, run_case
from bench.faults_logic import FaultRow, summary
from bench.faults_report import write_markdown, write_plot

CASE_MODULES = ("bench.faults_resume", "bench.faults_storage", "bench.faults_recording", "bench.faults_kortex",
                "bench.faults_signals", "bench.faults_cli", "bench.faults_devices")


def load_cases() -> list[Case]:
    import importlib

    for m in CASE_MODULES:
        importlib.import_module(m)
    return list(CASES)


def select(cases: list[Case], quick: bool, only: list[str] | None) -> list[Case]:
    if only:
        chosen = [c for c in cases if any(o in c.name for o in only)]
        if not chosen:
            raise SystemExit(f"no fault case matches {only}; --list shows them")
        return chosen
    return [c for c in cases if c.quick] if quick else cases


def _run_by_name(name: str, work_root: str) -> FaultRow:
    """Pool worker: run the case called ``name`` (the registry is rebuilt in the worker)."""
    by_name = {c.name: c for c in load_cases()}
    return run_case(by_name[name], Path(work_root))


def run_matrix(cases: list[Case], work_root: Path, jobs: int, console: Console) -> list[FaultRow]:
    rows: dict[str, FaultRow] = {}
    columns = (TextColumn("[bold]faults"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.description}"))
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task("", total=len(cases))

        def done(row: FaultRow) -> None:
            rows[row.name] = row
            mark = "[green]held" if row.held else "[red]BROKE"
            why = "" if row.held else ": " + "; ".join(row.broke_because())
            bar.console.print(f"{mark}[/] {row.name} ({row.seconds:.1f} s){why}")
            bar.advance(task)

        if jobs <= 1:
            for c in cases:
                bar.update(task, description=c.name)
                done(run_case(c, work_root))
        else:
            bar.update(task, description=f"{jobs} at a time")
            with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = [pool.submit(_run_by_name, c.name, str(work_root)) for c in cases]
                for f in as_completed(futures):
                    done(f.result())
    return [rows[c.name] for c in cases]


def document(rows: list[FaultRow], argv: list[str], args: argparse.Namespace, seconds: float,
             load: tuple[tuple[float, ...], tuple[float, ...]]) -> dict:
    from tests.hil.conftest import TINY

    config = {"quick": args.quick, "only": args.only, "jobs": args.jobs, "cases": [r.name for r in rows],
              "tiny_config": TINY}
    prov = provenance(argv, config)
    return {"faults": [r.to_json() for r in rows], **summary(rows), "commit": prov["commit"],
            "dirty": prov["dirty"], "command": prov["command"], "config": config, "seconds": round(seconds, 1),
            "cpu_seconds": round(sum(r.extra.get("cpu_seconds", 0.0) for r in rows), 1),
            "load_avg_start": [round(x, 2) for x in load[0]], "load_avg_end": [round(x, 2) for x in load[1]],
            "cpus": os.cpu_count()}


def main(argv: list[str] | None = None) -> dict | None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quick subset (a few minutes)")
    ap.add_argument("--only", nargs="+", help="cases whose name contains any of these")
    ap.add_argument("--jobs", type=int, default=1, help="cases at a time (separate processes)")
    ap.add_argument("--work", help="keep every case's folder under this folder (default: a temporary one)")
    ap.add_argument("--name", help="results name (default faults, faults_quick with --quick)")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    args = ap.parse_args(argv)
    argv = ["bench.faults", *(sys.argv[1:] if argv is None else argv)]
    console = Console()
    cases = select(load_cases(), args.quick, args.only)
    if args.list:
        for c in cases:
            print(f"{c.name:30s} {c.group:10s} {'quick' if c.quick else '     '} {c.injected}")
        return None
    work_root = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="nbs-faults-"))
    work_root.mkdir(parents=True, exist_ok=True)
    load0, t0 = os.getloadavg(), time.perf_counter()
    try:
        rows = run_matrix(cases, work_root, args.jobs, console)
    finally:
        if not args.work:
            shutil.rmtree(work_root, ignore_errors=True)
    doc = document(rows, argv, args, time.perf_counter() - t0, (load0, os.getloadavg()))
    console.print(f"[bold]{doc['held']} of {doc['total']} held[/] in {doc['seconds'] / 60:.1f} min "
                  f"(load {doc['load_avg_start'][0]:.1f} -> {doc['load_avg_end'][0]:.1f} on {doc['cpus']} cores)")
    name = args.name or (None if args.only else "faults_quick" if args.quick else "faults")
    if name is not None:
        path = write_results(name, doc)
        write_markdown(doc, RESULTS_DIR / f"{name}.md")
        write_plot(doc, RESULTS_DIR / f"{name}.png")
        console.print(f"wrote {path}, {name}.md and {name}.png")
    return doc


if __name__ == "__main__":
    main()
