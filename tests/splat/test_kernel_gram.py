"""The compiled FisherRF Gram mode (kernel.gram_kernel) against the pure-torch oracle gram_torch, and the
whole ``compute_hessian(method="gram")`` against brute-force diag(J^T J).

Metric: per-tensor relative error max|kernel - oracle| / max|oracle| <= 1e-5 (conftest.relative_error).
"""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.fisher.gram import gram_torch
from nbs_edge.fisher.hessian import compute_hessian, hessian_from_jacobians, jacobians
from nbs_edge.fisher.params import GROUPS, GaussianParams
from nbs_edge.splat import kernel
from nbs_edge.splat.binning import bin_gaussians
from nbs_edge.splat.project import project_gaussians
from nbs_edge.splat.types import RasterCamera
from tests.fisher.conftest import camera_looking_at, make_params, tiny_scene
from tests.torch_threads import one_thread

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")

TOL = 1e-5
VARIANTS = ("per_channel", "channel_sum")


@pytest.fixture(autouse=True)
def _single_thread():
    with one_thread():
        yield


def gram_args(params, camera, dtype=torch.float64):
    """Screen-space inputs of gram_torch / gram_kernel for a scene [means, quats, scales, opacities, colors]."""
    means, quats, scales, opac, colors = (p.to(dtype) for p in params)
    proj = project_gaussians(means, quats, scales, camera.viewmat.to(dtype), camera.K.to(dtype), camera.width,
                             camera.height, camera.near, camera.far)
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, camera.width, camera.height)
    return (proj.means2d.detach(), proj.conics.detach(), opac, colors, proj.depths.detach(), bins), proj


def _double(args):
    return tuple(a.double() if torch.is_tensor(a) else a for a in args)


def assert_grams_match(args, background, rel_err, depth_targets=("normalized", "expected")):
    """The kernel (float32 maths) against gram_torch in float64 (the oracle, whatever the inputs' dtype)."""
    bg64 = None if background is None else background.double()
    for variant in VARIANTS:
        for depth_target in depth_targets:
            got = kernel.gram_kernel(*args, background=background, variant=variant, depth_target=depth_target)
            ref = gram_torch(*_double(args), background=bg64, variant=variant, depth_target=depth_target)
            _compare(got, ref, args[3].dtype, rel_err, (variant, depth_target))


def _compare(got, ref, dtype, rel_err, label):
    for name in ("rgb", "depth", "w2"):
        a, b = getattr(got, name), getattr(ref, name)
        assert a.shape == b.shape and a.dtype == dtype, name
        assert b.abs().max() > 0, f"degenerate test: oracle {name} is all zero"
        assert rel_err(a, b) <= TOL, (label, name, rel_err(a, b))
    torch.testing.assert_close(got.rgb, got.rgb.transpose(1, 2), rtol=0, atol=0)
    torch.testing.assert_close(got.depth, got.depth.transpose(1, 2), rtol=0, atol=0)


@pytest.mark.parametrize("channels", [3, 4])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_random_scene_matches_gram_torch(channels, dtype, scene_factory, camera_factory, rel_err):
    params = scene_factory(250, seed=channels, channels=channels)
    background = torch.linspace(0.2, 0.8, channels, dtype=dtype)
    args, _ = gram_args(params, camera_factory(), dtype)
    assert_grams_match(args, background, rel_err)


def test_edge_cases_match(edge_scene, rel_err):
    """Behind the camera, straddling the border, needle-thin, a tile under > 250 Gaussians, empty tiles."""
    params, cam = edge_scene()
    args, proj = gram_args(params, cam)
    bins = args[5]
    counts = bins.tile_offsets[1:] - bins.tile_offsets[:-1]
    assert (counts == 0).any() and counts.max() > 250
    assert not (proj.radii[120:140] > 0).any()  # the group behind the camera is culled
    assert_grams_match(args, torch.tensor([0.2, 0.5, 0.7], dtype=torch.float64), rel_err)
    got = kernel.gram_kernel(*args)
    culled = proj.radii == 0
    assert float(got.rgb[culled].abs().max()) == 0.0 and float(got.w2[culled].abs().max()) == 0.0


def test_dense_scene_with_alpha_cap_and_early_stop(dense_scene_factory, rel_err):
    params, cam = dense_scene_factory(1500, 48, 32)
    params[3] = torch.where(torch.arange(1500) % 3 == 0, torch.ones(1500), params[3])  # alpha clamped at 0.99
    args, _ = gram_args(params, cam, torch.float32)
    assert_grams_match(args, None, rel_err)
    assert_grams_match(args, torch.tensor([1.0, 0.0, 0.5]), rel_err)


def test_background_enters_the_colour_gram(scene_factory, camera_factory):
    args, _ = gram_args(scene_factory(150, seed=2), camera_factory())
    a = kernel.gram_kernel(*args).rgb
    b = kernel.gram_kernel(*args, background=torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)).rgb
    assert float((a - b).abs().max()) > 1e-3 * float(a.abs().max())


