"""Training in its own thread, so capture, selection and arm motion overlap with it.

The thread repeatedly calls ``step_fn`` (one optimisation step). Work that must not race with a
step (adding a view, snapshotting the model for selection, checkpointing) is queued with
:meth:`TrainingThread.call_between_steps`, which the thread runs between two steps and whose
result the caller awaits. Steps/s is measured over a sliding window of step end times.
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

import torch

log = logging.getLogger("nbs_edge.supervisor.training")
T = TypeVar("T")


class TrainingThread:
    """Runs ``step_fn`` until ``max_steps`` or :meth:`stop`; exceptions end the thread and are re-raised by :meth:`join`."""

    def __init__(self, step_fn: Callable[[], dict[str, float]], max_steps: int, torch_threads: int = 2,
                 start_step: int = 0, on_step: Callable[[int, dict[str, float]], None] | None = None) -> None:
        self._step_fn = step_fn
        self.max_steps = max_steps
        self.step = start_step
        self._torch_threads = torch_threads
        self._on_step = on_step
        self._calls: queue.SimpleQueue[tuple[Callable[[], Any], concurrent.futures.Future[Any]]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nbs-train", daemon=True)
        self._error: BaseException | None = None
        self._step_ends: collections.deque[float] = collections.deque(maxlen=50)
        self.last_metrics: dict[str, float] = {}
        self.done = threading.Event()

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
        torch.set_num_threads(self._torch_threads)
        try:
            while not self._stop.is_set():
                self._drain_calls()
                if self._paused.is_set() or self.step >= self.max_steps:
                    self._wake.wait(0.05)
                    self._wake.clear()
                    continue
                metrics = self._step_fn()
                self.step += 1
                self.last_metrics = metrics
                self._step_ends.append(time.perf_counter())
                if self._on_step is not None:
                    self._on_step(self.step, metrics)
        except BaseException as exc:  # noqa: BLE001 - re-raised by join() in the supervisor
            self._error = exc
            log.exception("training thread died at step %d", self.step)
        finally:
            self._drain_calls()
            self.done.set()
