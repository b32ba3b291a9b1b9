"""The pure-torch reference: gradients by gradcheck (float64) and compositing against a brute-force
per-pixel loop written straight from the rules (no tiles, no cumprod)."""

from __future__ import annotations

import math

import torch

from nbs_edge.splat.binning import bin_gaussians
from nbs_edge.splat.project import project_gaussians
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.reference import composite_reference
from nbs_edge.splat.types import RasterCamera


def brute_force_composite(means2d, conics, opacities, features, order, width, height):
    """Per pixel, front to back over ``order`` (depth-sorted ids), gsplat's rules, in Python floats."""
    out = torch.zeros(height, width, features.shape[1], dtype=torch.float64)
    t_final = torch.ones(height, width, dtype=torch.float64)
    stopped = 0
    for yy in range(height):
        for xx in range(width):
            T = 1.0
            acc = torch.zeros(features.shape[1], dtype=torch.float64)
            for i in order.tolist():
                dx = float(means2d[i, 0]) - (xx + 0.5)
                dy = float(means2d[i, 1]) - (yy + 0.5)
                a, b, c = (float(v) for v in conics[i])
                sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                if sigma < 0:
                    continue
                alpha = min(0.99, float(opacities[i]) * math.exp(-sigma))
                if alpha < 1.0 / 255.0:
                    continue
                next_T = T * (1 - alpha)
                if next_T <= 1e-4:
                    stopped += 1
                    break
                acc += alpha * T * features[i].double()
                T = next_T
            out[yy, xx] = acc
            t_final[yy, xx] = T
    return out, 1 - t_final, stopped


def one_tile_scene(n=12, seed=0, dtype=torch.float64, opacity_hi=0.9):
    """16 x 16 image (one tile): tile membership cannot change under small perturbations."""
    g = torch.Generator().manual_seed(seed)
    means = torch.cat([(torch.rand(n, 2, generator=g) * 2 - 1) * 0.25, 2.0 + torch.rand(n, 1, generator=g)], 1)
    quats = torch.randn(n, 4, generator=g)
    scales = 0.05 + 0.1 * torch.rand(n, 3, generator=g)
    opacities = 0.2 + (opacity_hi - 0.2) * torch.rand(n, generator=g)
    colors = torch.rand(n, 2, generator=g)
    K = torch.tensor([[20.0, 0, 7.6], [0, 21.0, 8.3], [0, 0, 1]], dtype=dtype)
    angle = torch.tensor(0.1, dtype=dtype)
    viewmat = torch.eye(4, dtype=dtype)
    viewmat[0, 0], viewmat[0, 2], viewmat[2, 0], viewmat[2, 2] = angle.cos(), angle.sin(), -angle.sin(), angle.cos()
    viewmat[:3, 3] = torch.tensor([0.02, -0.03, 0.1], dtype=dtype)
    return [t.to(dtype) for t in (means, quats, scales, opacities, colors)], viewmat, K


def test_gradcheck_all_parameters_and_pose():
    params, viewmat, K = one_tile_scene()
    background = torch.tensor([0.3, 0.6], dtype=torch.float64)

    def render(means, quats, scales, opacities, colors, viewmat):
        cam = RasterCamera(viewmat=viewmat, K=K, width=16, height=16)
        out = rasterize(means, quats, scales, opacities, colors, cam, background=background,
                        render_normals=True, backend="reference")
        return out.color, out.depth, out.alpha, out.normals

    inputs = tuple(p.clone().requires_grad_(True) for p in params) + (viewmat.clone().requires_grad_(True),)
    # fast mode compares u^T J v for random u, v (full Jacobians would need ~1800 backward passes)
    assert torch.autograd.gradcheck(render, inputs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


def test_reference_matches_brute_force_including_early_stop():
    params, viewmat, K = one_tile_scene(n=40, seed=3, opacity_hi=0.99)
    params[3][:] = 0.6 + 0.39 * torch.rand(40, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    params[2][:] *= 2.0  # big, opaque, overlapping: many pixels hit the T <= 1e-4 stop
    proj = project_gaussians(*params[:3], viewmat, K, 16, 16)
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, 16, 16)
    feats = torch.cat([params[4], proj.depths[:, None]], 1)
    out, alpha = composite_reference(proj.means2d, proj.conics, params[3], feats, bins)
    order = bins.isect_gauss.long()  # one tile: the depth order
    expected, expected_alpha, stopped = brute_force_composite(proj.means2d, proj.conics, params[3], feats,
                                                              order, 16, 16)
    assert stopped > 10, "scene does not exercise the early stop"
    assert torch.allclose(out, expected, rtol=1e-10, atol=1e-12)
    assert torch.allclose(alpha, expected_alpha, rtol=1e-10, atol=1e-12)


def test_multi_tile_reference_matches_brute_force_per_tile_lists():
    """Across tiles each pixel sees exactly the Gaussians binned to its tile, in depth order."""
    g = torch.Generator().manual_seed(7)
    n = 60
    means = torch.cat([(torch.rand(n, 2, generator=g) * 2 - 1) * 0.8, 2.0 + torch.rand(n, 1, generator=g)], 1)
    quats, scales = torch.randn(n, 4, generator=g), 0.03 + 0.08 * torch.rand(n, 3, generator=g)
    opac, colors = 0.1 + 0.8 * torch.rand(n, generator=g), torch.rand(n, 3, generator=g)
    K = torch.tensor([[30.0, 0, 20.0], [0, 30.0, 17.0], [0, 0, 1]])
    proj = project_gaussians(means, quats, scales, torch.eye(4), K, 40, 34)
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, 40, 34)
    out, alpha = composite_reference(proj.means2d, proj.conics, opac, colors, bins)
    for tile in range(bins.tiles_x * bins.tiles_y):
        ids = bins.isect_gauss[bins.tile_offsets[tile]:bins.tile_offsets[tile + 1]].long()
        tx, ty = tile % bins.tiles_x, tile // bins.tiles_x
        sub_out, sub_alpha, _ = brute_force_composite(proj.means2d - torch.tensor([16.0 * tx, 16.0 * ty]),
                                                      proj.conics, opac, colors, ids,
                                                      min(16, 40 - 16 * tx), min(16, 34 - 16 * ty))
        ys, xs = slice(16 * ty, 16 * ty + sub_out.shape[0]), slice(16 * tx, 16 * tx + sub_out.shape[1])
        assert torch.allclose(out[ys, xs].double(), sub_out, atol=1e-5), tile
        assert torch.allclose(alpha[ys, xs].double(), sub_alpha, atol=1e-5), tile
