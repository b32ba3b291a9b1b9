"""One small runner for benchmark grids (scene x method x seed): a local process pool, or Ray tasks.

    tasks = [Task("bunny/s100/random", "bench.nbv:run_task", {"scene": "bunny", ...}, threads=1), ...]
    records = run_sweep(tasks, Path("runs/sweeps/nbv"), executor=LocalExecutor(jobs=2), resume=True)

- A task is ``fn(**kwargs)`` (``fn`` = "module:function", importable on the worker; kwargs and the returned
  dict are JSON) run with ``threads`` torch / OpenMP threads in its worker.
- Every finished task's record, {"key", "kwargs_hash", "result", "seconds", "executor"}, is written at once
  to ``out_dir/<key>.json`` (atomically), so an interrupted sweep keeps what it finished; ``resume=True``
  skips tasks whose record exists with the same kwargs and was made by the same code (``bench.common.
  code_state``: the tree hashes of nbs_edge, sims, hal, drivers, none with local changes), so a resumed
  results file never mixes figures of older code under the current commit.
- Executors: ``LocalExecutor(jobs)`` (spawned processes; jobs=1 runs inline), ``RayExecutor(address)``
  (``--ray ADDRESS|auto|local``; the ``[sweep]`` extra, ``ray`` imported only then; tasks are submitted as
  Ray tasks with ``num_cpus=threads``; an unreachable address is an error within ``RAY_CONNECT_TIMEOUT_S``).
  A task's result does not depend on the executor: same seeds, same numbers.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import multiprocessing
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.common import code_state
from nbs_edge.errors import ConfigError, NbsEdgeError

RAY_CONNECT_TIMEOUT_S = 30.0
RAY_HINT = "pip install 'nbs-edge[sweep]'"


class SweepError(NbsEdgeError):
    """A sweep could not run (executor unavailable or unreachable, a task failed)."""


@dataclass(frozen=True)
class Task:
    key: str  # unique within the sweep; also the record's file name
    fn: str  # "module:function"
    kwargs: dict[str, Any] = field(default_factory=dict)
    threads: int = 1

    @property
    def kwargs_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.kwargs, sort_keys=True).encode()).hexdigest()[:16]


def record_path(out_dir: Path, key: str) -> Path:
    return out_dir / (re.sub(r"[^A-Za-z0-9._=-]+", "_", key) + ".json")


def execute(task: Task) -> tuple[dict, float]:
    """Run one task in this process with its thread count: (result, seconds)."""
    import torch

    os.environ["OMP_NUM_THREADS"] = str(task.threads)
    torch.set_num_threads(task.threads)
    module, _, name = task.fn.partition(":")
    fn = getattr(importlib.import_module(module), name)
    t0 = time.perf_counter()
    result = fn(**task.kwargs)
    return result, time.perf_counter() - t0


# --------------------------------------------------------------------------- executors


class LocalExecutor:
    """Spawned worker processes (``jobs`` > 1) or inline (jobs = 1)."""

    name = "local"

    def __init__(self, jobs: int = 2) -> None:
        if jobs < 1:
            raise ConfigError(f"sweep: jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Task, dict, float]]:
        if self.jobs == 1:
            for t in tasks:
                yield (t, *execute(t))
            return
        with ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(execute, t): t for t in tasks}
            for fut in as_completed(futures):
                yield (futures[fut], *fut.result())


class RayExecutor:
    """Ray tasks on an existing cluster (``address`` host:port, ray://host:port or 'auto'), or on a private
    Ray instance started on this machine (``address="local"``, ``num_cpus``; tests and single machines)."""

    name = "ray"

    def __init__(self, address: str = "auto", num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise SweepError(f"sweep: --ray needs the Ray extra: {RAY_HINT}") from None
        self.ray = ray
        if address == "local":
            ray.init(num_cpus=num_cpus, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
        else:
            if address != "auto":
                check_reachable(address)
            _bounded(lambda: ray.init(address=address, ignore_reinit_error=True, log_to_driver=False),
                     RAY_CONNECT_TIMEOUT_S, f"connect to the Ray cluster at {address!r}")
        self._remote = ray.remote(execute)

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[Task, dict, float]]:
        refs = {self._remote.options(num_cpus=t.threads).remote(t): t for t in tasks}
        pending = list(refs)
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            for ref in done:
                yield (refs[ref], *self.ray.get(ref))


def _bounded(fn: Callable[[], object], timeout_s: float, what: str) -> None:
    """Run ``fn`` in a daemon thread; SweepError if it raises or is not done within ``timeout_s``."""
    box: dict[str, BaseException] = {}

    def target() -> None:
        try:
            fn()
        except BaseException as exc:  # noqa: BLE001 - reported below
            box["error"] = exc

    th = threading.Thread(target=target, daemon=True, name="sweep-ray-init")
    th.start()
    th.join(timeout_s)
    if th.is_alive():
        raise SweepError(f"sweep: could not {what} within {timeout_s:.0f} s")
    if "error" in box:
        raise SweepError(f"sweep: could not {what}: {box['error']}") from None


def check_reachable(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """SweepError unless a TCP connection to ``address`` ([ray://]host:port) opens within ``timeout_s``."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"sweep: Ray address must be host:port, ray://host:port or 'auto', got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise SweepError(f"sweep: Ray cluster at {address!r} is unreachable ({exc}); "
                         f"checked for {timeout_s:.0f} s") from None


def make_executor(ray: str | None, jobs: int) -> LocalExecutor | RayExecutor:
    """``--ray`` (None: the local pool of ``jobs`` processes)."""
    return LocalExecutor(jobs) if ray is None else RayExecutor(ray)


# --------------------------------------------------------------------------- the sweep


def same_code(rec: dict, code: dict) -> bool:
    """Whether ``rec`` was made by the code trees ``code`` describes (``bench.common.code_state``), both clean."""
    made = rec.get("code") or {}
    return bool(made.get("trees")) and made.get("trees") == code.get("trees") and made.get("dirty") is False \
        and code.get("dirty") is False


def load_record(out_dir: Path, task: Task, code: dict | None = None) -> dict | None:
    """The finished record of ``task`` (same kwargs and, when ``code`` is given, made by the same code trees),
    else None."""
    path = record_path(out_dir, task.key)
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # a record cut short: run it again
    if rec.get("kwargs_hash") != task.kwargs_hash:
        return None
    return rec if code is None or same_code(rec, code) else None


def write_record(out_dir: Path, task: Task, result: dict, seconds: float, executor: str,
                 code: dict | None = None) -> dict:
    rec = {"key": task.key, "fn": task.fn, "kwargs": task.kwargs, "kwargs_hash": task.kwargs_hash,
           "threads": task.threads, "result": result, "seconds": seconds, "executor": executor, "code": code}
    path = record_path(out_dir, task.key)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rec, indent=1) + "\n")
    tmp.replace(path)
    return rec


