"""The input of every prior: one posed RGB-D view, validated once."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera


@dataclass(frozen=True, eq=False)
class PriorView:
    """One captured view as the priors see it.

    rgb: np.ndarray            # [H, W, 3] uint8 RGB
    depth: np.ndarray          # [H, W] float32 sensor depth, metres, 0 = no reading
    camera: PinholeCamera      # intrinsics of rgb and depth (registered)
    T_world_camera: np.ndarray # [4, 4] float64 camera pose, OpenCV camera frame
    view_id: a label used in error messages and reports
    seq, t_device_ns: provenance of the source frame (a twin's prior models find its truth by them)
    """

    rgb: np.ndarray
    depth: np.ndarray
    camera: PinholeCamera
    T_world_camera: np.ndarray = field(default_factory=lambda: np.eye(4))
    view_id: int | str = 0
    seq: int | None = None
    t_device_ns: int | None = None

    def __post_init__(self) -> None:
        h, w = self.camera.height, self.camera.width
        where = f"view {self.view_id}"
        if not isinstance(self.rgb, np.ndarray) or self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            got = f"{getattr(self.rgb, 'shape', None)} {getattr(self.rgb, 'dtype', type(self.rgb).__name__)}"
            raise DataError(f"{where}: rgb must be uint8 [{h}, {w}, 3] (camera size), got {got}")
        if not isinstance(self.depth, np.ndarray) or self.depth.shape != (h, w):
            raise DataError(f"{where}: depth must be [{h}, {w}] (camera size), got {getattr(self.depth, 'shape', None)}")
        if self.depth.dtype != np.float32:
            object.__setattr__(self, "depth", self.depth.astype(np.float32))
        if not np.all(np.isfinite(self.depth)) or np.any(self.depth < 0):
            raise DataError(f"{where}: depth contains NaN, inf or negative values (use 0 for no reading)")
        T = np.asarray(self.T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise DataError(f"{where}: T_world_camera must be a finite 4x4 pose, got shape {T.shape}")
        object.__setattr__(self, "T_world_camera", T)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return (self.camera.height, self.camera.width)

    @property
    def has_sensor_depth(self) -> bool:
        return bool(np.any(self.depth > 0))


def check_image_shape(name: str, arr: np.ndarray, shape: tuple[int, int], where: str = "") -> None:
    """DataError unless ``arr`` is [H, W] = ``shape``."""
    if not isinstance(arr, np.ndarray) or arr.shape != tuple(shape):
        got = getattr(arr, "shape", type(arr).__name__)
        raise DataError(f"{where}{name}: expected shape {tuple(shape)}, got {got}")


def check_masks(masks: np.ndarray, shape: tuple[int, int], where: str = "") -> np.ndarray:
    """Masks [M, H, W] (bool or 0/1) for an image of ``shape`` (H, W), as bool; DataError otherwise."""
    if not isinstance(masks, np.ndarray) or masks.ndim != 3 or masks.shape[1:] != tuple(shape):
        got = getattr(masks, "shape", type(masks).__name__)
        raise DataError(f"{where}masks: expected [M, {shape[0]}, {shape[1]}] (image size), got {got}")
    if masks.dtype != np.bool_:
        if not np.issubdtype(masks.dtype, np.number) or not np.all((masks == 0) | (masks == 1)):
            raise DataError(f"{where}masks: expected bool or 0/1 values, got dtype {masks.dtype}")
        masks = masks.astype(bool)
    return masks
