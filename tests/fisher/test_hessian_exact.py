"""Exact Hessian diagonals (Gram + projection Jacobian) against brute-force diag(J^T J)."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.fisher.gram import gram_torch
from nbs_edge.fisher.hessian import (
    GramUnavailableError,
    bruteforce_hessian,
    compute_hessian,
    exact_hessian,
    gradient_squared_shortcut,
    gram_available,
    hessian_from_jacobians,
    jacobians,
)
from nbs_edge.fisher.params import GROUPS, GaussianParams
from nbs_edge.splat.types import RasterCamera
from tests.fisher.conftest import camera_looking_at, make_params

BG = torch.tensor([0.2, 0.5, 0.1], dtype=torch.float64)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def _assert_groups_match(exact, brute, tol=1e-5):
    for output in ("rgb", "depth"):
        for g in GROUPS:
            b = brute.group(output, g)
            e = exact.group(output, g)
            if output == "depth" and g == "colors":
                assert float(b.abs().max()) == 0.0 and float(e.abs().max()) == 0.0
                continue
            assert float(b.abs().max()) > 0, (output, g)
            assert _rel(e, b) < tol, (output, g, _rel(e, b))


@pytest.fixture(scope="module")
def tiny_jacobians():
    from tests.fisher.conftest import tiny_scene

    params, cam = tiny_scene()
    return params, cam, jacobians(params, cam, BG)


@pytest.mark.parametrize("variant", ["per_channel", "channel_sum"])
def test_exact_matches_bruteforce_every_group(tiny_jacobians, variant):
    params, cam, jac = tiny_jacobians
    brute = hessian_from_jacobians(*jac, variant)
    _assert_groups_match(compute_hessian(params, cam, "exact", variant, BG), brute)


def test_bruteforce_wrapper_equals_jacobian_route():
    params = make_params(4, seed=9)
    cam = camera_looking_at((0.0, 0.0, 0.0), size=4, focal=5.0)
    torch.testing.assert_close(bruteforce_hessian(params, cam, "channel_sum").rgb,
                               hessian_from_jacobians(*jacobians(params, cam), "channel_sum").rgb)


def test_exact_matches_on_dense_opaque_scene_with_partial_tiles():
    """Opacities at 1 hit the 0.99 clamp (3 pixels) and 31 of 153 pixels reach the transmittance
    stop; the 17x9 image leaves partial tiles in both directions."""
    params = make_params(12, seed=3, spread=0.2, size=0.3)
    opac = torch.where(torch.arange(12) % 2 == 0, 1.0, 0.9 + 0.1 * params.opacities).double()
    params = GaussianParams(params.means, params.quats, params.scales, opac, params.colors)
    K = torch.tensor([[22.0, 0, 8.5], [0, 22.0, 4.5], [0, 0, 1]], dtype=torch.float64)
    cam = RasterCamera(viewmat=torch.eye(4, dtype=torch.float64), K=K, width=17, height=9)
    jac = jacobians(params, cam, BG)
    for variant in ("per_channel", "channel_sum"):
        _assert_groups_match(exact_hessian(params, cam, variant, BG), hessian_from_jacobians(*jac, variant))


def test_variants_differ(tiny):
    params, cam = tiny
    a = exact_hessian(params, cam, "per_channel").group("rgb", "means")
    b = exact_hessian(params, cam, "channel_sum").group("rgb", "means")
    assert _rel(a, b) > 0.05
    # colour coefficients: both variants give sum_p w^2
    torch.testing.assert_close(exact_hessian(params, cam, "per_channel").group("rgb", "colors"),
                               exact_hessian(params, cam, "channel_sum").group("rgb", "colors"))


def test_oblique_camera_matches(tiny):
    params, _ = tiny
    cam = camera_looking_at((0.8, -0.3, 0.4))
    _assert_groups_match(exact_hessian(params, cam, "per_channel", BG), bruteforce_hessian(params, cam, "per_channel", BG))


def test_gradient_squared_shortcut_does_not_match(tiny):
    """(J^T 1)^2 is not diag(J^T J): on this scene it is 5-10x too large for most entries and off by
    orders of magnitude either way for means (measured: ratio 2e-4 .. 40)."""
    params, cam = tiny
    exact = exact_hessian(params, cam, "per_channel", BG)
    wrong = gradient_squared_shortcut(params, cam, BG)
    for output in ("rgb", "depth"):
        for g in ("scales", "opacities"):
            e, w = exact.group(output, g), wrong.group(output, g)
            keep = e > 1e-9 * e.max()
            assert float((w[keep] / e[keep]).median()) > 3.0, (output, g)
        e, w = exact.group(output, "means"), wrong.group(output, "means")
        keep = e > 1e-9 * e.max()
        log_ratio = torch.log10(w[keep] / e[keep])
        assert float(log_ratio.max()) > 0.5 and float(log_ratio.min()) < -2.0, output


def test_camera_that_sees_nothing_gives_zero(tiny):
    params, _ = tiny
    away = camera_looking_at((0.0, 0.0, 0.5), target=(0.0, 0.0, -5.0))  # every Gaussian is behind it
    for method in ("exact", "bruteforce", "hutchinson"):
        h = compute_hessian(params, away, method, backend="reference")
        assert float(h.rgb.abs().max()) == 0.0 and float(h.depth.abs().max()) == 0.0, method


def test_gram_function_plugs_in(tiny):
    params, cam = tiny
    calls = []

    def gram_fn(*args, **kwargs):
        calls.append(1)
        return gram_torch(*args, **kwargs)

    h = exact_hessian(params, cam, "per_channel", BG, gram_fn=gram_fn, name="gram")
    assert calls and h.method == "gram"
    torch.testing.assert_close(h.rgb, exact_hessian(params, cam, "per_channel", BG).rgb)


def test_gram_method_absent_is_typed_error_or_exact(tiny_jacobians):
    params, cam, jac = tiny_jacobians
    if gram_available():  # the kernel computes in float32
        _assert_groups_match(compute_hessian(params, cam, "gram", background=BG), hessian_from_jacobians(*jac),
                             tol=1e-4)
    else:
        with pytest.raises(GramUnavailableError):
            compute_hessian(params, cam, "gram")


def test_empty_model_gives_empty_hessian(tiny):
    _, cam = tiny
    z = torch.zeros(0, 3, dtype=torch.float64)
    params = GaussianParams(z, torch.zeros(0, 4, dtype=torch.float64), z, torch.zeros(0, dtype=torch.float64), z)
    assert exact_hessian(params, cam).rgb.shape == (0, 14)


def test_bad_method_and_variant(tiny):
    from nbs_edge.errors import DataError

    params, cam = tiny
    with pytest.raises(DataError, match="method"):
        compute_hessian(params, cam, "magic")
    with pytest.raises(DataError, match="variant"):
        compute_hessian(params, cam, "exact", variant="sum")


def test_float32_exact_agrees_with_float64_on_a_larger_scene():
    """Running sums over a whole chunk are differenced per pixel: they must not lose float32 precision."""
    p64 = make_params(600, seed=4, spread=0.8, size=0.03)
    cam64 = camera_looking_at((0.0, 0.0, 0.0), size=64, focal=60.0)
    cam32 = RasterCamera(viewmat=cam64.viewmat.float(), K=cam64.K.float(), width=64, height=64)
    h64 = exact_hessian(p64, cam64, "per_channel")
    h32 = exact_hessian(p64.to(torch.float32), cam32, "per_channel")
    for output in ("rgb", "depth"):
        a, b = getattr(h32, output).double(), getattr(h64, output)
        big = b > 1e-3 * b.max()
        assert float(((a - b).abs()[big] / b[big]).median()) < 1e-4
        assert _rel(a, b) < 1e-2


@pytest.mark.parametrize("method", ["exact", "gram"])
def test_depth_hessian_of_the_normalised_and_the_expected_depth(method):
    """depth_target: D / alpha (what the trainer supervises, the default) and the expected depth D, each against
    brute-force autograd through the reference rasterizer's depth_normalized / depth; the two differ."""
    if method == "gram" and not gram_available():
        pytest.skip("kernel not built")
    params, cam = make_params(40, seed=5, spread=0.25), camera_looking_at((0.6, -0.2, 0.3))
    tol = 1e-5
    depth = {}
    for target in ("normalized", "expected"):
        brute = bruteforce_hessian(params, cam, "per_channel", BG, depth_target=target)
        got = compute_hessian(params, cam, method, "per_channel", BG, depth_target=target)
        _assert_groups_match(got, brute, tol)
        depth[target] = brute.depth
    assert _rel(depth["normalized"], depth["expected"]) > 0.1
