"""Crash-only process lifecycle: signals, ordered cleanup (arm first), exit codes.

``run_main(main, cleanup, timeout_s)`` runs the supervisor's main coroutine. SIGINT/SIGTERM cancel
it and run the cleanup steps in order (stop the arm, checkpoint, close the recording, close the
other devices) within a bounded time, then exit 0. A second signal during cleanup is logged and
ignored; a third forces the exit (128 + signal number) as soon as the arm stop has been sent. A critical failure runs the same cleanup and
exits non-zero with one clear log line; systemd restarts the service. A configuration error
found only at run time (a backend's options, a model file) exits 2 like one found at load, so
systemd's ``RestartPreventExitStatus=2`` ends a restart loop that cannot succeed.
"""

from __future__ import annotations

import asyncio
import logging
import os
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
    before_forced_exit: bool = False  # a forced exit (third signal) still waits for this step (the arm stop)


@dataclass
class Outcome:
    exit_code: int
    reason: str
    signal: str | None = None
    error: BaseException | None = None


class SignalState:
    """Signals seen during one run: the first stops the run, later ones are logged and ignored while
    cleanup runs, the third forces an exit once the steps marked ``before_forced_exit`` are done."""

    FORCE_AFTER = 3

    def __init__(self, on_signal: Callable[[str, int], None] | None = None) -> None:
        self.names: list[str] = []
        self.force = False
        self.guarded_done = False
        self._on_signal = on_signal

    def received(self, name: str) -> int:
        self.names.append(name)
        n = len(self.names)
        if n == 1:
            log.warning("received %s: stopping the arm and shutting down", name)
        elif n < self.FORCE_AFTER:
            log.warning("received %s again: ignored until the arm is stopped and the recording is closed "
                        "(a third signal forces the exit)", name)
        else:
            self.force = True
            log.error("received %s a third time: exiting now%s", name,
                      "" if self.guarded_done else " once the arm stop is sent")
        if self._on_signal is not None:
            try:
                self._on_signal(name, n)
            except Exception:  # noqa: BLE001 - recording the stop must not stop the stop
                log.exception("on_signal callback failed")
        if self.force and self.guarded_done:
            self.exit_now()
        return n

    def exit_now(self) -> None:
        code = 128 + signal.Signals[self.names[-1]].value
        logging.shutdown()
        os._exit(code)


async def run_cleanup(steps: list[CleanupStep], timeout_s: float, signals: SignalState | None = None) -> list[str]:
    """Run every step in order even if some fail or time out; returns the failures (also logged)."""
    failures: list[str] = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    guarded = [i for i, st in enumerate(steps) if st.before_forced_exit]
    for i, step in enumerate(steps):
        remaining = max(deadline - loop.time(), 0.05)
        try:
            await asyncio.wait_for(step.fn(), remaining)
        except Exception as exc:  # noqa: BLE001 - keep cleaning up
            failures.append(f"{step.name}: {type(exc).__name__}: {exc}")
            log.error("cleanup step %s failed: %s", step.name, exc)
        if signals is not None and (not guarded or i >= guarded[-1]):
            signals.guarded_done = True
            if signals.force:
                signals.exit_now()
    return failures


async def run_main(main: Coroutine[Any, Any, Any], cleanup: list[CleanupStep], timeout_s: float,
                   install_signals: bool = True, on_signal: Callable[[str, int], None] | None = None) -> Outcome:
    """Run ``main``; on signal, failure or completion run ``cleanup``. Never raises.

    SIGINT/SIGTERM handlers stay installed until cleanup has finished, so a second signal never
    interrupts it (no KeyboardInterrupt inside an fsync); ``on_signal(name, count)`` is told of each.
    """
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(main)
    signals = SignalState(on_signal)

    def handler(name: str) -> None:
        if signals.received(name) == 1:
            task.cancel()

    installed: list[signal.Signals] = []
    if install_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, handler, sig.name)
                installed.append(sig)
            except (NotImplementedError, RuntimeError):  # not the main thread / platform without it
                pass
    outcome: Outcome
    try:
        try:
            await task
            outcome = Outcome(EXIT_OK, "completed")
        except asyncio.CancelledError:
            if signals.names:
                outcome = Outcome(EXIT_OK, f"stopped by {signals.names[0]}", signal=signals.names[0])
            else:
                outcome = Outcome(EXIT_CRITICAL, "cancelled")
        except ConfigError as exc:
            log.error("configuration error: %s", exc)
            outcome = Outcome(EXIT_CONFIG, f"{type(exc).__name__}: {exc}", error=exc)
        except Exception as exc:  # noqa: BLE001 - crash-only: log one clear line, clean up, exit non-zero
            log.error("critical failure: %s: %s", type(exc).__name__, exc)
            outcome = Outcome(EXIT_CRITICAL, f"{type(exc).__name__}: {exc}", error=exc)
        try:
            failures = await asyncio.wait_for(run_cleanup(cleanup, timeout_s, signals), timeout_s + 1.0)
        except TimeoutError:
            failures = ["cleanup exceeded its time"]
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
            if signals.names:  # the process is on its way out: a late signal must not undo a clean stop
                signal.signal(sig, lambda signum, _frame: signals.received(signal.Signals(signum).name))
    if failures and outcome.exit_code == EXIT_OK:
        outcome = Outcome(EXIT_SIGNAL_TIMEOUT if outcome.signal else EXIT_CRITICAL,
                          outcome.reason + "; cleanup failed: " + "; ".join(failures), outcome.signal)
    return outcome
