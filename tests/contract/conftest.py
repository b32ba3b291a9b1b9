"""Collects device factories from tests/contract/impls/*.py and parametrises the suites over them."""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import pkgutil
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Any

import pytest

from tests.contract import impls

KINDS = ("CAMERAS", "TACTILES", "ARMS", "SAFETY")


def collect(kind: str) -> list[tuple[str, Callable[[], Any]]]:
    found: list[tuple[str, Callable[[], Any]]] = []
    for mod in pkgutil.iter_modules(impls.__path__):
        module = importlib.import_module(f"tests.contract.impls.{mod.name}")
        found += [(f"{mod.name}:{name}", fac) for name, fac in getattr(module, kind, [])]
    return found


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    for fixture, kind in (("camera_factory", "CAMERAS"), ("tactile_factory", "TACTILES"),
                          ("arm_factory", "ARMS"), ("safety_factory", "SAFETY")):
        if fixture in metafunc.fixturenames:
            entries = collect(kind)
            if not entries:
                metafunc.parametrize(fixture, [pytest.param(None, marks=pytest.mark.skip(
                    reason=f"no {kind.lower()} implementation registered in tests/contract/impls"))])
            else:
                metafunc.parametrize(fixture, [e[1] for e in entries], ids=[e[0] for e in entries])


@contextlib.asynccontextmanager
async def made(factory: Callable[[], Any]) -> AsyncIterator[Any]:
    """The factory's device, unconnected, with whatever setup the factory needs kept alive."""
    obj = factory()
    if hasattr(obj, "device_id"):
        try:
            yield obj
        finally:
            await obj.close()
    else:
        async with obj as dev:
            try:
                yield dev
            finally:
                await dev.close()


def run(coro: Coroutine[Any, Any, Any], timeout: float = 60.0) -> Any:
    """Run a contract scenario on a fresh loop with an overall deadline (a hang is a failure)."""
    return asyncio.run(asyncio.wait_for(coro, timeout))
