"""Resume after what goes wrong (issue 18 items 1, 2, 5, 10) and kill -9 at several phases: a damaged
checkpoint, both checkpoints damaged, an empty continuation file, a secret in the run folder, a run
killed during the initial views, in training, after a selected view, and a resume killed in turn.

The unfinished session is tests/hil/test_resume_faults.py's (it crashes as selection round 1 starts,
one selected view recorded); the kill -9 runs are real `nbs-edge run` processes started as
tests/hil/test_signals_and_kills.py starts them.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from bench.faults_harness import CaseContext, case, state_views
from bench.faults_logic import FaultRow
from bench.faults_tally import recordings, tally
from tests.hil.test_resume_faults import SCHEDULE, _digests, unfinished_session
from tests.hil.test_signals_and_kills import ENV, start, wait_for_state

_TEMPLATE: dict[str, Path] = {}
CONFIGURED_VIEWS = 3 + 2  # TINY's initial views + SCHEDULE's views_to_add


def unfinished(ctx: CaseContext) -> Path:
    """A copy of the unfinished session (made once per process, next to this case's folder)."""
    key = str(ctx.work.parent)
    if key not in _TEMPLATE:
        _TEMPLATE[key] = unfinished_session(ctx.work.parent / "_unfinished_template" / "s")
    dst = ctx.work / "s"
    shutil.copytree(_TEMPLATE[key], dst)
    return dst


def resume_cli(folder: Path, env: dict[str, str] | None = None, timeout: float = 400) -> subprocess.CompletedProcess:
    """`nbs-edge run --resume FOLDER --quiet` as its own process (stderr keeps the log lines)."""
    return subprocess.run([sys.executable, "-m", "nbs_edge", "run", "--resume", str(folder), "--quiet"],
                          capture_output=True, text=True, env=env or ENV, timeout=timeout)


def events(path: Path) -> list[dict]:
    from nbs_edge.recording import SessionReader

    with SessionReader(path) as r:
        return [m for _, m in r.json_messages("/events")]


def unique_views(row: FaultRow) -> bool:
    v = row.after.views or []
    return len(v) == len(set(v)) == CONFIGURED_VIEWS


def metrics(folder: Path) -> dict[str, Any]:
    try:
        return json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}


def last_line(res: subprocess.CompletedProcess) -> str:
    """The run's own account of how it ended: its error line, else the exit status."""
    for line in reversed((res.stdout + res.stderr).splitlines()):
        for mark in ("run ended: ", "configuration error: ", "error: "):
            if mark in line and (mark != "error: " or line.startswith(mark)):  # the CLI's own error line
                return line[line.index(mark):][:300]
    return f"exit {res.returncode}"


