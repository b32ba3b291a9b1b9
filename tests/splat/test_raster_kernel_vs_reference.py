"""The compiled C kernel against the pure-torch reference: every output and every parameter gradient.

Metric: per-tensor relative error max|kernel - reference| / max|reference| <= 1e-5 (see conftest).
The reference runs in float64 (the oracle: the kernel computes the projection in double and composites in
float32), so this checks the C projection, SH-free binning and compositing, forward and backward
(transmittance reconstruction, early stop, thresholds, camera gradient) end to end through rasterize().
"""

from __future__ import annotations

import pytest
import torch

from nbs_edge.splat import kernel
from nbs_edge.splat.binning import bin_gaussians
from nbs_edge.splat.project import project_gaussians
from nbs_edge.splat.rasterize import rasterize

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")

TOL = 1e-5
PARAM_NAMES = ("means", "quats", "scales", "opacities", "colors")


def render_with_grads(params, camera, backend, background=None, normals=False, seed=0, dtype=torch.float32):
    """Render in ``dtype``, backprop random cotangents on every output; return (outputs, grads, render)."""
    leaves = [p.detach().to(dtype).clone().requires_grad_(True) for p in params]
    viewmat = camera.viewmat.detach().to(dtype).clone().requires_grad_(True)
    cam = type(camera)(viewmat=viewmat, K=camera.K.to(dtype), width=camera.width, height=camera.height,
                       near=camera.near, far=camera.far)
    bg = None if background is None else background.to(dtype)
    out = rasterize(*leaves, cam, background=bg, render_normals=normals, backend=backend)
    g = torch.Generator().manual_seed(seed)

    def cotangent(t):
        return torch.randn(t.shape, generator=g).to(dtype)

    loss = (out.color * cotangent(out.color)).sum()
    loss = loss + (out.depth * cotangent(out.depth)).sum()
    loss = loss + (out.alpha * cotangent(out.alpha)).sum()
    loss = loss + 0.1 * (out.depth_normalized * cotangent(out.depth)).sum()
    if normals:
        loss = loss + (out.normals * cotangent(out.normals)).sum()
    loss.backward()
    outputs = {"color": out.color, "depth": out.depth, "alpha": out.alpha, "depth_normalized": out.depth_normalized}
    if normals:
        outputs["normals"] = out.normals
    grads = {name: leaf.grad for name, leaf in zip(PARAM_NAMES, leaves, strict=True)}
    grads["viewmat"] = viewmat.grad
    grads["means2d"] = out.means2d.grad
    return outputs, grads, out


def assert_backends_match(params, camera, rel_err, **kwargs):
    ref_out, ref_grads, ref = render_with_grads(params, camera, "reference", dtype=torch.float64, **kwargs)
    ker_out, ker_grads, ker = render_with_grads(params, camera, "kernel", **kwargs)
    assert torch.equal(ref.visible, ker.visible) and int((ref.radii - ker.radii).abs().max()) <= 1
    for name in ref_out:
        assert ref_out[name].abs().max() > 0, f"degenerate test: reference {name} is all zero"
        assert rel_err(ker_out[name], ref_out[name]) <= TOL, (name, rel_err(ker_out[name], ref_out[name]))
    for name in ref_grads:
        assert ref_grads[name] is not None and ker_grads[name] is not None, name
        assert ref_grads[name].abs().max() > 0, f"degenerate test: reference d/d{name} is all zero"
        assert rel_err(ker_grads[name], ref_grads[name]) <= TOL, (name, rel_err(ker_grads[name], ref_grads[name]))
    return ref


@pytest.mark.parametrize("channels", [1, 3, 4, 7])
def test_random_scene_all_outputs_and_gradients(channels, scene_factory, camera_factory, rel_err):
    params = scene_factory(250, seed=channels, channels=channels)
    background = torch.linspace(0.1, 0.9, channels)
    assert_backends_match(params, camera_factory(), rel_err, background=background, normals=channels == 4)


def test_edge_cases(edge_scene, rel_err):
    params, cam = edge_scene()
    ref = assert_backends_match(params, cam, rel_err, background=torch.tensor([0.2, 0.5, 0.7]), normals=True)
    n_main, n_behind, n_off, n_thin, n_pile = 120, 20, 20, 30, 300
    behind = slice(n_main, n_main + n_behind)
    off = slice(n_main + n_behind, n_main + n_behind + n_off)
    pile = slice(n_main + n_behind + n_off + n_thin, n_main + n_behind + n_off + n_thin + n_pile)
    far = slice(n_main + n_behind + n_off + n_thin + n_pile, None)
    assert not ref.visible[behind].any() and not ref.visible[far].any()
    m2 = ref.means2d.detach()
    straddling = ref.visible[off] & ((m2[off, 0] > cam.width) | (m2[off, 0] + ref.radii[off] > cam.width))
    assert straddling.any(), "no Gaussian straddles the border"
    assert ref.visible[pile].sum() > 250
    proj = project_gaussians(*params[:3], cam.viewmat, cam.K, cam.width, cam.height, cam.near, cam.far)
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, cam.width, cam.height)
    counts = bins.tile_offsets[1:] - bins.tile_offsets[:-1]
    assert (counts == 0).any(), "scene has no empty tile"
    assert counts.max() > 250, "no tile covered by hundreds"


def test_dense_scene_with_early_stop(dense_scene_factory, rel_err):
    params, cam = dense_scene_factory(1500, 48, 32)
    ref = assert_backends_match(params, cam, rel_err)
    saturated = (ref.alpha > 0.999).float().mean()
    assert saturated > 0.5, f"expected mostly saturated pixels (transmittance early stop), got {saturated:.2f}"


def test_outputs_identical_for_one_and_two_threads(scene_factory, camera_factory):
    params = [p.requires_grad_(True) for p in scene_factory(300, seed=3)]
    cam = camera_factory()
    results = []
    old = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for p in params:
                p.grad = None
            out = rasterize(*params, cam, backend="kernel")
            (out.color.sum() + out.depth.sum()).backward()
            results.append([out.color.detach(), out.depth.detach()] + [p.grad.clone() for p in params])
    finally:
        torch.set_num_threads(old)
    for a, b in zip(*results, strict=True):
        assert torch.equal(a, b)


def test_float64_inputs_are_rendered_in_float32(scene_factory, camera_factory, rel_err):
    params = scene_factory(150, seed=5, dtype=torch.float64)
    cam = camera_factory(dtype=torch.float64)
    ker = rasterize(*params, cam, backend="kernel")
    ref = rasterize(*params, cam, backend="reference")
    assert ker.color.dtype == torch.float64
    assert rel_err(ker.color, ref.color) <= 1e-5