def test_nothing_visible_gives_zeros(camera_factory):
    params = make_params(5, seed=1, dtype=torch.float32)
    cam = camera_looking_at((0.0, 0.0, 0.5), target=(0.0, 0.0, -5.0), dtype=torch.float32)
    p = [params.means, params.quats, params.scales, params.opacities, params.colors]
    args, _ = gram_args(p, cam, torch.float32)
    assert args[5].num_intersections == 0
    got = kernel.gram_kernel(*args)
    assert got.rgb.shape == (5, 6, 6) and float(got.rgb.abs().max()) == 0.0 and float(got.depth.abs().max()) == 0.0


def test_bad_input_is_a_data_error(scene_factory, camera_factory):
    args, _ = gram_args(scene_factory(20, seed=1), camera_factory())
    with pytest.raises(DataError, match="variant"):
        kernel.gram_kernel(*args, variant="sum")
    with pytest.raises(DataError, match="background"):
        kernel.gram_kernel(*args, background=torch.zeros(4, dtype=torch.float64))
    with pytest.raises(DataError, match="opacities"):
        kernel.gram_kernel(args[0], args[1], args[2][:-1], *args[3:])


def test_threads_give_identical_grams(scene_factory, camera_factory):
    args, _ = gram_args(scene_factory(300, seed=3), camera_factory(), torch.float32)
    torch.set_num_threads(1)
    one = kernel.gram_kernel(*args)
    torch.set_num_threads(2)
    two = kernel.gram_kernel(*args)
    assert torch.equal(one.rgb, two.rgb) and torch.equal(one.depth, two.depth) and torch.equal(one.w2, two.w2)


def test_every_reduction_build_matches(dense_scene_factory, rel_err):
    """The AVX-512 reduction (gram_reduce_row_v4, used on CPUs that have it) and the portable one (what the
    ISA cap 0 selects) against the float64 oracle: the same Grams up to float rounding."""
    from tests.splat.test_kernel_paths import kernel_setting

    params, cam = dense_scene_factory(800, 48, 32)
    args, _ = gram_args(params, cam, torch.float32)
    best = kernel.gram_kernel(*args)
    with kernel_setting("nbs_raster_isa_cap", 0):
        portable = kernel.gram_kernel(*args)
        assert_grams_match(args, torch.tensor([0.3, 0.6, 0.1]), rel_err)
    assert_grams_match(args, torch.tensor([0.3, 0.6, 0.1]), rel_err)
    for name in ("rgb", "depth", "w2"):
        assert rel_err(getattr(best, name), getattr(portable, name)) <= 1e-6, name
    if kernel.simd_level() == 2:  # two builds ran: their sums are added in different orders
        assert not torch.equal(best.rgb, portable.rgb)


# ------------------------------------------------------------------ end to end: Hessian vs brute force

BG = torch.tensor([0.2, 0.5, 0.1], dtype=torch.float64)


def _dense_opaque_scene() -> tuple[GaussianParams, RasterCamera]:
    """Opacity 1 hits the 0.99 cap, many pixels reach the transmittance stop, 17x9 leaves partial tiles."""
    params = make_params(12, seed=3, spread=0.2, size=0.3)
    opac = torch.where(torch.arange(12) % 2 == 0, 1.0, 0.9 + 0.1 * params.opacities).double()
    K = torch.tensor([[22.0, 0, 8.5], [0, 22.0, 4.5], [0, 0, 1]], dtype=torch.float64)
    return (GaussianParams(params.means, params.quats, params.scales, opac, params.colors),
            RasterCamera(viewmat=torch.eye(4, dtype=torch.float64), K=K, width=17, height=9))


@pytest.mark.parametrize("scene", ["tiny", "oblique", "dense_opaque"])
def test_gram_hessian_matches_bruteforce_every_group(scene, rel_err):
    if scene == "tiny":
        params, cam = tiny_scene()
    elif scene == "oblique":
        params, cam = make_params(30), camera_looking_at((0.8, -0.3, 0.4))
    else:
        params, cam = _dense_opaque_scene()
    jac = jacobians(params, cam, BG)
    for variant in VARIANTS:
        brute = hessian_from_jacobians(*jac, variant)
        gram = compute_hessian(params, cam, "gram", variant, BG)
        assert gram.method == "gram" and gram.rgb.dtype == torch.float64
        for output in ("rgb", "depth"):
            for group in GROUPS:
                b, g = brute.group(output, group), gram.group(output, group)
                if output == "depth" and group == "colors":
                    assert float(b.abs().max()) == 0.0 and float(g.abs().max()) == 0.0
                    continue
                assert float(b.abs().max()) > 0, (output, group)
                assert rel_err(g, b) <= TOL, (scene, variant, output, group, rel_err(g, b))
