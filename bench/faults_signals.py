"""Signals as an operator or systemd sends them (issue 18 item 7), to a real `nbs-edge run` process in
training: two SIGINTs or two SIGTERMs 20 ms apart stop it cleanly (rc 0, the second logged and ignored),
a third SIGTERM forces the exit (rc 143) once the arm stop is sent. Started as
tests/hil/test_signals_and_kills.py starts them; the arm stop is the supervisor's "stop sent" line."""

from __future__ import annotations

import signal
import time

from bench.faults_harness import CaseContext, case, state_views
from bench.faults_logic import FaultRow, Recorded
from bench.faults_tally import read_file, tally
from tests.hil.test_signals_and_kills import start, training, wait_for_state


def _signalled(row: FaultRow, ctx: CaseContext, sig: signal.Signals, times: int, gap_s: float) -> str:
    """Send ``sig`` ``times`` times, ``gap_s`` apart, once the run trains; returns its stderr."""
    proc, out = start(ctx.work, train={"steps": 4000, "checkpoint_every": 20})
    try:
        wait_for_state(proc, out, training)
        on_disk = tally(out)
        row.before = Recorded(messages=on_disk.messages, views=state_views(out), touches=on_disk.touches)
        for i in range(times):
            if i:
                time.sleep(gap_s)
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    row.exit_code, row.after, row.arm_required = proc.returncode, tally(out), True
    row.arm_stopped_first = "stop sent" in err
    (ctx.work / "stderr.txt").write_text(err)
    last = [ln for ln in err.splitlines() if "received" in ln]
    row.detail = (last[-1].split(": ", 1)[-1] if last else "no signal line")[:200]
    return err


def _lifecycle_counts(path) -> list[int]:
    from nbs_edge.recording import SessionReader

    with SessionReader(path) as r:
        return [m["data"]["count"] for _, m in r.json_messages("/events") if m["stage"] == "lifecycle"]


def _two(row: FaultRow, ctx: CaseContext, sig: signal.Signals) -> None:
    err = _signalled(row, ctx, sig, 2, 0.02)
    row.expected_exit = (0,)
    complete = read_file(ctx.work / "session" / "session.mcap")[3]
    row.checks = {"no traceback": "Traceback" not in err and "KeyboardInterrupt" not in err,
                  "the second signal logged and ignored": f"received {sig.name} again: ignored" in err,
                  "recording closed (complete)": complete,
                  "both signals in /events": complete and _lifecycle_counts(ctx.work / "session" / "session.mcap")
                  == [1, 2]}


@case("two-sigint", "two SIGINTs 20 ms apart during training", group="signals")
def two_sigint(row: FaultRow, ctx: CaseContext) -> None:
    _two(row, ctx, signal.SIGINT)


@case("two-sigterm", "two SIGTERMs 20 ms apart during training", group="signals")
def two_sigterm(row: FaultRow, ctx: CaseContext) -> None:
    _two(row, ctx, signal.SIGTERM)


@case("three-sigterm", "three SIGTERMs 5 ms apart during training", quick=True, group="signals")
def three_sigterm(row: FaultRow, ctx: CaseContext) -> None:
    err = _signalled(row, ctx, signal.SIGTERM, 3, 0.005)
    row.expected_exit = (128 + signal.SIGTERM,)
    row.checks = {"forced exit said so": "a third time: exiting now" in err,
                  "no traceback": "Traceback" not in err}
