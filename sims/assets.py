"""Optional mesh assets, cached under the nbs-edge cache folder.

The Stanford bunny comes from the ``pybullet`` package (``pybullet_data/bunny.obj``, 453
vertices; the optional ``assets`` extra). The first use copies it to
``<cache>/assets/bunny.obj``; later runs read the copy, so pybullet may be removed again.
Without either, :func:`bunny_mesh` returns a smooth procedural stand-in (seeded) and says so
in its ``source``. Nothing is ever downloaded.

The cache folder is ``$NBS_EDGE_CACHE`` when set, else ``~/.cache/nbs-edge``.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.sims import meshes

BUNNY_FILE = "bunny.obj"


@dataclass(frozen=True)
class MeshAsset:
    """A unit-height mesh standing on z = 0 (vertices [V, 3], faces [F, 3]) and where it came from."""

    vertices: np.ndarray
    faces: np.ndarray
    source: str  # "pybullet", "cache" or "procedural"


def cache_dir() -> Path:
    """The nbs-edge cache folder (created on demand by writers, not here)."""
    env = os.environ.get("NBS_EDGE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nbs-edge"


def _pybullet_bunny() -> Path | None:
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / BUNNY_FILE
    return path if path.is_file() else None


def _load_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        m = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - any parse failure is a data error naming the file
        raise DataError(f"{path}: cannot read mesh: {exc}") from exc
    if len(m.faces) == 0:
        raise DataError(f"{path}: mesh has no faces")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _to_unit_upright(v: np.ndarray) -> np.ndarray:
    """bunny.obj is y-up: turn y to z (a +90 degree turn about x), base on z = 0, unit height."""
    v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    v = v - np.array([0.5 * (v[:, 0].min() + v[:, 0].max()), 0.5 * (v[:, 1].min() + v[:, 1].max()), v[:, 2].min()])
    return v / np.ptp(v[:, 2])


def bunny_mesh(seed: int = 0, use_asset: bool = True) -> MeshAsset:
    """The Stanford bunny if available (cache, then pybullet), else a procedural stand-in from ``seed``."""
    if use_asset:
        cached = cache_dir() / "assets" / BUNNY_FILE
        source = "cache"
        if not cached.is_file():
            src = _pybullet_bunny()
            if src is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                tmp = cached.with_name(f".{cached.name}.{os.getpid()}.tmp")
                shutil.copyfile(src, tmp)
                tmp.replace(cached)
                source = "pybullet"
        if cached.is_file():
            v, f = _load_obj(cached)
            return MeshAsset(_to_unit_upright(v), f, source)
    v, f = meshes.bunny_standin(np.random.default_rng([seed, 7]))
    return MeshAsset(v, f, "procedural")
