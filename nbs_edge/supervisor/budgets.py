"""Timing budgets: measure a stage on the monotonic clock and record an overrun event when it runs long.

Soft budgets only observe (the stage runs to completion and an overrun is recorded); hard budgets
cancel the stage at the deadline (``asyncio.timeout``) and raise DeviceTimeoutError.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass

from nbs_edge.errors import DeviceTimeoutError
from nbs_edge.supervisor.events import Event, EventLog


@dataclass
class StageTiming:
    stage: str
    budget_s: float
    elapsed_s: float = 0.0

    @property
    def overran(self) -> bool:
        return self.elapsed_s > self.budget_s


def _record(events: EventLog, timing: StageTiming) -> None:
    if timing.overran:
        events.emit(Event("overrun", timing.stage, f"took {timing.elapsed_s:.3f} s, budget {timing.budget_s:.3f} s",
                          {"budget_s": timing.budget_s, "actual_s": timing.elapsed_s}))


@contextlib.contextmanager
def soft_budget(stage: str, budget_s: float, events: EventLog) -> Iterator[StageTiming]:
    """Time a synchronous block; record an overrun event if it exceeded ``budget_s``."""
    timing = StageTiming(stage, budget_s)
    t0 = time.perf_counter()
    try:
        yield timing
    finally:
        timing.elapsed_s = time.perf_counter() - t0
        _record(events, timing)


@contextlib.asynccontextmanager
async def hard_budget(stage: str, budget_s: float, events: EventLog) -> AsyncIterator[StageTiming]:
    """Run an async block with a deadline; on expiry cancel it, record the overrun, raise DeviceTimeoutError."""
    timing = StageTiming(stage, budget_s)
    t0 = time.perf_counter()
    deadline = asyncio.timeout(budget_s)
    try:
        async with deadline:
            yield timing
    except TimeoutError as exc:
        timing.elapsed_s = time.perf_counter() - t0
        if not deadline.expired():  # the stage's own timeout (e.g. a device read): its error, not an overrun
            raise
        _record(events, timing)
        raise DeviceTimeoutError(f"{stage}: exceeded its budget of {budget_s:.3f} s") from exc
    timing.elapsed_s = time.perf_counter() - t0
    _record(events, timing)
