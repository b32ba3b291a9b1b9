"""Budgets record overruns with stage/budget/actual; policies retry, fall back and escalate as documented."""

from __future__ import annotations

import asyncio
import time

import pytest

from nbs_edge.errors import ArmFaultError, DeviceOperationError, DeviceTimeoutError
from nbs_edge.supervisor.budgets import hard_budget, soft_budget
from nbs_edge.supervisor.events import EventLog
from nbs_edge.supervisor.policies import CriticalFailure, first_that_works, with_retries


def test_soft_budget_records_overrun_only_when_exceeded():
    events = EventLog()
    with soft_budget("step", 10.0, events) as t:
        pass
    assert not t.overran and events.of_kind("overrun") == []
    with soft_budget("step", 0.001, events):
        time.sleep(0.01)
    (ev,) = events.of_kind("overrun", "step")
    assert ev.data["budget_s"] == 0.001 and ev.data["actual_s"] >= 0.01


def test_hard_budget_cancels_and_raises():
    events = EventLog()
    seen: list = []
    events.add_sink(lambda topic, payload, t: seen.append((topic, payload["kind"], payload["stage"])))

    async def scenario():
        async with hard_budget("capture", 1.0, events):
            await asyncio.sleep(0)
        t0 = time.perf_counter()
        with pytest.raises(DeviceTimeoutError, match="capture: exceeded its budget"):
            async with hard_budget("capture", 0.05, events):
                await asyncio.sleep(5)
        return time.perf_counter() - t0

    assert asyncio.run(scenario()) < 1.0
    assert seen == [("/events", "overrun", "capture")]


def test_a_timeout_inside_the_stage_is_its_own_error_not_a_budget_overrun():
    """A device read that times out inside a long budget keeps its own message (no false 'exceeded 30 s')."""
    events = EventLog()

    async def scenario():
        async with hard_budget("move", 30.0, events):
            raise DeviceTimeoutError("arm0: no fresh reading within 0.500 s")

    with pytest.raises(DeviceTimeoutError, match="no fresh reading within 0.500 s"):
        asyncio.run(scenario())
    assert events.of_kind("overrun") == []


def test_retries_then_critical():
    events = EventLog()
    calls = {"n": 0}

    async def flaky():
        calls["n"] += 1
        if calls["n"] < 3:
            raise DeviceOperationError("camera hiccup")
        return "frame"

    assert asyncio.run(with_retries("capture", flaky, retries=2, events=events)) == "frame"
    assert len(events.of_kind("retry")) == 2

    async def broken():
        raise DeviceOperationError("gone")

    with pytest.raises(CriticalFailure, match="failed after 2 attempts"):
        asyncio.run(with_retries("capture", broken, retries=1, events=EventLog()))


def test_arm_fault_is_never_retried():
    calls = {"n": 0}

    async def fault():
        calls["n"] += 1
        raise ArmFaultError("joint 3 overcurrent")

    with pytest.raises(CriticalFailure, match="arm fault"):
        asyncio.run(with_retries("move", fault, retries=5, events=EventLog()))
    assert calls["n"] == 1


def test_first_that_works_walks_down_the_ranked_list():
    events = EventLog()

    async def move(c):
        if c in ("a", "b"):
            raise DeviceOperationError(f"IK failed for {c}")
        return c.upper()

    assert asyncio.run(first_that_works("move", ["a", "b", "c", "d"], move, events)) == (2, "C")
    assert [e.data["candidate"] for e in events.of_kind("fallback")] == [0, 1]
    with pytest.raises(DeviceOperationError, match="all 2 candidates failed"):
        asyncio.run(first_that_works("move", ["a", "b"], move, EventLog()))
