"""Shared benchmark helpers: repeated timing with medians, peak RSS, JSON results, thread setup."""

from __future__ import annotations

import json
import os
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def set_threads(threads: int | None = None) -> int:
    """Use the same thread count for torch intra-op and OpenMP (default: all cores, usually 2 here)."""
    import torch

    n = threads or os.cpu_count() or 1
    os.environ.setdefault("OMP_NUM_THREADS", str(n))
    torch.set_num_threads(n)
    return n


def time_runs(fn: Callable[[], object], runs: int, warmup: int = 1, max_seconds: float | None = None,
              cpu_ms: list[float] | None = None) -> list[float]:
    """Wall time of ``fn()`` in ms for ``runs`` calls after ``warmup`` calls (stops early past max_seconds).

    When ``cpu_ms`` is given, the process CPU time of each call (all threads, ms) is appended to it: unlike
    wall time it barely changes when other processes compete for the cores.
    """
    for _ in range(warmup):
        fn()
    times: list[float] = []
    start = time.perf_counter()
    for _ in range(runs):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
        if cpu_ms is not None:
            cpu_ms.append((time.process_time() - c0) * 1e3)
        if max_seconds is not None and time.perf_counter() - start > max_seconds and len(times) >= 3:
            break
    return times


def median(values: list[float]) -> float:
    return float(statistics.median(values))


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter (Linux /proc/self/clear_refs); False where unsupported."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """Peak resident set size of this process in MiB (since the last reset_peak_rss where supported)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write_results(name: str, rows: list[dict]) -> Path:
    """Write rows to bench/results/<name>.json (atomically) and return the path."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, indent=2) + "\n")
    tmp.replace(path)
    return path


# --------------------------------------------------------------------------- provenance of results files

REPO = Path(__file__).resolve().parent.parent
CODE_TREES = ("nbs_edge", "sims", "hal", "drivers")  # what a result depends on: the code installed as nbs_edge


def _git(*args: str) -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def provenance(argv: list[str], config: dict) -> dict:
    """What made a results file: commit, whether the code trees had local changes, command line, config."""
    import sys

    code = code_state()
    return {"commit": code["commit"], "dirty": code["dirty"],
            "command": " ".join([Path(sys.executable).name, "-m", *argv]), "config": config}


def code_state() -> dict:
    """The code a result depends on: HEAD, the tree hash of each ``CODE_TREES`` entry at HEAD and whether any
    of them has local changes (a record made with local changes describes no commit)."""
    dirty = _git("status", "--porcelain", "--", *CODE_TREES)
    return {"commit": _git("rev-parse", "HEAD"), "trees": {t: _git("rev-parse", f"HEAD:{t}") for t in CODE_TREES},
            "dirty": bool(dirty) if dirty is not None else None}


def stale_reason(commit: str | None, dirty: bool | None = False) -> str | None:
    """Why a results file made at ``commit`` no longer describes HEAD (None when it still does): its commit is
    unknown or not an ancestor of HEAD, a code tree (``CODE_TREES``) changed since, or it had local changes."""
    if not commit:
        return "no commit recorded"
    if dirty:
        return "made with local changes"
    if _git("merge-base", "--is-ancestor", commit, "HEAD") is None:
        return f"commit {commit[:10]} is not an ancestor of HEAD"
    for tree in CODE_TREES:
        if _git("rev-parse", f"{commit}:{tree}") != _git("rev-parse", f"HEAD:{tree}"):
            return f"{tree}/ changed since {commit[:10]}"
    return None


def notes_lines(table: Path, notes_name: str) -> list[str]:
    """The hand-written notes file ``notes_name`` beside a results table, as lines to append (none if absent)."""
    notes = table.parent / notes_name
    return [notes.read_text().rstrip(), ""] if notes.is_file() else []


def stale_banner(doc: dict) -> list[str]:
    """Markdown lines marking a results document STALE (``stale_reason``), or none."""
    stale = stale_reason(doc.get("commit"), doc.get("dirty"))
    return [f"**STALE: {stale}.** These figures do not describe the current code.", ""] if stale else []


def git_commit() -> str:
    """The checkout's HEAD commit ("unknown" outside git)."""
    return _git("rev-parse", "HEAD") or "unknown"


def check_split_seeds(bench: str, splits: dict[str, range], split: str, seeds: list[int]) -> None:
    """ConfigError unless every seed belongs to ``splits[split]`` (parameters are chosen on the dev split only)."""
    from nbs_edge.errors import ConfigError

    bad = [s for s in seeds if s not in splits[split]]
    if bad:
        r = splits[split]
        raise ConfigError(f"{bench}: seeds {bad} are not in the {split} split ({r.start}-{r.stop - 1}); parameters "
                          "are chosen on dev seeds only and the test seeds are only for the committed results")
