"""Activated Gaussian parameters as one view's Hessian sees them, and their flat layout.

Columns of a Hessian diagonal [N, P] follow ``layout(C)``: means (3), scales (3, exp-activated),
quats (4, the unit quaternion w x y z), opacities (1, sigmoid-activated), colors (C, the colour
rendered for the view: SH evaluated, so SH coefficient rows follow by ``sh_hessian``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from nbs_edge.errors import DataError

GROUPS = ("means", "scales", "quats", "opacities", "colors")
GEOMETRY_WIDTH = 11  # means 3 + scales 3 + quats 4 + opacity 1


def layout(channels: int) -> dict[str, slice]:
    """Column slices of each parameter group in a flat [N, P] Hessian (P = 11 + channels)."""
    return {"means": slice(0, 3), "scales": slice(3, 6), "quats": slice(6, 10), "opacities": slice(10, 11),
            "colors": slice(11, 11 + channels)}


@dataclass
class GaussianParams:
    """Activated parameters of N Gaussians (detached copies; the Hessian code makes its own leaves)."""

    means: Tensor  # [N, 3]
    quats: Tensor  # [N, 4] unit, w x y z
    scales: Tensor  # [N, 3] > 0
    opacities: Tensor  # [N] in [0, 1]
    colors: Tensor  # [N, C]

    def __post_init__(self) -> None:
        N = self.means.shape[0] if self.means.dim() == 2 else -1
        shapes = {"means": (N, 3), "quats": (N, 4), "scales": (N, 3), "opacities": (N,)}
        for name, shape in shapes.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape:
                raise DataError(f"GaussianParams: {name} must be {list(shape)}, got {tuple(t.shape)}")
        if self.colors.dim() != 2 or self.colors.shape[0] != N or self.colors.shape[1] < 1:
            raise DataError(f"GaussianParams: colors must be [N={N}, C>=1], got {tuple(self.colors.shape)}")
        for name in GROUPS:
            setattr(self, name, getattr(self, name).detach())
        n = self.quats.norm(dim=-1, keepdim=True)
        if N and bool((n == 0).any()):
            raise DataError("GaussianParams: zero quaternion")
        self.quats = self.quats / n.clamp(min=1e-30)

    @property
    def num_gaussians(self) -> int:
        return int(self.means.shape[0])

    @property
    def channels(self) -> int:
        return int(self.colors.shape[1])

    def to(self, dtype: torch.dtype) -> GaussianParams:
        return GaussianParams(*(getattr(self, g).to(dtype) for g in ("means", "quats", "scales", "opacities",
                                                                      "colors")))

    @classmethod
    def from_model(cls, model, camera, sh_degree: int | None = None, rgb_only: bool = True) -> GaussianParams:
        """From a ``splat.model.Gaussians`` for the view ``camera`` (RasterCamera): colours seen from it."""
        R = camera.viewmat[:3, :3].to(model.means)
        campos = -(R.transpose(0, 1) @ camera.viewmat[:3, 3].to(model.means))
        with torch.no_grad():
            colors = model.colors_for(campos, model.sh_degree if sh_degree is None else sh_degree)
            if not rgb_only and model.num_extras:
                colors = torch.cat([colors, model.extras], dim=-1)
            return cls(model.means, model.quats, model.scales, model.opacities, colors)


def sh_hessian(h_colors: Tensor, basis: Tensor) -> Tensor:
    """Hessian of SH coefficients [N, K, C] from the colour columns [N, C] and the view's basis [N, K].

    d colour_c / d sh_kc = Y_k(dir) (the clamp at 0 and the mean -> direction path ignored, as in
    FisherRF), so H_sh[:, k, c] = Y_k^2 * H_colors[:, c].
    """
    return basis[:, :, None] ** 2 * h_colors[:, None, :]
