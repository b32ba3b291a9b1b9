"""Training in its own thread, so capture, selection and arm motion overlap with it.

The thread repeatedly calls ``step_fn`` (one optimisation step). Work that must not race with a
step (adding a view, snapshotting the model for selection, checkpointing) is queued with
:meth:`TrainingThread.call_between_steps`, which the thread runs between two steps and whose
result the caller awaits. Steps/s is measured over a sliding window of step end times.

``await wait_for_step(n)`` wakes when the thread has done step ``n`` (or is held below it by
``max_steps``, or has ended): the thread signals the event loop after each step, no polling.
``step_age_s()`` says how long the step in progress has been running (the health task's watchdog).
Thread counts are the entry point's business (``Supervisor.run``), not this class's.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

log = logging.getLogger("nbs_edge.supervisor.training")
T = TypeVar("T")


class TrainingThread:
    """Runs ``step_fn`` until ``max_steps`` or :meth:`stop`; exceptions end the thread and are re-raised by :meth:`join`."""

    def __init__(self, step_fn: Callable[[], Any], max_steps: int, start_step: int = 0,
                 on_step: Callable[[int, Any], None] | None = None) -> None:
        self._step_fn = step_fn
        self.max_steps = max_steps
        self.step = start_step
        self._on_step = on_step
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], concurrent.futures.Future[Any]]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nbs-train", daemon=True)
        self._error: BaseException | None = None
        self._step_ends: collections.deque[float] = collections.deque(maxlen=50)
        self.last_metrics: Any = None
        self.done = threading.Event()
        self._step_started: float | None = None  # perf_counter at the start of the step in progress
        self._waiters: list[tuple[int, asyncio.Future[None], asyncio.AbstractEventLoop]] = []
        self._waiters_lock = threading.Lock()

    # -- control ------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def pause(self, paused: bool) -> None:
        """Hold training between steps (queued calls still run)."""
        if paused:
            self._paused.set()
        else:
            self._paused.clear()
            self._wake.set()

    def extend(self, extra_steps: int) -> None:
        self.set_max_steps(self.max_steps + extra_steps)

    def set_max_steps(self, max_steps: int) -> None:
        """Train up to this step, then idle (queued calls still run) until raised again."""
        self.max_steps = max_steps
        self._wake.set()
        self._notify_waiters()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)
        if self._error is not None:
            raise self._error

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        return self._error

    def step_age_s(self) -> float:
        """Seconds the step in progress has been running (0 between steps)."""
        started = self._step_started
        return 0.0 if started is None else time.perf_counter() - started

    # -- waiting for a step (event loop side) ---------------------------------------
    async def wait_for_step(self, step: int) -> None:
        """Return once ``self.step >= min(step, max_steps)`` or the thread has ended (see :attr:`error`)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        with self._waiters_lock:
            self._waiters.append((step, fut, loop))
        self._notify_waiters()
        try:
            await fut
        finally:
            with self._waiters_lock:
                self._waiters = [w for w in self._waiters if w[1] is not fut]

    def _reached(self, step: int) -> bool:
        return self.step >= min(step, self.max_steps) or self.done.is_set() or not self._thread.is_alive() and \
            self._thread.ident is not None

    def _notify_waiters(self) -> None:
        """Resolve every waiter whose step is reached (from any thread)."""
        with self._waiters_lock:
            ready = [(f, loop) for s, f, loop in self._waiters if self._reached(s)]
        for fut, loop in ready:
            loop.call_soon_threadsafe(_resolve, fut)

    def steps_per_s(self, window_s: float | None = None) -> float:
        """Median-free rate over the recent window of step end times."""
        ends = list(self._step_ends)
        if window_s is not None:
            cutoff = time.perf_counter() - window_s
            ends = [t for t in ends if t >= cutoff]
        if len(ends) < 2:
            return 0.0
        return (len(ends) - 1) / max(ends[-1] - ends[0], 1e-9)

    # -- calls between steps -------------------------------------------------------
    def call_between_steps_sync(self, fn: Callable[[], T]) -> concurrent.futures.Future[T]:
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()
        if not self._thread.is_alive():
            # no training running (not started or finished): run inline, same semantics
            try:
                fut.set_result(fn())
            except BaseException as exc:  # noqa: BLE001
                fut.set_exception(exc)
            return fut
        self._calls.put((fn, fut))
        self._wake.set()
        if self.done.is_set():  # the thread ended meanwhile: nobody else will drain
            self._drain_calls()
        return fut

    async def call_between_steps(self, fn: Callable[[], T]) -> T:
        return await asyncio.wrap_future(self.call_between_steps_sync(fn))

    # -- the thread ----------------------------------------------------------------
    def _drain_calls(self) -> None:
        while True:
            try:
                fn, fut = self._calls.get_nowait()
            except queue.Empty:
                return
            if fut.set_running_or_notify_cancel():
                try:
                    fut.set_result(fn())
                except BaseException as exc:  # noqa: BLE001 - delivered to the awaiting caller
                    fut.set_exception(exc)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._drain_calls()
                if self._paused.is_set() or self.step >= self.max_steps:
                    self._wake.wait(0.05)
                    self._wake.clear()
                    continue
                self._step_started = time.perf_counter()
                metrics = self._step_fn()
                self._step_started = None
                self.step += 1
                self.last_metrics = metrics
                self._step_ends.append(time.perf_counter())
                if self._on_step is not None:
                    self._on_step(self.step, metrics)
                if self._waiters:
                    self._notify_waiters()
        except BaseException as exc:  # noqa: BLE001 - re-raised by join() in the supervisor
            self._error = exc
            log.exception("training thread died at step %d", self.step)
        finally:
            self._step_started = None
            self._drain_calls()
            self.done.set()
            self._notify_waiters()


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
