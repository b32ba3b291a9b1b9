"""Helpers for the replay tests."""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any


def run(coro: Coroutine[Any, Any, Any], timeout: float = 30.0) -> Any:
    """Run a scenario on a fresh loop with an overall deadline (a hang is a failure)."""
    return asyncio.run(asyncio.wait_for(coro, timeout))
