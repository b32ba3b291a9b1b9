"""The C SH evaluation (native.sh_colors_native) against the torch reference sh.view_colors_torch in float64:
colours and the gradients of sh0, shN, means and the camera centre, every degree, the clamp at 0 included."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.splat import kernel
from nbs_edge.splat.native import sh_colors_native
from nbs_edge.splat.sh import view_colors_torch
from tests.torch_threads import one_thread

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")
TOL = 1e-5


def _inputs(n: int, seed: int, dtype: torch.dtype):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g)
    campos = torch.tensor([0.3, -1.9, 2.2])
    sh0 = torch.randn(n, 1, 3, generator=g)  # colours on both sides of the clamp at 0
    shN = 0.5 * torch.randn(n, 15, 3, generator=g)
    return [t.to(dtype).requires_grad_(True) for t in (means, campos, sh0, shN)]


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_colours_and_gradients_match_torch(degree, rel_err):
    with one_thread():
        results = []
        for native in (True, False):
            leaves = _inputs(500, degree, torch.float32 if native else torch.float64)
            colors = (sh_colors_native if native else view_colors_torch)(*leaves, degree)
            cot = torch.randn(colors.shape, generator=torch.Generator().manual_seed(0)).to(colors.dtype)
            (colors * cot).sum().backward()
            results.append([colors.detach()] + [t.grad for t in leaves])
    names = ("colors", "means", "campos", "sh0", "shN")
    assert bool((results[1][0] == 0).any()) and bool((results[1][0] > 0).any())  # the clamp is exercised
    for name, a, b in zip(names, *results, strict=True):
        assert float(b.abs().max()) > 0, name
        assert rel_err(a, b) <= TOL, (name, degree, rel_err(a, b))
    k = (degree + 1) ** 2 - 1
    assert not bool(results[0][4][:, k:].any())  # coefficients above the active degree get nothing


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_fisher_sh_jacobian_matches_torch(degree):
    """native.sh_color_jacobian_native (FisherRF's d colour / d SH) against the torch path in float64."""
    from nbs_edge.fisher.sh_hessian import sh_color_jacobian
    from nbs_edge.splat.native import sh_color_jacobian_native

    g = torch.Generator().manual_seed(10 + degree)
    means, campos = torch.randn(400, 3, generator=g), torch.tensor([0.3, -1.9, 2.2])
    colors = torch.rand(400, 3, generator=g) - 0.3
    colors[colors < 0] = 0.0  # a clamped channel: zero derivative
    native = sh_color_jacobian_native(means, colors, campos, degree)
    ref = sh_color_jacobian(means.double(), colors.double(), campos.double(), degree, native=False)
    assert native.shape == ref.shape == (400, (degree + 1) ** 2, 3)
    assert bool((native == 0).any()) and bool((native != 0).any())
    assert float((native.double() - ref).abs().max()) < TOL
    assert torch.equal(sh_color_jacobian(means, colors, campos, degree), native)  # the float32 default path
