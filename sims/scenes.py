"""Synthetic table-top cells: the sims' world as plain data, reproducible from (name, seed).

A :class:`Scene` is a list of :class:`SceneObject` (a triangle mesh in the robot base frame,
a procedural texture, an instance id and flags) plus the object centre and the light. The
cell follows the paper: a textured table whose top is at ``PlanningConfig.table_height_m``
(z = 0, the robot base at the origin stands on it), colour-rich textured walls, floor and
ceiling far enough (>= 1.2 m) from the base to stay clear of the arm, and geometrically smooth
objects on the table around ``SceneConfig.object_center``.

Instance ids: 0 = no surface hit; 1 table, 2 floor, 3 ceiling, 4-7 walls; objects from 10.
``Scene.target_ids`` are the objects of interest (ground-truth object mask).

Built-in scenes (:data:`SCENE_BUILDERS`):
  ``bunny``       the Stanford bunny (cached pybullet asset, else a smooth procedural stand-in)
  ``table``       bunny plus a ridged vase, as in the paper's table scene
  ``mirror-like`` a mirror-finished ovoid (``specular``: the depth sensor sees the reflection)
  ``procedural``  1-3 smooth blobs, boxes and tori drawn from the seed
  ``calib``       a printed ChArUco board lying on the table (``sim.board``; see ``calib_scene.py``)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from nbs_edge.errors import ConfigError
from nbs_edge.sims import meshes
from nbs_edge.sims.assets import bunny_mesh

if TYPE_CHECKING:
    from nbs_edge.sims.calib_scene import BoardPlacement

TextureKind = Literal["solid", "checker", "stripes", "noise", "wood"]

TABLE_ID, FLOOR_ID, CEILING_ID = 1, 2, 3
WALL_IDS = (4, 5, 6, 7)
FIRST_OBJECT_ID = 10


@dataclass(frozen=True)
class Texture:
    """A procedural albedo evaluated at world points: palette ``colors`` (k, 3) in [0, 1], period ``scale`` (m)."""

    kind: TextureKind
    colors: tuple[tuple[float, float, float], ...]
    scale: float = 0.1
    seed: int = 0

    def evaluate(self, points: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
        """Albedo (N, 3) float in [0, 1] at world points (N, 3) (procedural: the pixel footprint is unused)."""
        pal = np.asarray(self.colors, dtype=np.float64)
        p = np.asarray(points, dtype=np.float64) / self.scale
        if self.kind == "solid" or len(pal) == 1:
            return np.broadcast_to(pal[0], p.shape).copy()
        rng = np.random.default_rng(self.seed)
        if self.kind == "checker":
            idx = np.floor(p).astype(np.int64).sum(axis=1) % len(pal)
            return pal[idx]
        if self.kind == "stripes":
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            idx = np.floor(meshes.rows_times(p, axis[:, None])[:, 0]).astype(np.int64) % len(pal)
            return pal[idx]
        field_ = meshes.smooth_noise(p.astype(np.float32), rng, waves=7, freq=2 * np.pi)  # [-1, 1]
        if self.kind == "wood":
            field_ = np.sin(6.0 * p[:, 0] + 2.5 * field_)
        s = np.clip(0.5 + 0.5 * field_ / 0.8, 0.0, 1.0) * (len(pal) - 1)  # palette interpolation
        i0 = np.minimum(np.floor(s).astype(np.int64), len(pal) - 2)
        w = (s - i0)[:, None]
        return pal[i0] * (1 - w) + pal[i0 + 1] * w


class AlbedoTexture(Protocol):
    def evaluate(self, points: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
        """Albedo (N, 3) in [0, 1] at world points (N, 3); ``footprint_m`` (N,) pixel size at each hit (m)."""
        ...


@dataclass
class SceneObject:
    """One mesh of the world: vertices (V, 3) base frame, faces (F, 3), its texture and id."""

    name: str
    instance_id: int
    vertices: np.ndarray
    faces: np.ndarray
    texture: AlbedoTexture
    is_target: bool = False  # part of the object of interest (ground-truth object mask)
    specular: bool = False  # mirror-like: the depth sensor reports the reflected scene
    smooth_shading: bool = True  # interpolate vertex normals (False for flat boxes and walls)


@dataclass
class Scene:
    """The sim world: objects, object centre (3,) in the base frame, light direction (3,) and ambient level."""

    name: str
    seed: int
    objects: list[SceneObject]
    object_center: np.ndarray
    table_height: float = 0.0
    light_dir: np.ndarray = field(default_factory=lambda: np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0]))
    ambient: float = 0.45
    meta: dict[str, str] = field(default_factory=dict)
    board: BoardPlacement | None = None  # the ChArUco board of the ``calib`` scene (its truth)

    @property
    def target_ids(self) -> list[int]:
        return [o.instance_id for o in self.objects if o.is_target]

    @property
    def specular_ids(self) -> list[int]:
        return [o.instance_id for o in self.objects if o.specular]

    @property
    def instance_names(self) -> dict[int, str]:
        return {o.instance_id: o.name for o in self.objects}

    def object_by_name(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)


# --------------------------------------------------------------------------- the cell


_WALL_PALETTES = [
    ((0.95, 0.3, 0.2), (0.98, 0.8, 0.2), (0.2, 0.6, 0.95), (0.3, 0.85, 0.4)),
    ((0.55, 0.2, 0.75), (0.95, 0.55, 0.7), (0.2, 0.8, 0.8)),
    ((0.1, 0.35, 0.7), (0.9, 0.9, 0.85), (0.95, 0.45, 0.1)),
    ((0.2, 0.55, 0.25), (0.95, 0.9, 0.3), (0.8, 0.2, 0.35), (0.25, 0.25, 0.6)),
]


def cell_objects(seed: int, table_z: float = 0.0) -> list[SceneObject]:
    """Table, floor, ceiling and four walls: a room around the robot, textured and colourful."""
    z0, floor_z, ceil_z = table_z, table_z - 0.75, table_z + 2.0
    h = ceil_z - floor_z
    zc = 0.5 * (floor_z + ceil_z)
    out = [
        SceneObject("table", TABLE_ID, *meshes.box((1.7, 1.7, 0.04), (0.4, 0.0, z0 - 0.02)),
                    Texture("wood", ((0.45, 0.28, 0.14), (0.72, 0.52, 0.3), (0.6, 0.4, 0.22)), 0.08, seed + 1),
                    smooth_shading=False),
        SceneObject("floor", FLOOR_ID, *meshes.box((4.0, 4.0, 0.02), (0.2, 0.0, floor_z - 0.01)),
                    Texture("checker", ((0.35, 0.35, 0.38), (0.6, 0.6, 0.62)), 0.3, seed + 2), smooth_shading=False),
        SceneObject("ceiling", CEILING_ID, *meshes.box((4.0, 4.0, 0.02), (0.2, 0.0, ceil_z + 0.01)),
                    Texture("solid", ((0.85, 0.85, 0.8),)), smooth_shading=False),
    ]
    walls = [((0.02, 4.0, h), (1.8, 0.0, zc)), ((0.02, 4.0, h), (-1.3, 0.0, zc)),
             ((4.0, 0.02, h), (0.2, 1.5, zc)), ((4.0, 0.02, h), (0.2, -1.5, zc))]
    kinds: list[TextureKind] = ["noise", "stripes", "checker", "noise"]
    scales = [0.35, 0.25, 0.3, 0.5]
    for i, ((ext, ctr), kind) in enumerate(zip(walls, kinds, strict=True)):
        tex = Texture(kind, _WALL_PALETTES[i], scales[i], seed * 31 + i)
        out.append(SceneObject(f"wall{i}", WALL_IDS[i], *meshes.box(ext, ctr), tex, smooth_shading=False))
    return out


def _object_texture(rng: np.random.Generator) -> Texture:
    """A saturated two-tone noise texture of a random hue (objects are colourful, geometry smooth)."""
    import colorsys

    h = rng.uniform(0, 1)
    sat, val = rng.uniform(0.55, 0.9), rng.uniform(0.7, 0.95)
    c0 = colorsys.hsv_to_rgb(h, sat, val)
    c1 = colorsys.hsv_to_rgb((h + rng.uniform(0.05, 0.12)) % 1.0, sat * 0.8, val * 0.7)
    c2 = colorsys.hsv_to_rgb((h - rng.uniform(0.05, 0.12)) % 1.0, sat * 0.6, min(1.0, val * 1.1))
    return Texture("noise", (c0, c1, c2), 0.05, int(rng.integers(1 << 30)))


def _bunny(seed: int, center: np.ndarray, table_z: float, rng: np.random.Generator, id_: int,
           xy: tuple[float, float] | None = None, height: float | None = None) -> tuple[SceneObject, str]:
    asset = bunny_mesh(seed)
    h = height if height is not None else max(2.0 * (center[2] - table_z), 0.05)
    v = meshes.place_on_table(asset.vertices, xy or (center[0], center[1]), table_z, h, rng.uniform(-np.pi, np.pi))
    tex = Texture("noise", ((0.85, 0.7, 0.55), (0.65, 0.45, 0.3), (0.95, 0.9, 0.8)), 0.04, seed + 11)
    return SceneObject("bunny", id_, v, asset.faces, tex, is_target=True), asset.source


def _scene_bunny(seed: int, center: np.ndarray, table_z: float) -> Scene:
    rng = np.random.default_rng([seed, 1])
    bunny, source = _bunny(seed, center, table_z, rng, FIRST_OBJECT_ID)
    return Scene("bunny", seed, [*cell_objects(seed, table_z), bunny], center, table_z, meta={"bunny": source})


def _scene_table(seed: int, center: np.ndarray, table_z: float) -> Scene:
    rng = np.random.default_rng([seed, 2])
    bunny, source = _bunny(seed, center, table_z, rng, FIRST_OBJECT_ID, xy=(center[0], center[1] + 0.07), height=0.1)
    v, f = meshes.ridged_vase(0.04, 0.13, ridges=int(rng.integers(7, 12)))
    v = meshes.place_on_table(v, (center[0] + 0.01, center[1] - 0.08), table_z, None, rng.uniform(0, np.pi))
    vase = SceneObject("ridged_vase", FIRST_OBJECT_ID + 1, v, f, _object_texture(rng), is_target=True)
    return Scene("table", seed, [*cell_objects(seed, table_z), bunny, vase], center, table_z, meta={"bunny": source})


def _scene_mirror(seed: int, center: np.ndarray, table_z: float) -> Scene:
    rng = np.random.default_rng([seed, 3])
    h = max(2.0 * (center[2] - table_z), 0.05)
    v, f = meshes.sphere(1.0, subdivisions=4)
    v = v * np.array([0.38, 0.38, 0.5])  # an upright ovoid of unit height
    v = meshes.place_on_table(v, (center[0], center[1]), table_z, h, 0.0)
    tex = Texture("solid", ((0.75, 0.78, 0.82),))
    mirror = SceneObject("mirror_ovoid", FIRST_OBJECT_ID, v, f, tex, is_target=True, specular=True)
    bv, bf = meshes.box((0.05, 0.05, 0.05))
    bv = meshes.place_on_table(bv, (center[0] - 0.02, center[1] + 0.12), table_z, None, rng.uniform(0, np.pi))
    cube = SceneObject("cube", FIRST_OBJECT_ID + 1, bv, bf, _object_texture(rng), smooth_shading=False)
    return Scene("mirror-like", seed, [*cell_objects(seed, table_z), mirror, cube], center, table_z)


def _scene_procedural(seed: int, center: np.ndarray, table_z: float) -> Scene:
    rng = np.random.default_rng([seed, 4])
    n = int(rng.integers(1, 4))
    objs: list[SceneObject] = []
    angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n
    for i in range(n):
        kind = str(rng.choice(["blob", "box", "torus"]))
        offset = 0.0 if n == 1 else 0.08
        xy = (center[0] + offset * np.cos(angles[i]), center[1] + offset * np.sin(angles[i]))
        size = rng.uniform(0.05, 0.09)
        smooth = True
        if kind == "blob":
            v, f = meshes.blob(size / 2, rng)
        elif kind == "box":
            v, f = meshes.box(tuple(rng.uniform(0.6, 1.0, 3) * size))
            smooth = False
        else:
            v, f = meshes.torus(size / 2, size * rng.uniform(0.12, 0.22))
        v = meshes.place_on_table(v, xy, table_z, None, rng.uniform(-np.pi, np.pi))
        objs.append(SceneObject(f"{kind}{i}", FIRST_OBJECT_ID + i, v, f, _object_texture(rng),
                                is_target=True, smooth_shading=smooth))
    return Scene("procedural", seed, [*cell_objects(seed, table_z), *objs], center, table_z)


def _scene_calib(seed: int, center: np.ndarray, table_z: float, board: Any = None) -> Scene:
    """``board``: a ``SimBoardConfig`` (default board when None). The board lies centred at the object centre."""
    from nbs_edge.calibration.board import BoardSpec
    from nbs_edge.sims.calib_scene import BOARD_NAME, place_board

    if board is None:
        spec, xy, yaw, texels = BoardSpec(), None, 0.0, 64
    else:
        spec = BoardSpec(board.squares_x, board.squares_y, board.square_m, board.marker_m, board.dictionary,
                         "sim.board")
        xy, yaw, texels = board.center_xy, np.deg2rad(board.yaw_deg), board.texels_per_square
    xy = (float(center[0]), float(center[1])) if xy is None else (float(xy[0]), float(xy[1]))
    placed = place_board(spec, xy, table_z, yaw, texels)
    plate = SceneObject(BOARD_NAME, FIRST_OBJECT_ID, placed.vertices, placed.faces, placed.texture, is_target=True,
                        smooth_shading=False)
    board_center = placed.T_base_board[:3, 3] + placed.T_base_board[:3, :2] @ np.asarray(spec.size_m) / 2
    return Scene("calib", seed, [*cell_objects(seed, table_z), plate], board_center, table_z,
                 meta={"board": spec.to_toml()}, board=placed)


SCENE_BUILDERS: dict[str, Callable[[int, np.ndarray, float], Scene]] = {
    "bunny": _scene_bunny,
    "table": _scene_table,
    "mirror-like": _scene_mirror,
    "procedural": _scene_procedural,
    "calib": _scene_calib,
}


def known_scenes() -> list[str]:
    return sorted(SCENE_BUILDERS)


def build_scene(name: str, seed: int = 0, object_center: tuple[float, float, float] = (0.5, 0.0, 0.06),
                table_height: float = 0.0, board: Any = None) -> Scene:
    """The built-in scene ``name``; ConfigError listing the known names for an unknown one.
    ``board`` (a ``SimBoardConfig``) lays out the ``calib`` scene's board (default board when None)."""
    builder = SCENE_BUILDERS.get(name)
    if builder is None:
        raise ConfigError(f"scene.name: unknown scene '{name}'; known scenes: {', '.join(known_scenes())}")
    center = np.asarray(object_center, dtype=np.float64)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ConfigError(f"scene.object_center: expected 3 finite numbers, got {object_center!r}")
    if name == "calib" and board is not None:
        return _scene_calib(int(seed), center, float(table_height), board)
    return builder(int(seed), center, float(table_height))


def scene_from_config(cfg: object) -> Scene:
    """The scene that ``cfg.scene`` names (``cfg``: NbsConfig), table at ``cfg.planning.table_height_m``;
    the ``calib`` scene's board is ``cfg.sim.board``."""
    sc = cfg.scene  # type: ignore[attr-defined]
    return build_scene(sc.name, sc.seed, sc.object_center, cfg.planning.table_height_m,  # type: ignore[attr-defined]
                       cfg.sim.board)  # type: ignore[attr-defined]
