"""Per-pixel uncertainty maps: per-Gaussian uncertainty rendered as a colour channel.

    u_i = sum_theta 1 / (H_train[i, theta] + lambda)       (per_parameter)
    u_i = P / (sum_theta H_train[i, theta] + lambda)       (per_gaussian)
    map_p = sum_i w_ip u_i                                 (alpha-composited, background 0)

H_train is the weighted mix of colour and depth (``combine == "hessian"``), or each output's u is
weighted after the ratio (``"gain"``, the paper's combined score).

Unseen Gaussians have u ~ P / lambda, so maps span many decades: ``save_uncertainty_png`` plots
log10.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.scoring import REDUCTIONS, HTrain, ScoreWeights, combine
from nbs_edge.splat.types import RasterCamera


def gaussian_uncertainty(h_train: HTrain, weights: ScoreWeights, lam: float = 1e-6,
                         reduction: str = "per_parameter") -> Tensor:
    """u [N] from the accumulated training Hessian (see module docstring)."""
    if reduction not in REDUCTIONS:
        raise DataError(f"uncertainty: reduction must be one of {REDUCTIONS}, got {reduction!r}")
    def u(H: Tensor) -> Tensor:
        if reduction == "per_gaussian":
            return H.shape[1] / (H.sum(dim=1) + lam)
        return (1.0 / (H + lam)).sum(dim=1)

    if weights.combine == "hessian":
        return u(combine(h_train, weights))
    return sum(w * u(H) for w, H in ((weights.rgb, h_train.rgb), (weights.depth, h_train.depth)) if w)


def uncertainty_map(params: GaussianParams, h_train: HTrain, camera: RasterCamera, weights: ScoreWeights,
                    lam: float = 1e-6, reduction: str = "per_parameter", backend: str = "auto") -> Tensor:
    """[H, W] per-pixel uncertainty of the view ``camera`` (0 where nothing is rendered)."""
    from nbs_edge.splat.rasterize import rasterize

    if h_train.num_gaussians != params.num_gaussians:
        raise DataError(f"uncertainty: H_train has {h_train.num_gaussians} rows, model {params.num_gaussians}")
    u = gaussian_uncertainty(h_train, weights, lam, reduction).to(params.means.dtype)
    with torch.no_grad():
        out = rasterize(params.means, params.quats, params.scales, params.opacities, u[:, None], camera,
                        backend=backend)
    return out.color[..., 0]


def save_uncertainty_png(umap: Tensor, path: str | Path, title: str = "uncertainty (log10)") -> Path:
    """Plot log10 of an uncertainty map [H, W] to a PNG (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = torch.log10(umap.detach().double().clamp_min(1e-12)).cpu().numpy()
    fig, ax = plt.subplots(figsize=(5, 4))
    im = ax.imshow(data, cmap="magma")
    ax.set_title(title)
    ax.axis("off")
    fig.colorbar(im, ax=ax)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