def run_sweep(tasks: Sequence[Task], out_dir: Path, executor: LocalExecutor | RayExecutor | None = None,
              resume: bool = False, on_record: Callable[[dict, bool], None] | None = None) -> list[dict]:
    """Run ``tasks`` (records in ``out_dir``); returns their records in task order.

    ``on_record(record, resumed)`` is called as each record becomes available (resumed ones first).
    """
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ConfigError("sweep: task keys must be unique")
    out_dir.mkdir(parents=True, exist_ok=True)
    code = code_state()  # a record is resumed only by the code trees that made it (a stale one runs again)
    records: dict[str, dict] = {}
    todo: list[Task] = []
    for t in tasks:
        rec = load_record(out_dir, t, code) if resume else None
        if rec is None:
            todo.append(t)
        else:
            records[t.key] = rec
            if on_record:
                on_record(rec, True)
    if todo:
        executor = executor or LocalExecutor(1)
        for task, result, seconds in executor.run(todo):
            rec = write_record(out_dir, task, result, seconds, executor.name, code)
            records[task.key] = rec
            if on_record:
                on_record(rec, False)
    return [records[k] for k in keys]


# --------------------------------------------------------------------------- cluster check


def probe_task(seed: int, n: int = 8) -> dict:
    """A tiny deterministic task: seeded torch draws and the worker's thread count (checks an executor)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, n, generator=g, dtype=torch.float64)
    return {"seed": seed, "trace": float((x @ x.T).trace()), "threads": torch.get_num_threads(), "pid": os.getpid()}


def main(argv: list[str] | None = None) -> None:
    """``python -m bench.sweep [--ray ADDRESS|auto] [--jobs 2]``: run probe tasks, show they match inline ones."""
    import argparse

    ap = argparse.ArgumentParser(description="check a sweep executor with probe tasks")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="Ray cluster address (host:port, ray://, auto)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="runs/sweeps/probe")
    args = ap.parse_args(argv)
    tasks = [Task(f"probe-{s}", "bench.sweep:probe_task", {"seed": s}, args.threads) for s in range(8)]
    try:
        records = run_sweep(tasks, Path(args.out), make_executor(args.ray, args.jobs))
    except (SweepError, ConfigError) as exc:
        print(exc)
        raise SystemExit(2) from None
    inline = [probe_task(s) for s in range(8)]
    same = all(r["result"]["trace"] == i["trace"] for r, i in zip(records, inline, strict=True))
    print(f"{len(records)} probe tasks on {records[0]['executor']}: results {'identical' if same else 'DIFFER'}; "
          f"threads {sorted({r['result']['threads'] for r in records})}")
    raise SystemExit(0 if same else 1)


if __name__ == "__main__":
    main()
