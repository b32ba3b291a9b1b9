"""Bookkeeping of the fault matrix (``python -m bench.faults``): what was recorded before and after a fault,
the losses between the two, and whether a row held. No devices, no runs: the cases fill these in.

A row *holds* when nothing recorded was lost (views, touches and messages at least the count recorded
before the fault, views by name), the exit code is one the issue asks for, the arm was stopped first
where an arm was moving, every behaviour check passed, and the case itself ran to the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Recorded:
    """What a session folder (or one file) holds, as the independent ``mcap`` reader reads it.

    ``messages`` is per file (file name -> count), so that new messages in a continuation file never
    hide messages lost from the original one; ``None`` fields were not measured (not applicable)."""

    messages: dict[str, int] | None = None
    views: list[str] | None = None  # names of the recorded views (``/views`` records)
    touches: int | None = None  # recorded tactile frames

    @property
    def total_messages(self) -> int | None:
        return None if self.messages is None else sum(self.messages.values())


def lost_messages(before: Recorded, after: Recorded) -> int | None:
    """Messages of each file recorded before the fault that are not there after it (a file that vanished
    loses all of its messages); extra messages in one file never make up for another file's loss."""
    if before.messages is None or after.messages is None:
        return None
    return sum(max(0, n - after.messages.get(name, 0)) for name, n in before.messages.items())


def lost_views(before: Recorded, after: Recorded) -> int | None:
    """Views recorded before the fault whose names are missing after it (views taken anew do not count)."""
    if before.views is None or after.views is None:
        return None
    return len(set(before.views) - set(after.views))


def lost_touches(before: Recorded, after: Recorded) -> int | None:
    if before.touches is None or after.touches is None:
        return None
    return max(0, before.touches - after.touches)


@dataclass
class FaultRow:
    """One fault of the matrix: what was injected, what the run did, what the recording kept."""

    name: str
    injected: str
    exit_code: int | None = None  # of the run or command that met the fault (None: no process, a component)
    expected_exit: tuple[int, ...] | None = None  # the exit codes the issue asks for (None: not applicable)
    arm_stopped_first: bool | None = None  # None: no arm was moving (or none could be: kill -9)
    arm_required: bool = False  # the arm was moving, so it must have been stopped first
    before: Recorded = field(default_factory=Recorded)
    after: Recorded = field(default_factory=Recorded)
    checks: dict[str, bool] = field(default_factory=dict)  # the behaviour the issue asks for, by name
    detail: str = ""
    seconds: float = 0.0
    error: str | None = None  # the case itself failed (a harness error or a timeout): never held
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def lost_messages(self) -> int | None:
        return lost_messages(self.before, self.after)

    @property
    def lost_views(self) -> int | None:
        return lost_views(self.before, self.after)

    @property
    def lost_touches(self) -> int | None:
        return lost_touches(self.before, self.after)

    def broke_because(self) -> list[str]:
        """Why the row broke (empty when it held)."""
        why: list[str] = []
        if self.error is not None:
            why.append(f"case failed: {self.error}")
        if self.expected_exit is not None and self.exit_code not in self.expected_exit:
            want = " or ".join(str(c) for c in self.expected_exit)
            why.append(f"exit {self.exit_code}, expected {want}")
        if self.arm_required and self.arm_stopped_first is not True:
            why.append("arm not stopped first" if self.arm_stopped_first is False else "arm stop not seen")
        for what, n in (("messages", self.lost_messages), ("views", self.lost_views),
                        ("touches", self.lost_touches)):
            if n:
                why.append(f"{n} {what} lost")
        why += [f"check failed: {name}" for name, ok in self.checks.items() if not ok]
        return why

    @property
    def held(self) -> bool:
        return not self.broke_because()

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "held": self.held, "exit_code": self.exit_code,
                "arm_stopped_first": self.arm_stopped_first, "lost_messages": self.lost_messages,
                "lost_views": self.lost_views, "lost_touches": self.lost_touches, "injected": self.injected,
                "expected_exit": list(self.expected_exit) if self.expected_exit is not None else None,
                "messages_before": self.before.total_messages, "messages_after": self.after.total_messages,
                "views_before": None if self.before.views is None else len(self.before.views),
                "views_after": None if self.after.views is None else len(self.after.views),
                "checks": self.checks, "broke_because": self.broke_because(), "detail": self.detail,
                "seconds": round(self.seconds, 2), "error": self.error, **self.extra}


def stopped_first(order: list[str], stop: str = "arm.stop", after: tuple[str, ...] = ()) -> bool | None:
    """Whether ``stop`` happened in ``order`` before every one of ``after`` that happened (None: no stop and
    none of ``after`` either, so nothing to judge; False: a stop is missing or came late)."""
    if stop not in order:
        return None if not any(a in order for a in after) else False
    first_stop = order.index(stop)
    return all(order.index(a) > first_stop for a in after if a in order)


def summary(rows: list[FaultRow]) -> dict[str, int]:
    return {"held": sum(r.held for r in rows), "total": len(rows)}
