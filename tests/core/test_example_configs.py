"""Every shipped example config loads and validates (a typo in one is a config error a newcomer would meet first)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nbs_edge.config import load_config

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.toml"))


def test_the_examples_are_there():
    assert {p.name for p in EXAMPLES} >= {"demo.toml", "sim-kortex.toml", "calibrate.toml", "touch.toml"}


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_config_loads(path):
    cfg = load_config(path)
    if path.name == "touch.toml":  # the touch rounds fit in the schedule after the views
        sup = cfg.supervisor
        assert cfg.tactile is not None and sup.touches_to_add > 0
        assert sup.select_every * sup.views_to_add + sup.select_touch_every * sup.touches_to_add < cfg.train.steps
