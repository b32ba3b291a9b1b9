"""Activated Gaussian parameters as one view's Hessian sees them, and their flat layout.

Columns of a Hessian diagonal [N, P] follow ``layout(C)``: means (3), scales (3, exp-activated),
quats (4, the unit quaternion w x y z), opacities (1, sigmoid-activated), colors: the view colour
(C columns) or, when ``GaussianParams.sh_jac`` is set (``from_model`` does it for RGB), the SH
coefficients of every active band (K * C columns, k-major; ``fisher.sh_hessian``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.fisher.sh_hessian import sh_color_jacobian

GROUPS = ("means", "scales", "quats", "opacities", "colors")
GEOMETRY_WIDTH = 11  # means 3 + scales 3 + quats 4 + opacity 1


def layout(channels: int, sh_bases: int = 1) -> dict[str, slice]:
    """Column slices of each parameter group in a flat [N, P] Hessian (P = 11 + sh_bases * channels)."""
    return {"means": slice(0, 3), "scales": slice(3, 6), "quats": slice(6, 10), "opacities": slice(10, 11),
            "colors": slice(11, 11 + sh_bases * channels)}


@dataclass
class GaussianParams:
    """Activated parameters of N Gaussians (detached copies; the Hessian code makes its own leaves)."""

    means: Tensor  # [N, 3]
    quats: Tensor  # [N, 4] unit, w x y z
    scales: Tensor  # [N, 3] > 0
    opacities: Tensor  # [N] in [0, 1]
    colors: Tensor  # [N, C]
    sh_jac: Tensor | None = None  # [N, K, C] d colour / d SH coefficient (None: colour columns are the view colour)

    def __post_init__(self) -> None:
        N = self.means.shape[0] if self.means.dim() == 2 else -1
        shapes = {"means": (N, 3), "quats": (N, 4), "scales": (N, 3), "opacities": (N,)}
        for name, shape in shapes.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape:
                raise DataError(f"GaussianParams: {name} must be {list(shape)}, got {tuple(t.shape)}")
        if self.colors.dim() != 2 or self.colors.shape[0] != N or self.colors.shape[1] < 1:
            raise DataError(f"GaussianParams: colors must be [N={N}, C>=1], got {tuple(self.colors.shape)}")
        if self.sh_jac is not None:
            if self.sh_jac.dim() != 3 or self.sh_jac.shape[0] != N or self.sh_jac.shape[2] != self.colors.shape[1]:
                raise DataError(f"GaussianParams: sh_jac must be [N={N}, K, C={self.colors.shape[1]}], got "
                                f"{tuple(self.sh_jac.shape)}")
            self.sh_jac = self.sh_jac.detach()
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

    @property
    def sh_bases(self) -> int:
        """K: SH coefficients per channel in the colour columns (1 without ``sh_jac``)."""
        return 1 if self.sh_jac is None else int(self.sh_jac.shape[1])

    @property
    def num_params(self) -> int:
        """P: columns of this model's Hessian diagonal (``layout(channels, sh_bases)``)."""
        return GEOMETRY_WIDTH + self.sh_bases * self.channels

    def without_sh(self) -> GaussianParams:
        """The same Gaussians with view-colour columns only (the pre-SH parameter space)."""
        return GaussianParams(self.means, self.quats, self.scales, self.opacities, self.colors)

    def to(self, dtype: torch.dtype) -> GaussianParams:
        return GaussianParams(*(getattr(self, g).to(dtype) for g in ("means", "quats", "scales", "opacities",
                                                                      "colors")),
                              sh_jac=None if self.sh_jac is None else self.sh_jac.to(dtype))

    @classmethod
    def from_model(cls, model, camera, sh_degree: int | None = None, rgb_only: bool = True,
                   sh: bool = True) -> GaussianParams:
        """From a ``splat.model.Gaussians`` for the view ``camera`` (RasterCamera): colours seen from it.

        ``sh`` (RGB only): colour columns are the SH coefficients of the active bands (``sh_jac``)."""
        R = camera.viewmat[:3, :3].to(model.means)
        campos = -(R.transpose(0, 1) @ camera.viewmat[:3, 3].to(model.means))
        degree = min(model.sh_degree if sh_degree is None else sh_degree, model.sh_degree)
        with torch.no_grad():
            colors = model.colors_for(campos, degree)
            sh_jac = sh_color_jacobian(model.means, colors, campos, degree) if sh and rgb_only else None
            if not rgb_only and model.num_extras:
                colors = torch.cat([colors, model.extras], dim=-1)
            return cls(model.means, model.quats, model.scales, model.opacities, colors, sh_jac)

