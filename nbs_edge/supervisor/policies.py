"""What a stage does when it fails: retry, try the next candidate, skip, or abort the run."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from enum import StrEnum
from typing import TypeVar

from nbs_edge.errors import ArmFaultError, DeviceOperationError, NbsEdgeError
from nbs_edge.supervisor.events import Event, EventLog

T = TypeVar("T")
C = TypeVar("C")


class Policy(StrEnum):
    RETRY = "retry"
    NEXT_CANDIDATE = "next_candidate"
    SKIP = "skip"
    ABORT = "abort"


class CriticalFailure(NbsEdgeError):
    """A failure that ends the run: the supervisor stops the arm first, then everything else, exits non-zero."""


async def with_retries(stage: str, attempt: Callable[[], Awaitable[T]], retries: int, events: EventLog) -> T:
    """Call ``attempt`` up to ``retries + 1`` times; arm faults are never retried. Raises CriticalFailure at the end."""
    last: Exception | None = None
    for i in range(retries + 1):
        try:
            return await attempt()
        except ArmFaultError as exc:
            raise CriticalFailure(f"{stage}: arm fault: {exc}") from exc
        except NbsEdgeError as exc:
            last = exc
            events.emit(Event("retry" if i < retries else "failure", stage, str(exc), {"attempt": i + 1}))
    raise CriticalFailure(f"{stage}: failed after {retries + 1} attempts: {last}") from last


async def first_that_works(stage: str, candidates: Sequence[C], attempt: Callable[[C], Awaitable[T]],
                           events: EventLog) -> tuple[int, T]:
    """Walk a ranked list until one candidate succeeds (the executor's fall-back to the next candidate).

    Returns (index, result). Arm faults abort at once; exhausting the list is a DeviceOperationError
    the caller may skip or escalate.
    """
    for i, cand in enumerate(candidates):
        try:
            return i, await attempt(cand)
        except ArmFaultError as exc:
            raise CriticalFailure(f"{stage}: arm fault: {exc}") from exc
        except DeviceOperationError as exc:
            events.emit(Event("fallback", stage, f"candidate {i} failed: {exc}", {"candidate": i}))
    raise DeviceOperationError(f"{stage}: all {len(candidates)} candidates failed")
