"""The sweep runner: per-task records, resume, identical results whichever executor, clear errors."""

from __future__ import annotations

import json
import socket
import sys
import time

import pytest

from bench.sweep import (
    LocalExecutor,
    RayExecutor,
    SweepError,
    Task,
    _bounded,
    check_reachable,
    load_record,
    probe_task,
    record_path,
    run_sweep,
)
from nbs_edge.errors import ConfigError

CLEAN = {"commit": "c" * 40, "trees": {"nbs_edge": "a" * 40, "sims": "b" * 40}, "dirty": False}


@pytest.fixture(autouse=True)
def _fixed_code_state(monkeypatch):
    """Resume compares the code trees; the tests must not depend on this checkout's state."""
    import bench.sweep

    monkeypatch.setattr(bench.sweep, "code_state", lambda: dict(CLEAN))


def _tasks(n: int = 4, threads: int = 1) -> list[Task]:
    return [Task(f"probe/seed={s}", "bench.sweep:probe_task", {"seed": s}, threads) for s in range(n)]


def test_inline_and_process_pool_give_the_same_records_with_each_tasks_threads(tmp_path):
    inline = run_sweep(_tasks(), tmp_path / "a", LocalExecutor(1))
    pool = run_sweep(_tasks(threads=2), tmp_path / "b", LocalExecutor(2))
    assert [r["result"]["trace"] for r in inline] == [r["result"]["trace"] for r in pool]
    assert [r["result"]["trace"] for r in inline] == [probe_task(s)["trace"] for s in range(4)]
    assert {r["result"]["threads"] for r in pool} == {2}
    assert len({r["result"]["pid"] for r in pool}) >= 1 and all(r["executor"] == "local" for r in pool)
    for t in _tasks():
        rec = json.loads(record_path(tmp_path / "a", t.key).read_text())
        assert rec["key"] == t.key and rec["kwargs"] == t.kwargs and rec["seconds"] >= 0


def _boom(seed: int) -> dict:
    raise RuntimeError(f"task {seed} failed")


def test_an_interrupted_sweep_keeps_finished_records_and_resume_skips_them(tmp_path, monkeypatch):
    tasks = _tasks(3)
    bad = [tasks[0], Task("boom", "tests.bench.test_sweep:_boom", {"seed": 9}), tasks[1]]
    with pytest.raises(RuntimeError, match="task 9 failed"):
        run_sweep(bad, tmp_path, LocalExecutor(1))
    assert load_record(tmp_path, tasks[0]) is not None and load_record(tmp_path, tasks[1]) is None
    seen: list[tuple[str, bool]] = []
    records = run_sweep(tasks, tmp_path, LocalExecutor(1), resume=True, on_record=lambda r, old: seen.append(
        (r["key"], old)))
    assert seen[0] == (tasks[0].key, True) and {k for k, old in seen if not old} == {tasks[1].key, tasks[2].key}
    assert [r["result"]["seed"] for r in records] == [0, 1, 2]
    # a task whose kwargs changed is run again; a truncated record too
    changed = Task(tasks[0].key, tasks[0].fn, {"seed": 0, "n": 4})
    assert load_record(tmp_path, changed) is None
    record_path(tmp_path, tasks[2].key).write_text("{\"key\": ")
    assert load_record(tmp_path, tasks[2]) is None
    with pytest.raises(ConfigError, match="unique"):
        run_sweep([tasks[0], tasks[0]], tmp_path)


def test_ray_without_the_extra_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(SweepError, match=r"pip install 'nbs-edge\[sweep\]'"):
        RayExecutor("auto")


def test_unreachable_ray_address_is_a_clear_error_quickly():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed once the block ends: nothing listens there
    t0 = time.perf_counter()
    with pytest.raises(SweepError, match="unreachable"):
        check_reachable(f"127.0.0.1:{port}")
    assert time.perf_counter() - t0 < 30
    # a port that accepts but never answers like Ray: ray.init is bounded too
    t0 = time.perf_counter()
    with pytest.raises(SweepError, match="within 0 s"):
        _bounded(lambda: time.sleep(3), 0.2, "connect")
    assert time.perf_counter() - t0 < 1.0
    with pytest.raises(SweepError, match="could not connect: boom"):
        _bounded(lambda: (_ for _ in ()).throw(ConnectionError("boom")), 1.0, "connect")
    with pytest.raises(ConfigError, match="host:port"):
        check_reachable("nowhere")


@pytest.mark.slow
def test_ray_gives_the_same_results(tmp_path):
    """Ray 2.61 has no local_mode any more: a private local Ray instance (2 CPUs) runs the same tasks."""
    pytest.importorskip("ray", reason="the [sweep] extra (ray) is not installed")
    import ray

    try:
        ray_records = run_sweep(_tasks(), tmp_path / "ray", RayExecutor("local", num_cpus=2))
    finally:
        ray.shutdown()
    local = run_sweep(_tasks(), tmp_path / "local", LocalExecutor(1))
    assert [r["result"]["trace"] for r in ray_records] == [r["result"]["trace"] for r in local]
    assert all(r["executor"] == "ray" for r in ray_records)


def test_resume_reruns_records_of_other_or_uncommitted_code(tmp_path, monkeypatch):
    """A record is resumed only by the code trees that made it, and never when either side had local changes."""
    import bench.sweep

    tasks = _tasks(2)
    first = run_sweep(tasks, tmp_path, LocalExecutor(1))
    assert first[0]["code"] == CLEAN
    assert load_record(tmp_path, tasks[0], CLEAN) is not None
    newer = {**CLEAN, "trees": {**CLEAN["trees"], "nbs_edge": "d" * 40}}
    assert load_record(tmp_path, tasks[0], newer) is None
    assert load_record(tmp_path, tasks[0], {**CLEAN, "dirty": True}) is None
    seen: list[tuple[str, bool]] = []
    monkeypatch.setattr(bench.sweep, "code_state", lambda: dict(newer))
    again = run_sweep(tasks, tmp_path, LocalExecutor(1), resume=True, on_record=lambda r, old: seen.append(
        (r["key"], old)))
    assert [old for _, old in seen] == [False, False] and all(r["code"] == newer for r in again)
    rec = json.loads(record_path(tmp_path, tasks[0].key).read_text())
    del rec["code"]  # a record from before records carried their code: run again
    record_path(tmp_path, tasks[0].key).write_text(json.dumps(rec))
    assert load_record(tmp_path, tasks[0], newer) is None
