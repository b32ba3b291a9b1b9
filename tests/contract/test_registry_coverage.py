"""Every backend in the registry has a contract implementation, so every one runs the HAL suites."""

from __future__ import annotations

import importlib
import pkgutil

from nbs_edge import registry
from tests.contract import impls

KIND_LISTS = {"camera": "CAMERAS", "tactile": "TACTILES", "arm": "ARMS", "safety": "SAFETY"}


def _modules():
    return [importlib.import_module(f"tests.contract.impls.{m.name}") for m in pkgutil.iter_modules(impls.__path__)]


def test_every_registry_backend_has_a_contract_implementation():
    covered: set[tuple[str, str]] = set()
    for module in _modules():
        for kind, types in getattr(module, "COVERS", {}).items():
            assert getattr(module, KIND_LISTS[kind], None) is not None, f"{module.__name__}: COVERS {kind} but no list"
            covered |= {(kind, t) for t in types}
    missing = sorted((b.kind, b.type) for b in registry.BACKENDS if (b.kind, b.type) not in covered)
    assert not missing, f"backends without a contract implementation: {missing}"
    unknown = sorted(covered - {(b.kind, b.type) for b in registry.BACKENDS})
    assert not unknown, f"COVERS names backends the registry does not have: {unknown}"


def test_covered_backends_whose_sdk_loads_have_entries():
    """A covered backend's list may only be empty where its vendor SDK cannot load here."""
    for module in _modules():
        for kind, types in getattr(module, "COVERS", {}).items():
            if getattr(module, KIND_LISTS[kind]):
                continue
            for t in types:
                usable = registry.probe(registry.find_backend(kind, t))
                assert not usable.usable, f"{kind} '{t}' loads here but {module.__name__} registers no entry"
