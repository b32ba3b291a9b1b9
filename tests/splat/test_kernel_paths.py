"""The compositing kernel's code paths give the same results: the 4x4 block-vector path (at most 8 features) built
for each instruction set (AVX-512, AVX2, portable), and the Gaussian-outer loops (more features, or forced).

Forward outputs of the portable block path equal the Gaussian-outer loops bit for bit (same operations, no FMA);
everything else agrees to float tolerance (<= 1e-6 relative, conftest.relative_error)."""

from __future__ import annotations

import ctypes
from contextlib import contextmanager

import pytest
import torch

from nbs_edge.splat import kernel
from nbs_edge.splat.prepare import prepare
from tests.torch_threads import one_thread

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")


@contextmanager
def kernel_setting(name: str, value: int):
    var = ctypes.c_int32.in_dll(kernel.library(), name)
    before = var.value
    var.value = value
    try:
        yield
    finally:
        var.value = before


def composite(scene, D: int, seed: int = 0):
    params, cam = scene
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        prep = prepare(*params[:4], cam, "kernel")
    feats = torch.cat([params[4], prep.proj.depths[:, None], torch.rand(len(params[0]), D - 4, generator=g)], 1)
    leaves = [prep.proj.means2d.clone().requires_grad_(True), prep.proj.conics.clone().requires_grad_(True),
              params[3].clone().requires_grad_(True), feats.requires_grad_(True)]
    out, alpha = kernel.composite_kernel(*leaves, prep.bins)
    torch.autograd.backward([out, alpha], [torch.randn(out.shape, generator=g), torch.randn(alpha.shape, generator=g)])
    return [out.detach(), alpha.detach()], [t.grad for t in leaves]


@pytest.fixture(scope="module")
def scenes():
    from tests.splat.conftest import dense_scene, edge_case_scene

    return {"dense": dense_scene(1500, 48, 32), "edge": edge_case_scene()}


@pytest.mark.parametrize("D", [4, 5, 8])
@pytest.mark.parametrize("name", ["dense", "edge"])
def test_block_path_equals_gaussian_outer_loops(scenes, name, D, rel_err):
    with one_thread():
        with kernel_setting("nbs_raster_isa_cap", 0):
            block_out, block_grads = composite(scenes[name], D)
            with kernel_setting("nbs_raster_blocks_dmax", 0):
                loop_out, loop_grads = composite(scenes[name], D)
        fast_out, fast_grads = composite(scenes[name], D)  # the best instruction set of this CPU
    for a, b, c in zip(block_out, loop_out, fast_out, strict=True):
        assert torch.equal(a, b)
        assert rel_err(c, b) <= 1e-6
    for a, b, c in zip(block_grads, loop_grads, fast_grads, strict=True):
        assert float(b.abs().max()) > 0
        assert rel_err(a, b) <= 1e-6 and rel_err(c, b) <= 1e-6


def test_more_features_than_the_block_path_takes(scenes, rel_err):
    """D = 11 runs the Gaussian-outer loops: against the pure-torch reference in float64."""
    from nbs_edge.splat.reference import composite_reference

    params, cam = scenes["dense"]
    with torch.no_grad():
        prep = prepare(*params[:4], cam, "kernel")
    feats = torch.cat([params[4], prep.proj.depths[:, None], torch.rand(len(params[0]), 7)], 1)
    results = []
    with one_thread():
        for fn, dt in ((kernel.composite_kernel, torch.float32), (composite_reference, torch.float64)):
            leaves = [t.detach().to(dt).requires_grad_(True) for t in (prep.proj.means2d, prep.proj.conics, params[3],
                                                                       feats)]
            out, alpha = fn(*leaves, prep.bins)
            g = torch.Generator().manual_seed(1)
            cot = (torch.randn(out.shape, generator=g).to(dt), torch.randn(alpha.shape, generator=g).to(dt))
            torch.autograd.backward([out, alpha], list(cot))
            results.append([out.detach(), alpha.detach()] + [t.grad for t in leaves])
    assert results[0][0].shape[-1] == 11
    for a, b in zip(*results, strict=True):
        assert float(b.abs().max()) > 0 and rel_err(a, b) <= 1e-5
