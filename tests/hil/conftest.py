"""Tiny configs for full runs of the supervisor against the twins (hardware-in-the-loop against twins)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nbs_edge.config import NbsConfig, parse_config

TINY = {
    "camera": {"type": "sim", "width": 64, "height": 48, "fps": 20.0},
    "arm": {"type": "sim"},
    "sim": {"move_speed_scale": 6.0},
    "priors": {"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}, "lifting": {"fraction": 0.05}},
    "train": {"steps": 180, "checkpoint_every": 60, "densify": {"warmup_steps": 30, "every": 30}},
    "supervisor": {"initial_views": 3, "select_every": 60, "views_to_add": 2, "heldout_views": 3,
                   "health_period_s": 0.2, "budgets": {"selection_budget_s": 2.0, "step_soft_budget_s": 5.0}},
    "fisher": {"strategy": "fisher-depth", "method": "hutchinson", "hutchinson_probes": 2},
    "planning": {"candidates": 4},
}


def tiny_config(**sections) -> NbsConfig:
    data = {k: dict(v) for k, v in TINY.items()}
    for k, v in sections.items():
        data[k] = {**data.get(k, {}), **v}
    return parse_config(data)


@pytest.fixture
def tiny_cfg() -> NbsConfig:
    return tiny_config()


@pytest.fixture
def session_dir(tmp_path: Path) -> Path:
    return tmp_path / "session"
