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


def git_commit() -> str:
    """The checkout's HEAD commit, with "-dirty" when nbs_edge/ or bench/ has uncommitted changes; "unknown" outside git."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "nbs_edge", "bench", "build_ext_config.py"],
                               cwd=root, capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def write_results(name: str, rows: list[dict]) -> Path:
    """Write rows to bench/results/<name>.json (atomically) and return the path."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, indent=2) + "\n")
    tmp.replace(path)
    return path
