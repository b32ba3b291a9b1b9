"""The training thread keeps stepping while the event loop works, runs queued calls between steps, reports errors."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from nbs_edge.supervisor.training_thread import TrainingThread


def make_step(delay: float = 0.002):
    state = {"in_step": False, "overlaps": 0}

    def step():
        state["in_step"] = True
        time.sleep(delay)
        state["in_step"] = False
        return {"loss": 1.0}

    return step, state


def test_steps_advance_while_loop_awaits():
    step, _ = make_step()
    tt = TrainingThread(step, max_steps=10_000)

    async def scenario():
        tt.start()
        s0 = tt.step
        await asyncio.sleep(0.2)  # the loop is free; training continues in its thread
        return tt.step - s0

    advanced = asyncio.run(scenario())
    tt.stop()
    tt.join(5)
    assert advanced > 10
    assert tt.steps_per_s() > 0


def test_calls_between_steps_never_overlap_a_step():
    step, state = make_step()
    tt = TrainingThread(step, max_steps=10_000)
    tt.start()

    async def scenario():
        results = []
        for _ in range(20):
            results.append(await tt.call_between_steps(lambda: state["in_step"]))
        return results

    results = asyncio.run(scenario())
    tt.stop()
    tt.join(5)
    assert results == [False] * 20


def test_stops_at_max_steps_and_extend():
    step, _ = make_step(0.0)
    tt = TrainingThread(step, max_steps=25)
    tt.start()
    deadline = time.time() + 5
    while tt.step < 25 and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)
    assert tt.step == 25
    tt.extend(5)
    while tt.step < 30 and time.time() < deadline:
        time.sleep(0.01)
    tt.stop()
    tt.join(5)
    assert tt.step == 30


def test_errors_end_the_thread_and_surface_in_join():
    n = {"i": 0}

    def step():
        n["i"] += 1
        if n["i"] == 3:
            raise RuntimeError("NaN loss")
        return {}

    tt = TrainingThread(step, max_steps=100)
    tt.start()
    assert tt.done.wait(5)
    with pytest.raises(RuntimeError, match="NaN loss"):
        tt.join(5)
    # queued work after death still completes (inline), nothing hangs
    fut = tt.call_between_steps_sync(lambda: 42)
    assert fut.result(timeout=1) == 42


def test_the_thread_keeps_the_entry_points_thread_count():
    import torch

    seen = {}

    def step():
        seen["threads"] = torch.get_num_threads()
        seen["name"] = threading.current_thread().name
        return {}

    before = torch.get_num_threads()
    torch.set_num_threads(1)  # what an entry point (Supervisor.run) does
    try:
        tt = TrainingThread(step, max_steps=1)
        tt.start()
        tt.done.wait(0.5)
        tt.stop()
        tt.join(5)
    finally:
        torch.set_num_threads(before)  # the setting is process-wide
    assert seen == {"threads": 1, "name": "nbs-train"}


def test_wait_for_step_wakes_on_the_step_the_cap_and_the_end():
    import asyncio

    gate = threading.Event()

    def step():
        gate.wait(5)
        return {}

    async def scenario():
        tt = TrainingThread(step, max_steps=10)
        tt.start()
        waiter = asyncio.ensure_future(tt.wait_for_step(3))
        await asyncio.sleep(0.05)
        assert not waiter.done() and tt.step == 0  # blocked inside step 1: no wake-up yet
        assert tt.step_age_s() > 0.03  # the health task sees the step in progress
        gate.set()
        await asyncio.wait_for(waiter, 5)
        assert tt.step >= 3
        tt.set_max_steps(tt.step)  # held at the cap: a wait beyond it returns at once
        await asyncio.wait_for(tt.wait_for_step(1000), 5)
        tt.stop()
        await asyncio.to_thread(tt.join, 5)
        await asyncio.wait_for(tt.wait_for_step(10**6), 5)  # ended: returns, never hangs
        assert tt.step_age_s() == 0.0

    asyncio.run(scenario())
