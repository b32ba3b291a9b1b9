"""Closed-form projection Jacobian (fisher.jacobian) against batched autograd through splat.project (float64)."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.fisher.hessian import analytic_jacobian, compute_hessian, exact_hessian, projection_jacobian
from nbs_edge.fisher.jacobian import analytic_projection_jacobian
from nbs_edge.splat.project import project_gaussians
from nbs_edge.splat.types import RasterCamera
from tests.fisher.conftest import camera_looking_at, make_params

RTOL = 1e-6


def _assert_close(J_ref: torch.Tensor, J: torch.Tensor) -> None:
    """Per (row, column) entry: max error relative to that entry's max magnitude over the Gaussians."""
    scale = J_ref.abs().amax(dim=0).clamp_min(1e-12)
    rel = ((J - J_ref).abs().amax(dim=0) / scale).max()
    assert rel < RTOL, f"relative error {rel:.3e}"


def _clamped(params, camera) -> torch.Tensor:
    """[N] bool: x/z or y/z outside the 1.3x field-of-view limits of project.py (in front of the camera)."""
    p = params.means @ camera.viewmat[:3, :3].T + camera.viewmat[:3, 3]
    fx, fy, cx, cy = camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2]
    ux, uy = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    lim = 0.3 * 0.5 * camera.width / fx
    out_x = (ux > (camera.width - cx) / fx + lim) | (ux < -cx / fx - lim)
    lim = 0.3 * 0.5 * camera.height / fy
    out_y = (uy > (camera.height - cy) / fy + lim) | (uy < -cy / fy - lim)
    return (out_x | out_y) & (p[:, 2] > camera.near)


@pytest.mark.parametrize(("eye", "spread"), [
    ((0.0, 0.0, 0.0), 0.6),  # frontal, everything inside the frustum
    ((1.6, -0.8, 0.4), 0.8),  # oblique
    ((-2.0, 1.1, 1.5), 1.0),  # strongly oblique
    ((0.0, 0.0, 0.0), 4.0),  # many beyond the 1.3x FoV clamp
])
def test_analytic_equals_autograd(eye, spread):
    params = make_params(400, seed=3, spread=spread)
    camera = camera_looking_at(eye)
    J_ref, _ = projection_jacobian(params, camera)
    J, proj = analytic_jacobian(params, camera)
    assert J.shape == J_ref.shape == (400, 7, 11)
    _assert_close(J_ref, J)
    assert torch.equal(proj.radii, project_gaussians(params.means, params.quats, params.scales, camera.viewmat,
                                                     camera.K, camera.width, camera.height,
                                                     opacities=params.opacities).radii)


def test_clamp_region_is_exercised_and_matches():
    params = make_params(400, seed=5, spread=4.0)
    camera = camera_looking_at((0.0, 0.0, 0.0))
    clamped = _clamped(params, camera)
    assert 20 < int(clamped.sum()) < 380  # both regimes present
    J_ref, _ = projection_jacobian(params, camera)
    J, _ = analytic_jacobian(params, camera)
    _assert_close(J_ref[clamped], J[clamped])
    _assert_close(J_ref[~clamped], J[~clamped])


def test_gaussians_behind_camera_and_non_unit_quats():
    """Depth-culled Gaussians (z = 1 substitute in project.py) and raw quaternions of any norm."""
    g = torch.Generator().manual_seed(7)
    params = make_params(200, seed=7, centre=(0.0, 0.0, 0.2), spread=0.8)  # z in [-0.3, 0.7]: some behind
    camera = RasterCamera(viewmat=torch.eye(4, dtype=torch.float64), K=camera_looking_at((0.0, 0.0, 0.0)).K,
                          width=16, height=16)
    quats = params.quats * (0.5 + 2 * torch.rand(200, 1, generator=g, dtype=torch.float64))
    means, scales = params.means.clone().requires_grad_(True), params.scales.clone().requires_grad_(True)
    q = quats.clone().requires_grad_(True)
    proj = project_gaussians(means, q, scales, camera.viewmat, camera.K, camera.width, camera.height,
                             camera.near, camera.far)
    assert bool((proj.depths <= camera.near).any()) and bool((proj.depths > camera.near).any())
    outs = [proj.means2d[:, 0], proj.means2d[:, 1], *proj.conics.unbind(-1), proj.depths]
    J_ref = torch.zeros(200, 7, 11, dtype=torch.float64)
    J_ref[:, 5, 10] = 1.0
    for r, o in zip((0, 1, 2, 3, 4, 6), outs, strict=True):
        gm, gs, gq = torch.autograd.grad(o.sum(), (means, scales, q), retain_graph=True, allow_unused=True)
        for cols, gr in ((slice(0, 3), gm), (slice(3, 6), gs), (slice(6, 10), gq)):
            if gr is not None:
                J_ref[:, r, cols] = gr
    J = analytic_projection_jacobian(params.means, quats, params.scales, camera.viewmat, camera.K, camera.width,
                                     camera.height, camera.near, camera.far)
    _assert_close(J_ref, J)


def test_exact_hessian_uses_a_jacobian_equal_to_autograd():
    """diag(J^T G J) with the analytic J equals the same contraction with the autograd J (einsum)."""
    params = make_params(30, seed=11)
    camera = camera_looking_at((0.9, -0.4, 0.3))
    H = exact_hessian(params, camera)
    J_ref, proj = projection_jacobian(params, camera)
    from nbs_edge.fisher.gram import gram_torch
    from nbs_edge.splat.binning import bin_gaussians

    bins = bin_gaussians(proj.means2d.detach(), proj.radii, proj.depths.detach(), camera.width, camera.height)
    stats = gram_torch(proj.means2d.detach(), proj.conics.detach(), params.opacities, params.colors,
                       proj.depths.detach(), bins, None, "per_channel")
    G_rgb = torch.zeros(30, 7, 7, dtype=torch.float64)
    G_rgb[:, :6, :6] = stats.rgb
    ref_rgb = torch.einsum("nat,nab,nbt->nt", J_ref, G_rgb, J_ref).clamp_min(0.0)
    ref_depth = torch.einsum("nat,nab,nbt->nt", J_ref, stats.depth, J_ref).clamp_min(0.0)
    assert ref_rgb.abs().max() > 0
    torch.testing.assert_close(H.rgb[:, :11], ref_rgb, rtol=1e-9, atol=1e-12 * float(ref_rgb.abs().max()))
    torch.testing.assert_close(H.depth[:, :11], ref_depth, rtol=1e-9, atol=1e-12 * float(ref_depth.abs().max()))
    torch.testing.assert_close(compute_hessian(params, camera, "exact").rgb, H.rgb)
