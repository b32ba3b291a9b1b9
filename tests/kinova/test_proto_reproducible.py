"""The committed kortex_pb2 files are exactly what generate.py produces from kortex.proto."""

from __future__ import annotations

from pathlib import Path

from nbs_edge.drivers.kinova.proto import generate


def test_generated_code_is_reproducible(tmp_path: Path):
    produced = generate.generate(tmp_path)
    assert [p.name for p in produced] == ["kortex_pb2.py", "kortex_pb2.pyi"]
    for path in produced:
        committed = generate.HERE / path.name
        assert path.read_bytes() == committed.read_bytes(), f"{committed} is stale: run generate.sh"


def test_our_subset_is_our_own_package():
    text = (generate.HERE / "kortex.proto").read_text()
    assert "package Kinova.Api;" in text and 'syntax = "proto3";' in text
    assert "import " not in text  # self-contained: nothing vendored
