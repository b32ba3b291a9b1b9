"""Signals and failures both run the ordered cleanup (arm first) within bounded time, with the right exit code."""

from __future__ import annotations

import asyncio
import os
import signal
import time

import pytest

from nbs_edge.supervisor.lifecycle import EXIT_CRITICAL, EXIT_OK, CleanupStep, run_main


def steps(log: list[str], fail: str | None = None, hang: str | None = None) -> list[CleanupStep]:
    def make(name: str):
        async def fn():
            if name == hang:
                await asyncio.sleep(100)
            log.append(name)
            if name == fail:
                raise RuntimeError(f"{name} broke")
        return fn

    return [CleanupStep(n, make(n)) for n in ("stop_arm", "checkpoint", "close_recording", "close_devices")]


@pytest.fixture(autouse=True)
def keep_signal_handlers():
    """run_main leaves a late-signal handler behind after a signal stop; give pytest its own back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_completion_runs_cleanup_in_order():
    log: list[str] = []

    async def main():
        await asyncio.sleep(0.01)

    out = asyncio.run(run_main(main(), steps(log), timeout_s=2))
    assert out.exit_code == EXIT_OK and log == ["stop_arm", "checkpoint", "close_recording", "close_devices"]


def test_sigterm_stops_cleanly_with_exit_zero():
    log: list[str] = []

    async def main():
        loop = asyncio.get_running_loop()
        loop.call_later(0.05, os.kill, os.getpid(), signal.SIGTERM)
        await asyncio.sleep(100)

    t0 = time.perf_counter()
    out = asyncio.run(run_main(main(), steps(log), timeout_s=2))
    assert out.exit_code == EXIT_OK and out.signal == "SIGTERM"
    assert log[0] == "stop_arm" and len(log) == 4
    assert time.perf_counter() - t0 < 2


def test_a_signal_after_cleanup_is_logged_and_ignored_not_a_traceback(caplog):
    """Between the end of cleanup and the exit of the process, a late second signal used to meet the
    default handlers again: KeyboardInterrupt (rc 130) or death by SIGTERM."""
    async def main():
        asyncio.get_running_loop().call_later(0.02, os.kill, os.getpid(), signal.SIGINT)
        await asyncio.sleep(100)

    out = asyncio.run(run_main(main(), steps([]), timeout_s=2))
    assert out.signal == "SIGINT"
    with caplog.at_level("WARNING"):
        os.kill(os.getpid(), signal.SIGINT)  # the default handler would raise KeyboardInterrupt here
        time.sleep(0.05)
    assert "received SIGINT again: ignored" in caplog.text


def test_critical_failure_stops_arm_first_and_exits_nonzero():
    log: list[str] = []

    async def main():
        raise RuntimeError("camera died")

    out = asyncio.run(run_main(main(), steps(log, fail="checkpoint"), timeout_s=2))
    assert out.exit_code == EXIT_CRITICAL and "camera died" in out.reason
    assert log == ["stop_arm", "checkpoint", "close_recording", "close_devices"]  # a failing step does not stop the rest


def test_hanging_cleanup_step_is_bounded():
    log: list[str] = []

    async def main():
        return None

    t0 = time.perf_counter()
    out = asyncio.run(run_main(main(), steps(log, hang="checkpoint"), timeout_s=0.3))
    assert time.perf_counter() - t0 < 2.5
    assert log[0] == "stop_arm" and out.exit_code != EXIT_OK and "cleanup failed" in out.reason
