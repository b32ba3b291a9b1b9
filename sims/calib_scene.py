"""The ``calib`` scene: a printed ChArUco board lying on the table, for the calibration twins.

The board image is OpenCV's own (``BoardSpec.image``: ``cv2.aruco.CharucoBoard.generateImage``),
mapped exactly onto a thin plate: texel (i, j) of the board image covers board-frame
[j, j + 1) x [i, i + 1) texels of ``square_m / texels_per_square`` metres, so chessboard corner k
lies at ``BoardSpec.corner_points()[k]`` in the board frame and at ``T_base_board`` of that in the
base frame. The print has a white margin of half a square around the board.

Board frame (OpenCV's): origin at the board's outer top-left corner on the plate's top face,
x = (cos yaw, sin yaw, 0), z = -z_base (into the table), y = z cross x.

Texture filtering: the ray caster samples one ray per pixel centre, so :class:`ImageTexture`
samples a mip pyramid of the board (area-averaged halvings) at the level of each hit's pixel
footprint, bilinearly in space and linearly between levels. The board then renders as a
camera would see it (no aliasing), and edges and corners keep their sub-pixel positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.geometry import inverse, make_pose, transform_points
from nbs_edge.sims import meshes

BOARD_THICKNESS_M = 0.002
BOARD_NAME = "charuco_board"


def board_pose(center_xyz: np.ndarray, yaw: float, spec: BoardSpec, margin_m: float = 0.0) -> np.ndarray:
    """T_base_board (4, 4): the board frame of a board centred at ``center_xyz`` (top face), turned by ``yaw``."""
    x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    w, h = spec.size_m
    origin = np.asarray(center_xyz, dtype=np.float64) - 0.5 * w * x - 0.5 * h * y
    return make_pose(np.stack([x, y, z], axis=1), origin)


@dataclass(frozen=True, eq=False)
class ImageTexture:
    """An image on a plane: texel (i, j) of ``image`` [H, W] (values in [0, 1]) covers plane coordinates
    [j, j+1) x [i, i+1) * ``texel_m`` - ``offset_m`` of the frame ``T_world_plane``'s x, y axes."""

    image: np.ndarray  # [H, W] float in [0, 1] (grey)
    T_world_plane: np.ndarray  # [4, 4]
    texel_m: float
    offset_m: float = 0.0
    _levels: list[np.ndarray] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        import cv2

        lv = [np.asarray(self.image, dtype=np.float32)]
        while min(lv[-1].shape) >= 4:
            a = lv[-1]
            h, w = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
            lv.append(cv2.resize(a[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
        self._levels.extend(lv)
        object.__setattr__(self, "_T_plane_world", inverse(self.T_world_plane))

    def plane_coords(self, points: np.ndarray) -> np.ndarray:
        """Plane coordinates (N, 2) in metres of world points (N, 3)."""
        return transform_points(self._T_plane_world, points)[:, :2]  # type: ignore[attr-defined]

    def _sample(self, level: int, uv: np.ndarray) -> np.ndarray:
        """Bilinear sample of pyramid ``level`` at texel-0 coordinates uv (N, 2) (edge texels extend outwards)."""
        img = self._levels[level]
        s = 2.0 ** level
        x = uv[:, 0] / s - 0.5
        y = uv[:, 1] / s - 0.5
        h, w = img.shape
        x0 = np.clip(np.floor(x), 0, w - 1)
        y0 = np.clip(np.floor(y), 0, h - 1)
        x1 = np.clip(x0 + 1, 0, w - 1)
        y1 = np.clip(y0 + 1, 0, h - 1)
        fx = np.clip(x - x0, 0.0, 1.0)
        fy = np.clip(y - y0, 0.0, 1.0)
        xi0, xi1, yi0, yi1 = x0.astype(np.int64), x1.astype(np.int64), y0.astype(np.int64), y1.astype(np.int64)
        top = img[yi0, xi0] * (1 - fx) + img[yi0, xi1] * fx
        bot = img[yi1, xi0] * (1 - fx) + img[yi1, xi1] * fx
        return top * (1 - fy) + bot * fy

    def evaluate(self, points: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
        """Albedo (N, 3) at world points (N, 3); ``footprint_m`` (N,) is each hit's pixel size on the plane."""
        uv = (self.plane_coords(np.asarray(points, dtype=np.float64)) + self.offset_m) / self.texel_m
        if footprint_m is None:
            level = np.zeros(len(uv))
        else:
            level = np.clip(np.log2(np.maximum(np.asarray(footprint_m) / self.texel_m, 1e-12)), 0,
                            len(self._levels) - 1)
        lo = np.floor(level).astype(np.int64)
        frac = level - lo
        out = np.zeros(len(uv))
        for k in np.unique(lo):
            sel = lo == k
            a = self._sample(int(k), uv[sel])
            if k + 1 < len(self._levels):
                b = self._sample(int(k) + 1, uv[sel])
                a = a * (1 - frac[sel]) + b * frac[sel]
            out[sel] = a
        return np.repeat(out[:, None], 3, axis=1)


@dataclass(frozen=True)
class BoardPlacement:
    """Where the sim's board lies: its spec, T_base_board, and its mesh and texture."""

    spec: BoardSpec
    T_base_board: np.ndarray  # [4, 4]
    vertices: np.ndarray  # [V, 3]
    faces: np.ndarray  # [F, 3]
    texture: ImageTexture


def place_board(spec: BoardSpec, center_xy: tuple[float, float], table_z: float, yaw: float,
                texels_per_square: int = 64) -> BoardPlacement:
    """The board plate (board plus a half-square white margin, ``BOARD_THICKNESS_M`` thick) on the table."""
    margin = 0.5 * spec.square_m
    margin_px = texels_per_square // 2
    texel = spec.square_m / texels_per_square
    top = np.array([center_xy[0], center_xy[1], table_z + BOARD_THICKNESS_M])
    T = board_pose(top, yaw, spec)
    w, h = spec.size_m
    v, f = meshes.box((w + 2 * margin, h + 2 * margin, BOARD_THICKNESS_M))
    c, s = np.cos(yaw), np.sin(yaw)
    v = v @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T + top - [0.0, 0.0, BOARD_THICKNESS_M / 2]
    img = spec.image(texels_per_square, margin_px).astype(np.float64) / 255.0
    return BoardPlacement(spec, T, v, f, ImageTexture(img, T, texel, margin))


__all__ = ["BOARD_NAME", "BOARD_THICKNESS_M", "BoardPlacement", "ImageTexture", "board_pose", "place_board"]
