"""The layers of ARCHITECTURE.md, checked on the source: imports point down only.

Every import is found, at module level or inside a function, and so is every string that names a
module (``importlib.import_module("nbs_edge.x")``, registry targets ``"nbs_edge.x.y:Class"``);
docstrings are prose and are not read. ``ALLOWED`` is ARCHITECTURE's table made exact: a package
may import only what its row lists, so an upward import (a lower layer reaching up) and a sideways
one (the supervisor naming a driver) both fail.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FOUNDATION = {"errors", "geometry", "config", "storage", "about"}
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "about": set(),  # version and git commit: a leaf
    "storage": {"errors", "config"},  # atomic writes, free-space checks
    "geometry": {"errors"},
    # loading a config asks the registry which backends exist and their options, and reads a named hand-eye file
    "config": {"errors", "registry", "calibration"},
    "hal": {"errors", "geometry"},
    "recording": FOUNDATION | {"hal"},
    "planning": FOUNDATION,
    "priors": FOUNDATION,
    "splat": FOUNDATION,
    "fisher": FOUNDATION | {"splat"},
    "touch": FOUNDATION | {"hal", "splat", "fisher", "planning", "priors"},
    "calibration": FOUNDATION | {"hal", "planning", "recording"},
    "supervisor": FOUNDATION | {"hal", "splat", "fisher", "priors", "planning", "recording", "touch", "registry"},
    "registry": {"errors", "config", "hal", "drivers", "sims"},
    "cli": FOUNDATION | {"registry", "supervisor", "recording", "planning", "calibration", "hal", "splat",
                         "examples", "systemd"},  # the shipped example files and units (package data)
    "examples": set(),
    "systemd": set(),
    "drivers": FOUNDATION | {"hal", "recording", "planning", "calibration"},  # calibration files they read
    "sims": FOUNDATION | {"hal", "recording", "planning", "priors", "drivers", "calibration"},
    "__main__": {"cli"},
    "__init__": {"about"},
}
SOURCES = {"nbs_edge": ROOT / "nbs_edge", "hal": ROOT / "hal", "drivers": ROOT / "drivers", "sims": ROOT / "sims"}
MODULE_IN_STRING = re.compile(r"\bnbs_edge\.([a-z_]+)")


def _package(path: Path) -> str:
    rel = path.relative_to(ROOT).parts
    if rel[0] == "nbs_edge":
        return rel[1][:-3] if len(rel) == 2 else rel[1]
    return rel[0]


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                ids.add(id(first.value))
    return ids


def imported_packages(path: Path) -> dict[str, int]:
    """nbs_edge packages that ``path`` imports or names in a (non-docstring) string -> first line."""
    tree = ast.parse(path.read_text())
    docs = _docstrings(tree)
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + ([f"nbs_edge.{a.name}" for a in node.names if not a.name.startswith("__")]
                                     if node.module == "nbs_edge" else [])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            names = [f"nbs_edge.{m}" for m in MODULE_IN_STRING.findall(node.value)]
        for n in names:
            parts = n.split(".")
            if parts[0] == "nbs_edge" and len(parts) > 1:
                found.setdefault(parts[1], getattr(node, "lineno", 0))
    return found


def _all_sources() -> list[Path]:
    return [p for root in SOURCES.values() for p in root.rglob("*.py") if "proto" not in p.parts]


def test_imports_follow_the_layer_table():
    bad = []
    for path in _all_sources():
        pkg = _package(path)
        assert pkg in ALLOWED, f"{path.relative_to(ROOT)}: package '{pkg}' is not in the layer table"
        for target, line in imported_packages(path).items():
            if target != pkg and target not in ALLOWED[pkg]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {pkg} -> {target}")
    assert not bad, "imports against the layer table:\n" + "\n".join(sorted(bad))


def test_only_the_registry_names_a_sim_or_driver_module_even_in_prose():
    pattern = re.compile(r"nbs_edge\.(sims|drivers)\b|(?<![\w.])(sims|drivers)\.[a-z_]+(\.py|:|\b)")
    offenders = []
    for path in (ROOT / "nbs_edge").rglob("*.py"):
        if path.name == "registry.py":
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, offenders


def test_drivers_hold_no_twin_code():
    offenders = []
    for path in (ROOT / "drivers").rglob("*.py"):
        text = path.read_text()
        for word in ("start_twin", "nbs_edge.sims", "KortexTwin", "TwinArm", "twin_port"):
            if word in text:
                offenders.append(f"{path.relative_to(ROOT)}: {word}")
    assert not offenders, offenders


def test_the_checker_sees_lazy_and_string_imports(tmp_path):
    """The scan is the oracle of the tests above: it must find imports inside functions and in strings."""
    src = tmp_path / "probe.py"
    src.write_text('"""Docstring naming nbs_edge.sims is prose."""\n'
                   "def f():\n    from nbs_edge.supervisor import runtime\n"
                   "    import importlib\n    return importlib.import_module('nbs_edge.drivers.oakd')\n"
                   "from nbs_edge import registry\n")
    assert set(imported_packages(src)) == {"supervisor", "drivers", "registry"}
