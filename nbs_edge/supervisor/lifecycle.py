"""Crash-only process lifecycle: signals, ordered cleanup (arm first), exit codes.

``run_main(main, cleanup, timeout_s)`` runs the supervisor's main coroutine. SIGINT/SIGTERM cancel
it and run the cleanup steps in order (stop the arm, checkpoint, close the recording, close the
other devices) within a bounded time, then exit 0. A critical failure runs the same cleanup and
exits non-zero with one clear log line; systemd restarts the service. A configuration error
found only at run time (a backend's options, a model file) exits 2 like one found at load, so
systemd's ``RestartPreventExitStatus=2`` ends a restart loop that cannot succeed.
"""

from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass
from typing import Any

from nbs_edge.errors import ConfigError

log = logging.getLogger("nbs_edge.supervisor")

EXIT_OK = 0
EXIT_CRITICAL = 1
EXIT_CONFIG = 2
EXIT_SIGNAL_TIMEOUT = 3


@dataclass
class CleanupStep:
    name: str
    fn: Callable[[], Awaitable[None]]


@dataclass
class Outcome:
    exit_code: int
    reason: str
    signal: str | None = None
    error: BaseException | None = None


async def run_cleanup(steps: list[CleanupStep], timeout_s: float) -> list[str]:
    """Run every step in order even if some fail or time out; returns the failures (also logged)."""
    failures: list[str] = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    for step in steps:
        remaining = max(deadline - loop.time(), 0.05)
        try:
            await asyncio.wait_for(step.fn(), remaining)
        except Exception as exc:  # noqa: BLE001 - keep cleaning up
            failures.append(f"{step.name}: {type(exc).__name__}: {exc}")
            log.error("cleanup step %s failed: %s", step.name, exc)
    return failures


async def run_main(main: Coroutine[Any, Any, Any], cleanup: list[CleanupStep], timeout_s: float,
                   install_signals: bool = True) -> Outcome:
    """Run ``main``; on signal, failure or completion run ``cleanup``. Never raises."""
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(main)
    got_signal: list[str] = []

    def on_signal(name: str) -> None:
        if not got_signal:
            log.warning("received %s: stopping the arm and shutting down", name)
        got_signal.append(name)
        task.cancel()

    installed: list[signal.Signals] = []
    if install_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, on_signal, sig.name)
                installed.append(sig)
            except (NotImplementedError, RuntimeError):  # not the main thread / platform without it
                pass
    outcome: Outcome
    try:
        await task
        outcome = Outcome(EXIT_OK, "completed")
    except asyncio.CancelledError:
        if got_signal:
            outcome = Outcome(EXIT_OK, f"stopped by {got_signal[0]}", signal=got_signal[0])
        else:
            outcome = Outcome(EXIT_CRITICAL, "cancelled")
    except ConfigError as exc:
        log.error("configuration error: %s", exc)
        outcome = Outcome(EXIT_CONFIG, f"{type(exc).__name__}: {exc}", error=exc)
    except Exception as exc:  # noqa: BLE001 - crash-only: log one clear line, clean up, exit non-zero
        log.error("critical failure: %s: %s", type(exc).__name__, exc)
        outcome = Outcome(EXIT_CRITICAL, f"{type(exc).__name__}: {exc}", error=exc)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
    try:
        failures = await asyncio.wait_for(run_cleanup(cleanup, timeout_s), timeout_s + 1.0)
    except TimeoutError:
        failures = ["cleanup exceeded its time"]
    if failures and outcome.exit_code == EXIT_OK:
        outcome = Outcome(EXIT_SIGNAL_TIMEOUT if outcome.signal else EXIT_CRITICAL,
                          outcome.reason + "; cleanup failed: " + "; ".join(failures), outcome.signal)
    return outcome
