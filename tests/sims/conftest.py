"""Shared fixtures of the sims tests: a private cache folder, analytic scenes, a kinematics model."""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import pytest

from nbs_edge.config import NbsConfig
from nbs_edge.sims import meshes
from nbs_edge.sims.scenes import Scene, SceneObject, Texture


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NBS_EDGE_CACHE", str(tmp_path_factory.getbasetemp() / "nbs-edge-cache"))


@cache
def kinematics() -> Any:
    from nbs_edge.planning.kinematics import Gen3Kinematics

    return Gen3Kinematics()


def fast_cfg(**sensor: Any) -> NbsConfig:
    cfg = NbsConfig()
    cfg.sim.realtime_moves = False
    for k, v in sensor.items():
        setattr(cfg.sim.sensor, k, v)
    return cfg


def plane_object(z: float, half: float = 5.0, instance_id: int = 1) -> SceneObject:
    """A square z = const facing -z (towards a camera at the origin looking along +z)."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], float)
    f = np.array([[0, 2, 1], [0, 3, 2]])
    return SceneObject("plane", instance_id, v, f, Texture("solid", ((0.5, 0.5, 0.5),)), smooth_shading=False)


def sphere_object(center: tuple[float, float, float], radius: float, instance_id: int = 10,
                  subdivisions: int = 6, **kw: Any) -> SceneObject:
    v, f = meshes.sphere(radius, center, subdivisions)
    return SceneObject("sphere", instance_id, v, f, Texture("solid", ((0.8, 0.2, 0.2),)), is_target=True, **kw)


def scene_of(*objects: SceneObject, center: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> Scene:
    return Scene("analytic", 0, list(objects), np.asarray(center, float))