@case("checkpoint-last-truncated", "checkpoints/last.pt truncated to half, then --resume", quick=True, group="resume")
def checkpoint_last_truncated(row: FaultRow, ctx: CaseContext) -> None:
    s = unfinished(ctx)
    last = s / "checkpoints" / "last.pt"
    with open(last, "r+b") as f:
        f.truncate(last.stat().st_size // 2)
    row.before = tally(s)
    res = resume_cli(s)
    row.exit_code, row.expected_exit, row.after = res.returncode, (0,), tally(s)
    row.detail = last_line(res)
    ev = events(s / "session.resume-1.mcap") if (s / "session.resume-1.mcap").exists() else []
    m = metrics(s)
    row.checks = {"says last.pt is damaged": any(e["kind"] == "fallback" and "last.pt is damaged" in e["message"]
                                                 for e in ev),
                  "resumed from prev.pt": any("resumed from prev.pt" in e["message"] for e in ev),
                  "finished the schedule": m.get("steps") == SCHEDULE["train"]["steps"]
                  and m.get("views") == CONFIGURED_VIEWS and m.get("gaussians", 0) > 0,
                  "every view once": unique_views(row)}


@case("checkpoint-both-damaged", "last.pt and prev.pt truncated to 1000 bytes, then --resume twice",
      group="resume")
def checkpoint_both_damaged(row: FaultRow, ctx: CaseContext) -> None:
    s = unfinished(ctx)
    for name in ("last.pt", "prev.pt"):
        with open(s / "checkpoints" / name, "r+b") as f:
            f.truncate(1000)
    digests, row.before = _digests(s), tally(s)
    first = resume_cli(s)
    second = resume_cli(s)
    row.exit_code, row.expected_exit, row.after = first.returncode, (1,), tally(s)
    row.detail = last_line(first)
    row.checks = {"says no usable checkpoint": "no usable checkpoint" in first.stdout + first.stderr,
                  "every file as it was": _digests(s) == digests,
                  "a second resume fails the same way": second.returncode == 1}


@case("continuation-file-empty", "a 0-byte session.resume-1.mcap (left by a resume on a full disk), then --resume",
      group="resume")
def continuation_file_empty(row: FaultRow, ctx: CaseContext) -> None:
    s = unfinished(ctx)
    (s / "session.resume-1.mcap").write_bytes(b"")
    row.before = tally(s)
    res = resume_cli(s)
    row.exit_code, row.expected_exit, row.after = res.returncode, (0,), tally(s)
    row.detail = last_line(res)
    row.checks = {"the empty file was reused": not (s / "session.resume-2.mcap").exists(),
                  "exactly the configured views": unique_views(row) and metrics(s).get("views") == CONFIGURED_VIEWS}


@case("secret-in-run-folder", "a Kortex twin that checks a user and password given only in the environment; "
      "crash after a selected view, then --resume with the environment", group="resume")
def secret_in_run_folder(row: FaultRow, ctx: CaseContext) -> None:
    from nbs_edge.sims.kortex_server import KortexTwinThread
    from nbs_edge.sims.kortex_twin_arm import TwinArm

    user, password = "faults-user", "s3cret-Faults-pw-0"
    env = {**ENV, "NBS_KORTEX_USERNAME": user, "NBS_KORTEX_PASSWORD": password}
    twin = KortexTwinThread(host="127.0.0.1", port=0, username=user, password=password, arm=TwinArm())
    server = twin.start()
    try:
        arm = {"type": "kortex", "id": "gen3", "port": server.port}  # no secret in the config at all
        sup = {**SCHEDULE["supervisor"], "pose_check": {"enabled": False}}  # this twin moves no sim camera
        with _environment(NBS_KORTEX_USERNAME=user, NBS_KORTEX_PASSWORD=password):
            s = unfinished_session(ctx.work / "s", arm=arm, supervisor=sup)
        holders = [str(p.relative_to(s)) for p in s.rglob("*") if p.is_file() and password.encode() in p.read_bytes()]
        row.before = tally(s)
        res = resume_cli(s, env)  # the resume has the secret from its environment only
        row.exit_code, row.expected_exit, row.after = res.returncode, (0,), tally(s)
        row.detail = last_line(res)
        row.checks = {"no file of the run folder holds the password": not holders,
                      "the password never reached a log line": password not in res.stdout + res.stderr,
                      "every view once": unique_views(row)}
        row.extra["files_holding_the_password"] = holders
    finally:
        twin.stop()


@contextlib.contextmanager
def _environment(**values: str) -> Iterator[None]:
    """These environment variables set for the block, restored after it."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# --------------------------------------------------------------------------- kill -9


def _kill9_then_resume(row: FaultRow, ctx: CaseContext, ready: Any, total_views: int, **sections: Any) -> Path:
    """Start a run, kill -9 it once ``ready(state)`` holds, resume it; before = what the independent reader
    reads of the killed folder, after = the folder once the resume ended."""
    from nbs_edge.recording import SessionReader

    proc, out = start(ctx.work, **sections)
    try:
        wait_for_state(proc, out, ready)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_views = state_views(out)
    row.before = tally(out)
    with SessionReader(out / "session.mcap") as r:  # nbs-edge's salvage reader against the independent one
        salvaged = sum(1 for _ in r.messages())
    res = resume_cli(out)
    row.exit_code, row.expected_exit, row.after = res.returncode, (0,), tally(out)
    row.detail = f"arm: n/a, kill -9 leaves the run nothing to stop it with; resume: {last_line(res)}"
    final = row.after.views or []
    row.checks = {"state.json views are recorded": set(killed_views) <= set(row.before.views or []),
                  "salvage reads what the mcap reader reads": salvaged >= (row.before.total_messages or 0),
                  f"{total_views} views, each once": len(final) == len(set(final)) == total_views,
                  "one continuation file": [p.name for p in recordings(out)] == ["session.mcap",
                                                                                 "session.resume-1.mcap"]}
    row.extra.update(killed_at_views=len(killed_views), salvaged_messages=salvaged)
    return out


@case("kill9-initial-views", "kill -9 with 2 of 4 initial views recorded, then --resume", group="kill")
def kill9_initial_views(row: FaultRow, ctx: CaseContext) -> None:
    out = _kill9_then_resume(row, ctx, lambda s: s.get("phase") == "initial_views" and len(s["views"]) >= 2, 5,
                             sim={"move_speed_scale": 0.6}, train={"steps": 90},
                             supervisor={"initial_views": 4, "views_to_add": 1, "select_every": 30})
    row.checks["finished"] = metrics(out).get("views") == 5


@case("kill9-training", "kill -9 in training before the first selection (step >= 20), then --resume",
      quick=True, group="kill")
def kill9_training(row: FaultRow, ctx: CaseContext) -> None:
    out = _kill9_then_resume(row, ctx, lambda s: s.get("phase") == "training" and s.get("step", 0) >= 20, 4,
                             train={"steps": 90, "checkpoint_every": 10},
                             supervisor={"views_to_add": 1, "select_every": 60})
    row.checks["trained to the end"] = metrics(out).get("steps") == 90


@case("kill9-after-selected-view", "kill -9 once a selected view joined training, then --resume", group="kill")
def kill9_after_selected_view(row: FaultRow, ctx: CaseContext) -> None:
    def ready(s: dict) -> bool:
        return len(s.get("view_steps", [])) >= 1 and s.get("step", 0) > s["view_steps"][0]

    out = _kill9_then_resume(row, ctx, ready, 5, train={"steps": 120, "checkpoint_every": 20},
                             supervisor={"select_every": 40, "views_to_add": 2})
    row.checks["trained to the end"] = metrics(out).get("steps") == 120


@case("kill9-during-resume", "kill -9 after a selected view, --resume killed -9 in turn, then --resume again",
      group="kill")
def kill9_during_resume(row: FaultRow, ctx: CaseContext) -> None:
    proc, out = start(ctx.work, train={"steps": 160, "checkpoint_every": 20},
                      supervisor={"select_every": 40, "views_to_add": 3})
    try:
        wait_for_state(proc, out, lambda s: len(s.get("view_steps", [])) >= 1)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        first_views = len(state_views(out))
        proc = subprocess.Popen([sys.executable, "-m", "nbs_edge", "run", "--resume", str(out), "--quiet"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV)
        wait_for_state(proc, out, lambda s: len(s.get("views", [])) > first_views)  # the resume recorded a view
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    row.before = tally(out)
    res = resume_cli(out)
    row.exit_code, row.expected_exit, row.after = res.returncode, (0,), tally(out)
    row.detail = last_line(res)
    final = row.after.views or []
    row.checks = {"6 views, each once": len(final) == len(set(final)) == 6,
                  "one continuation file per resume": [p.name for p in recordings(out)] == [
                      "session.mcap", "session.resume-1.mcap", "session.resume-2.mcap"],
                  "trained to the end": metrics(out).get("steps") == 160}
