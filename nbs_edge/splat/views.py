"""Training views: one posed image with its optional depth, normal and mask targets.

A ``TrainingView`` is validated when built (``DataError`` naming the view and the field), so a bad
capture is rejected before it can reach a running trainer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, inverse
from nbs_edge.splat.types import RasterCamera

if TYPE_CHECKING:
    from nbs_edge.splat.losses import SsimTarget


def _as_tensor(x: Tensor | np.ndarray | None, dtype: torch.dtype) -> Tensor | None:
    if x is None:
        return None
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    return x.detach().to(dtype=dtype, device="cpu").contiguous()


@dataclass
class TrainingView:
    """One training image.

    image: [H, W, 3] float in [0, 1]; camera: pinhole intrinsics (no distortion; undistort first);
    T_world_camera: [4, 4] float64 (OpenCV camera); depth: [H, W] aligned metric depth (0 = none),
    the target of MSE/L1 depth losses and of the normal targets; mono_depth: [H, W] first-stage
    (globally aligned) depth, the Pearson target (falls back to ``depth``); normals: [H, W, 3]
    camera-frame target normals (else derived from ``depth``); object_mask: [H, W] {0, 1};
    valid_mask: [H, W] bool, pixels that count in the losses; depth_confidence: [H, W] in [0, 1], how far
    the sensor corroborates ``depth`` per pixel (the hybrid loss's metric weight, the free-space
    regulariser's surface; None: no such evidence).

    A touch view is depth-only (``image=None``, ``depth_only``): the touch camera's intrinsics, its
    z-depth of the contact patch as ``depth`` (required), the patch as ``valid_mask`` and
    ``depth_weight`` [H, W] >= 0, the per-pixel weight of its loss (``splat.touch_loss``). It has no
    colour, mask or normal targets and no camera correction (its pose comes from the arm).
    """

    image: Tensor | None
    camera: PinholeCamera
    T_world_camera: np.ndarray
    depth: Tensor | None = None
    mono_depth: Tensor | None = None
    normals: Tensor | None = None
    object_mask: Tensor | None = None
    valid_mask: Tensor | None = None
    name: str = "view"
    depth_weight: Tensor | None = None
    depth_confidence: Tensor | None = None
    _raster: RasterCamera | None = field(default=None, init=False, repr=False, compare=False)
    _normals_cache: tuple[Tensor, Tensor] | None = field(default=None, init=False, repr=False, compare=False)
    _ssim_cache: SsimTarget | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"TrainingView '{self.name}'"
        if not isinstance(self.camera, PinholeCamera):
            raise DataError(f"{where}: camera must be a PinholeCamera, got {type(self.camera).__name__}")
        if self.camera.dist and any(d != 0 for d in self.camera.dist):
            raise DataError(f"{where}: camera has distortion {self.camera.dist}; undistort the image first")
        H, W = self.camera.height, self.camera.width
        if self.image is None:
            self._check_depth_only(where)
        else:
            self.image = _as_tensor(self.image, torch.float32)
            if self.image.dim() != 3 or self.image.shape[-1] != 3:
                raise DataError(f"{where}: image must be [H, W, 3], got {tuple(self.image.shape)}")
            if self.image.shape[0] == 0 or self.image.shape[1] == 0:
                raise DataError(f"{where}: image is empty {tuple(self.image.shape)}")
            if tuple(self.image.shape[:2]) != (H, W):
                raise DataError(f"{where}: image {tuple(self.image.shape[:2])} != camera size {(H, W)}")
            if not bool(torch.isfinite(self.image).all()):
                raise DataError(f"{where}: image contains NaN or inf")
            if self.depth_weight is not None:
                raise DataError(f"{where}: depth_weight is for depth-only (touch) views")
        T = np.asarray(self.T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise DataError(f"{where}: T_world_camera must be a finite 4x4 pose")
        if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise DataError(f"{where}: T_world_camera is not a rigid transform")
        self.T_world_camera = T
        self.depth = self._map(self.depth, "depth", torch.float32, (H, W), finite=False)
        self.mono_depth = self._map(self.mono_depth, "mono_depth", torch.float32, (H, W), finite=False)
        self.normals = self._map(self.normals, "normals", torch.float32, (H, W, 3), finite=True)
        self.object_mask = self._map(self.object_mask, "object_mask", torch.float32, (H, W), finite=True)
        self.valid_mask = self._map(self.valid_mask, "valid_mask", torch.bool, (H, W), finite=False)
        self.depth_weight = self._map(self.depth_weight, "depth_weight", torch.float32, (H, W), finite=True)
        if self.depth_weight is not None and bool((self.depth_weight < 0).any()):
            raise DataError(f"{where}: depth_weight has negative values")
        self.depth_confidence = self._map(self.depth_confidence, "depth_confidence", torch.float32, (H, W),
                                          finite=True)
        if self.depth_confidence is not None and not bool(((self.depth_confidence >= 0)
                                                           & (self.depth_confidence <= 1)).all()):
            raise DataError(f"{where}: depth_confidence must lie in [0, 1]")
        for name in ("depth", "mono_depth"):
            d = getattr(self, name)
            if d is not None:
                # NaN/inf depth means "no reading": store it as 0, the project's convention
                setattr(self, name, torch.where(torch.isfinite(d), d, torch.zeros_like(d)))

    def _check_depth_only(self, where: str) -> None:
        if self.depth is None:
            raise DataError(f"{where}: a depth-only (touch) view needs a depth target")
        for name in ("mono_depth", "normals", "object_mask"):
            if getattr(self, name) is not None:
                raise DataError(f"{where}: a depth-only (touch) view has no {name}")

    @property
    def depth_only(self) -> bool:
        """A touch view: depth supervision only (no image)."""
        return self.image is None

    def _map(self, x: Tensor | np.ndarray | None, name: str, dtype: torch.dtype, shape: tuple[int, ...],
             finite: bool) -> Tensor | None:
        t = _as_tensor(x, dtype)
        if t is None:
            return None
        if tuple(t.shape) != shape:
            raise DataError(f"TrainingView '{self.name}': {name} must be {list(shape)}, got {list(t.shape)}")
        if finite and not bool(torch.isfinite(t).all()):
            raise DataError(f"TrainingView '{self.name}': {name} contains NaN or inf")
        return t

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def raster_camera(self) -> RasterCamera:
        """The rasterizer camera (viewmat = T_camera_world, float32), built once."""
        if self._raster is None:
            viewmat = torch.from_numpy(inverse(self.T_world_camera)).float()
            K = torch.from_numpy(self.camera.K).float()
            self._raster = RasterCamera(viewmat=viewmat, K=K, width=self.width, height=self.height)
        return self._raster

    @property
    def pearson_target(self) -> Tensor | None:
        """Depth the Pearson loss compares against: the mono (first-stage) depth, else the aligned depth."""
        return self.mono_depth if self.mono_depth is not None else self.depth

    def target_normals(self) -> tuple[Tensor, Tensor] | None:
        """(normals [H, W, 3], valid [H, W]) given or derived from the aligned depth, cached; None if neither."""
        if self._normals_cache is None:
            from nbs_edge.splat.losses import normals_from_depth

            if self.normals is not None:
                n = self.normals
                valid = n.norm(dim=-1) > 0.5
            elif self.depth is not None:
                n, valid = normals_from_depth(self.depth, self.raster_camera.K)
            else:
                return None
            if self.valid_mask is not None:
                valid = valid & self.valid_mask
            self._normals_cache = (n, valid)
        return self._normals_cache

    def ssim_target(self) -> SsimTarget:
        """The image's SSIM window moments (losses.ssim_target), computed once."""
        if self._ssim_cache is None:
            from nbs_edge.splat.losses import ssim_target

            self._ssim_cache = ssim_target(self.image)
        return self._ssim_cache

    def to_dict(self) -> dict:
        """Tensors and plain values only (checkpoint-safe)."""
        c = self.camera
        camera = {"width": int(c.width), "height": int(c.height), "fx": float(c.fx), "fy": float(c.fy),
                  "cx": float(c.cx), "cy": float(c.cy), "dist": [float(d) for d in c.dist]}
        out: dict = {"name": self.name, "camera": camera,
                     "T_world_camera": torch.from_numpy(self.T_world_camera.copy()), "image": self.image}
        for key in ("depth", "mono_depth", "normals", "object_mask", "valid_mask", "depth_weight", "depth_confidence"):
            out[key] = getattr(self, key)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> TrainingView:
        return cls(image=d["image"], camera=PinholeCamera.from_dict(d["camera"]),
                   T_world_camera=d["T_world_camera"].numpy(), depth=d.get("depth"),
                   mono_depth=d.get("mono_depth"), normals=d.get("normals"),
                   object_mask=d.get("object_mask"), valid_mask=d.get("valid_mask"), name=str(d.get("name", "view")),
                   depth_weight=d.get("depth_weight"), depth_confidence=d.get("depth_confidence"))


# --------------------------------------------------------------------------- synthetic scenes (tests, benchmarks)


def orbit_poses(n: int, radius: float = 1.0, height: float = 0.4, target=(0.0, 0.0, 0.0),
                phase: float = 0.0) -> list[np.ndarray]:
    """``n`` camera poses T_world_camera evenly spaced on a circle around ``target``, looking at it."""
    from nbs_edge.geometry import look_at

    t = np.asarray(target, dtype=np.float64)
    poses = []
    for i in range(n):
        a = phase + 2 * np.pi * i / n
        eye = t + np.array([radius * np.cos(a), radius * np.sin(a), height])
        poses.append(look_at(eye, t))
    return poses


def render_views(model, camera: PinholeCamera, poses: list[np.ndarray], backend: str = "auto",
                 name: str = "synthetic") -> list[TrainingView]:
    """Render ``model`` (Gaussians) at ``poses`` as targets: image, depth (alpha-normalised, 0 where the
    alpha is below 0.5), object mask (sigmoid of the first extra channel > 0.5, if any)."""
    views = []
    with torch.no_grad():
        for i, T in enumerate(poses):
            v = TrainingView(torch.zeros(camera.height, camera.width, 3), camera, T, name=f"{name}{i}")
            out = model.render(v.raster_camera, backend=backend)
            depth = torch.where(out.alpha > 0.5, out.depth_normalized, torch.zeros_like(out.alpha))
            mask = (torch.sigmoid(out.color[..., 3]) > 0.5).float() if model.num_extras else None
            views.append(TrainingView(out.color[..., :3].clamp(0, 1), camera, T, depth=depth, mono_depth=depth,
                                      object_mask=mask, name=f"{name}{i}"))
    return views
