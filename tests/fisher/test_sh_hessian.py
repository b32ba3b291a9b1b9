"""SH coefficient Hessian (fisher.sh_hessian) against brute-force autograd through the full SH evaluation
and the rasterizer: H[sh_ikc] = Y_k(d_i)^2 [colour not clamped] H[c_ic] is exact, for both variants and
for the exact (torch) and gram (compiled kernel) methods."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from nbs_edge.fisher.hessian import compute_hessian, gram_available
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.fisher.sh_hessian import sh_color_jacobian
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.sh import eval_sh
from tests.fisher.conftest import camera_looking_at, make_params

BG = torch.tensor([0.2, 0.5, 0.1], dtype=torch.float64)
N = 24


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


def _campos(cam) -> torch.Tensor:
    R, t = cam.viewmat[:3, :3], cam.viewmat[:3, 3]
    return -(R.T @ t)


def _scene(degree: int):
    params = make_params(N, seed=5)
    cam = camera_looking_at((0.5, -0.4, 0.2))
    g = torch.Generator().manual_seed(degree)
    coeffs = 0.35 * torch.randn(N, (degree + 1) ** 2, 3, generator=g, dtype=torch.float64)
    coeffs[::4, 0, 0] = -2.5  # channel 0 of every 4th Gaussian is clamped at 0 (zero SH derivative)
    return params, cam, coeffs


def _colours(means, coeffs, campos, degree, detach_dirs=False):
    dirs = F.normalize((means.detach() if detach_dirs else means) - campos, dim=-1)
    return torch.clamp_min(eval_sh(degree, coeffs, dirs) + 0.5, 0.0)


def _brute(params, cam, coeffs, degree, detach_dirs):
    """Full Jacobian of the pixel colours w.r.t. (means, scales, quats, opacities, SH coefficients)."""
    campos = _campos(cam)

    def render(means, scales, quats, opac, sh):
        colors = _colours(means, sh, campos, degree, detach_dirs)
        return rasterize(means, quats, scales, opac, colors, cam, background=BG, backend="reference").color.reshape(-1)

    args = (params.means, params.scales, params.quats, params.opacities, coeffs)
    return torch.autograd.functional.jacobian(render, tuple(a.clone() for a in args))


def _diag(J: torch.Tensor, variant: str) -> torch.Tensor:
    """diag(J^T J) over the outputs (dim 0 = pixel * 3 + channel) per variant -> J's parameter shape."""
    if variant == "per_channel":
        return (J ** 2).sum(0)
    Jp = J.reshape(-1, 3, *J.shape[1:]).sum(1)
    return (Jp ** 2).sum(0)


@pytest.fixture(scope="module", params=[1, 3], ids=["degree1", "degree3"])
def sh_case(request):
    degree = request.param
    params, cam, coeffs = _scene(degree)
    return degree, params, cam, coeffs, _brute(params, cam, coeffs, degree, False), _brute(params, cam, coeffs,
                                                                                           degree, True)


METHODS = ["exact", pytest.param("gram", marks=pytest.mark.skipif(not gram_available(),
                                                                  reason="compiled kernel without Gram mode"))]


@pytest.mark.parametrize("variant", ["per_channel", "channel_sum"])
@pytest.mark.parametrize("method", METHODS)
def test_sh_columns_match_bruteforce_through_sh_evaluation(sh_case, variant, method):
    degree, params, cam, coeffs, jac, jac_detached = sh_case
    campos = _campos(cam)
    colors = _colours(params.means, coeffs, campos, degree)
    assert bool((colors == 0).any()) and bool((colors > 0).any())  # the clamp matters in this scene
    sp = GaussianParams(params.means, params.quats, params.scales, params.opacities, colors,
                        sh_color_jacobian(params.means, colors, campos, degree))
    h = compute_hessian(sp, cam, method, variant, BG)
    K = (degree + 1) ** 2
    assert h.rgb.shape == (N, 11 + 3 * K) and sp.num_params == 11 + 3 * K
    tol = 1e-6 if method == "exact" else 2e-4  # the kernel computes in float32
    brute_sh = _diag(jac[4], variant)  # [N, K, 3]
    assert float(brute_sh[:, 1:].abs().max()) > 0  # higher bands do carry information
    got_sh = h.group("rgb", "colors").reshape(N, K, 3)
    assert _rel(got_sh, brute_sh) < tol
    # the SH path does not reach scales, quats, opacities: those match the full brute force
    for i, g in ((1, "scales"), (2, "quats"), (3, "opacities")):
        assert _rel(h.group("rgb", g), _diag(jac[i], variant).reshape(N, -1)) < tol, g
    # means: exact without the mu -> viewing direction path (left out, as FisherRF does) ...
    assert _rel(h.group("rgb", "means"), _diag(jac_detached[0], variant)) < tol
    # ... which this scene's brute force with that path does show
    assert _rel(_diag(jac_detached[0], variant), _diag(jac[0], variant)) > 1e-6
    assert float(h.group("depth", "colors").abs().max()) == 0.0


