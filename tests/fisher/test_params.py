"""GaussianParams validation and the SH coefficient Hessian against autograd."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.fisher.hessian import exact_hessian
from nbs_edge.fisher.params import GaussianParams, layout, sh_hessian
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.sh import eval_sh, sh_basis
from tests.fisher.conftest import make_params


def test_layout_and_normalised_quats():
    assert layout(3)["colors"] == slice(11, 14) and layout(1)["quats"] == slice(6, 10)
    p = make_params(5)
    torch.testing.assert_close(p.quats.norm(dim=1), torch.ones(5, dtype=torch.float64))


def test_bad_shapes_are_typed_errors():
    z = torch.zeros(3, 3)
    with pytest.raises(DataError, match="quats"):
        GaussianParams(z, torch.zeros(3, 3), z, torch.zeros(3), z)
    with pytest.raises(DataError, match="zero quaternion"):
        GaussianParams(z, torch.zeros(3, 4), z + 1, torch.zeros(3), z)


def test_sh_hessian_matches_autograd(tiny):
    """d colour / d sh_k = Y_k(dir): the SH rows of the Hessian follow from the colour rows."""
    params, cam = tiny
    g = torch.Generator().manual_seed(1)
    dirs = torch.nn.functional.normalize(params.means, dim=1)
    coeffs = 0.1 * torch.randn(params.num_gaussians, 4, 3, generator=g, dtype=torch.float64)
    coeffs[:, 0] += 1.5  # keep colours positive (the clamp at 0 is inactive)

    def render(c):
        colors = eval_sh(1, c, dirs) + 0.5
        return rasterize(params.means, params.quats, params.scales, params.opacities, colors, cam,
                         backend="reference").color.reshape(-1)

    J = torch.autograd.functional.jacobian(render, coeffs)  # [H*W*3, N, 4, 3]
    brute = (J ** 2).sum(0)
    colors = eval_sh(1, coeffs, dirs) + 0.5
    h = exact_hessian(GaussianParams(params.means, params.quats, params.scales, params.opacities, colors), cam)
    torch.testing.assert_close(sh_hessian(h.group("rgb", "colors"), sh_basis(1, dirs)), brute, rtol=1e-8, atol=1e-12)