def test_from_model_gives_the_sh_jacobian_of_the_active_bands():
    """Gaussians.colors_for + sh_color_jacobian at the active degree, float32, clamped colours -> 0 rows."""
    params, cam, coeffs = _scene(3)
    model = Gaussians.create(params.means.float(), params.scales.float(), params.quats.float(),
                             params.opacities.float(), sh_degree=3)
    with torch.no_grad():
        model.params["sh0"].copy_(coeffs[:, :1].float())
        model.params["shN"].copy_(coeffs[:, 1:].float())
    cam32 = type(cam)(viewmat=cam.viewmat.float(), K=cam.K.float(), width=cam.width, height=cam.height)
    for degree in (0, 1, 2):
        p = GaussianParams.from_model(model, cam32, degree)
        K = (degree + 1) ** 2
        colours = _colours(model.means.detach(), model.sh_coeffs.detach()[:, :K], _campos(cam32), degree)
        torch.testing.assert_close(p.colors, colours, rtol=1e-5, atol=1e-6)
        want = torch.autograd.functional.jacobian(
            lambda sh, d=degree: _colours(model.means.detach(), sh, _campos(cam32), d).sum(0),
            model.sh_coeffs.detach()[:, :K].clone())  # [3, N, K, 3]: colour c depends on sh[:, :, c] only
        diag = torch.stack([want[c, :, :, c] for c in range(3)], dim=-1)
        torch.testing.assert_close(p.sh_jac, diag, rtol=1e-5, atol=1e-6)
        assert p.num_params == 11 + 3 * K
    assert GaussianParams.from_model(model, cam32, 1, sh=False).sh_jac is None
    assert GaussianParams.from_model(model, cam32, 1, rgb_only=False).sh_jac is None


def test_a_new_viewing_direction_earns_information_in_the_higher_bands():
    """Seen from one side only, the degree-1 band of the opposite side's Y_k sign pattern is still learnt
    from a new direction: the per-parameter SH ratio of an opposite candidate exceeds that of a repeat."""
    from nbs_edge.fisher.scoring import HTrain, ScoreWeights, score

    params = make_params(20, seed=2, spread=0.3)
    coeffs = torch.zeros(20, 4, 3, dtype=torch.float64)
    coeffs[:, 0] = 1.0
    train = camera_looking_at((0.0, 0.0, 0.0))
    again = camera_looking_at((0.05, 0.0, 0.0))
    other = camera_looking_at((2.5, 0.0, 2.5))

    def hess(cam):
        cp = _campos(cam)
        colors = _colours(params.means, coeffs, cp, 1)
        p = GaussianParams(params.means, params.quats, params.scales, params.opacities, colors,
                           sh_color_jacobian(params.means, colors, cp, 1))
        return compute_hessian(p, cam, "exact")

    h_train = HTrain(20, 11 + 12)
    h_train.add(hess(train))
    rgb = ScoreWeights.preset("rgb")
    sh_cols = slice(11 + 3, 11 + 12)  # bands k = 1..3 of degree 1

    def sh_only(h):
        z = h.rgb.clone()
        z[:, :sh_cols.start] = 0
        return type(h)(z, torch.zeros_like(z), h.method)

    assert score(sh_only(hess(other)), h_train, rgb, 1e-6) > 5 * score(sh_only(hess(again)), h_train, rgb, 1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_depth_target_reaches_the_view_hessian_under_sh(method):
    """With SH columns the depth Hessian is still of the requested depth target (D / alpha or D): the SH
    expansion leaves the geometry columns of both outputs as the plain-colour call computes them."""
    degree = 2
    params, cam, coeffs = _scene(degree)
    campos = _campos(cam)
    colors = _colours(params.means, coeffs, campos, degree)
    sp = GaussianParams(params.means, params.quats, params.scales, params.opacities, colors,
                        sh_color_jacobian(params.means, colors, campos, degree))
    plain = GaussianParams(params.means, params.quats, params.scales, params.opacities, colors)
    by_target = {}
    for target in ("normalized", "expected"):
        h_sh = compute_hessian(sp, cam, method, background=BG, depth_target=target)
        h = compute_hessian(plain, cam, method, background=BG, depth_target=target)
        assert torch.equal(h_sh.depth[:, :11], h.depth[:, :11]), target
        assert torch.equal(h_sh.rgb[:, :11], h.rgb[:, :11]), target
        by_target[target] = h_sh.depth[:, :11]
    assert _rel(by_target["normalized"], by_target["expected"]) > 1e-3  # the two targets differ in this scene
