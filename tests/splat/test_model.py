"""Gaussians: activations, SH colours, rendering helper, parameter groups, state, row operations."""

from __future__ import annotations

import math

import pytest
import torch
from splat_train_utils import one_torch_thread, random_gaussians  # noqa: F401 (autouse fixture)

from nbs_edge.config import LearningRates
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.splat.model import PARAM_NAMES, Gaussians, rgb_to_sh, sh_to_rgb
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.sh import eval_sh
from nbs_edge.splat.views import TrainingView


def _camera(size=24):
    cam = PinholeCamera.from_fov(size, size, 60)
    return TrainingView(torch.zeros(size, size, 3), cam, look_at([1.2, 0.2, 0.5], [0, 0, 0])).raster_camera


def test_create_stores_raw_and_activates_back():
    g = torch.Generator().manual_seed(0)
    means = torch.randn(10, 3, generator=g)
    scales = 0.01 + torch.rand(10, 3, generator=g)
    quats = torch.randn(10, 4, generator=g)
    op = 0.05 + 0.9 * torch.rand(10, generator=g)
    colors = torch.rand(10, 3, generator=g)
    m = Gaussians.create(means, scales, quats, op, colors, sh_degree=2, extra_channels=2)
    assert torch.allclose(m.scales, scales, rtol=1e-6)
    assert torch.allclose(m.opacities, op, atol=1e-6)
    assert torch.allclose(m.quats, quats / quats.norm(dim=-1, keepdim=True), atol=1e-6)
    assert torch.allclose(sh_to_rgb(m.params["sh0"][:, 0]), colors, atol=1e-6)
    assert m.params["shN"].shape == (10, 8, 3) and m.extras.shape == (10, 2)
    assert torch.allclose(rgb_to_sh(sh_to_rgb(m.params["sh0"])), m.params["sh0"], atol=1e-6)


def test_bad_parameters_raise():
    with pytest.raises(DataError, match="means"):
        Gaussians.create(torch.tensor([[0.0, float("nan"), 0.0]]), torch.ones(1, 3))
    with pytest.raises(DataError, match="scales"):
        Gaussians.create(torch.zeros(1, 3), -torch.ones(1, 3))
    with pytest.raises(DataError, match="opacities"):
        Gaussians.create(torch.zeros(1, 3), torch.ones(1, 3), opacities=1.5)
    raw = Gaussians.raw_params(torch.zeros(2, 3), torch.ones(2, 3))
    raw["quats"][0, 0] = float("inf")
    with pytest.raises(DataError, match="quats"):
        Gaussians(raw)
    with pytest.raises(DataError, match="sh_degree"):
        Gaussians.empty(sh_degree=4)


def test_colors_for_matches_eval_sh_with_view_direction():
    m = random_gaussians(20, seed=1, sh_degree=3)
    with torch.no_grad():
        m.params["shN"].normal_(0, 0.3, generator=torch.Generator().manual_seed(2))
    campos = torch.tensor([1.0, -0.5, 0.7])
    weights = torch.randn(20, 3, generator=torch.Generator().manual_seed(4))
    for degree in (0, 1, 2, 3):
        dirs = m.means - campos
        dirs = dirs / dirs.norm(dim=-1, keepdim=True)
        ref = (eval_sh(degree, m.sh_coeffs, dirs) + 0.5).clamp_min(0)
        ours = m.colors_for(campos, degree)
        assert torch.allclose(ours, ref, atol=1e-6)
        names = ["means", "sh0", "shN"]
        g_ref = torch.autograd.grad((ref * weights).sum(), [m.params[k] for k in names], allow_unused=True)
        g_ours = torch.autograd.grad((ours * weights).sum(), [m.params[k] for k in names], allow_unused=True)
        for name, a, b in zip(names, g_ref, g_ours, strict=True):
            a = torch.zeros_like(m.params[name]) if a is None else a
            b = torch.zeros_like(m.params[name]) if b is None else b
            assert torch.allclose(a, b, atol=1e-5), (degree, name)


def test_render_is_rasterize_of_activated_params_with_extras():
    m = random_gaussians(60, seed=3, sh_degree=1)
    cam = _camera()
    out = m.render(cam, sh_degree=0, background=torch.tensor([0.2, 0.3, 0.4]), backend="reference")
    colors = torch.cat([sh_to_rgb(m.params["sh0"][:, 0]).clamp_min(0), m.extras], dim=-1)
    ref = rasterize(m.means, m.quats, m.scales, m.opacities, colors, cam,
                    background=torch.tensor([0.2, 0.3, 0.4, 0.0]), backend="reference")
    assert out.color.shape == (24, 24, 4)
    assert torch.allclose(out.color, ref.color, atol=1e-6)
    assert out.alpha.max() > 0.5
    rgb_only = m.render(cam, 0, extras=False, normals=True, backend="reference")
    assert rgb_only.color.shape == (24, 24, 3) and rgb_only.normals.shape == (24, 24, 3)
    # differentiable in every raw parameter
    (out.color.sum() + out.depth.sum()).backward()
    for name in ("means", "scales", "quats", "opacities", "sh0", "extras"):
        assert m.params[name].grad is not None and m.params[name].grad.abs().sum() > 0, name


def test_empty_model_renders_background():
    m = Gaussians.empty()
    out = m.render(_camera(), background=torch.tensor([0.1, 0.2, 0.3]), backend="reference")
    assert out.color.shape == (24, 24, 4)
    assert torch.allclose(out.color[..., :3], torch.tensor([0.1, 0.2, 0.3]).expand(24, 24, 3))
    assert float(out.alpha.abs().sum()) == 0.0


def test_param_groups_and_means_schedule():
    m = random_gaussians(5)
    lr = LearningRates()
    groups = {g["name"]: g for g in m.param_groups(lr, scene_extent=2.0)}
    assert set(groups) == set(PARAM_NAMES)
    assert groups["means"]["lr"] == pytest.approx(1.6e-4 * 2.0)
    assert groups["sh0"]["lr"] == 2.5e-3 and groups["shN"]["lr"] == 1.25e-4
    assert groups["opacities"]["lr"] == 0.05 and groups["scales"]["lr"] == 5e-3 and groups["quats"]["lr"] == 1e-3
    assert Gaussians.means_lr(lr, 2.0, 0, 100) == pytest.approx(3.2e-4)
    assert Gaussians.means_lr(lr, 2.0, 100, 100) == pytest.approx(3.2e-6)
    assert Gaussians.means_lr(lr, 2.0, 50, 100) == pytest.approx(2.0 * math.sqrt(1.6e-4 * 1.6e-6))
    assert Gaussians.means_lr(lr, 1.0, 500, 100) == pytest.approx(1.6e-6)


def test_state_dict_round_trip_and_version_check():
    m = random_gaussians(7, sh_degree=2)
    state = m.state_dict()
    back = Gaussians.from_state_dict(state)
    assert back.sh_degree == 2
    for k in PARAM_NAMES:
        assert torch.equal(back.params[k], m.params[k])
    other = Gaussians.empty()
    other.load_state_dict(state)
    assert other.num_gaussians == 7
    with pytest.raises(DataError, match="version"):
        Gaussians.from_state_dict({**state, "version": 99})


def _adam_with_state(m: Gaussians) -> torch.optim.Adam:
    opt = m.make_optimizer(LearningRates())
    loss = sum((p * torch.arange(1, p.numel() + 1).reshape(p.shape)).sin().sum() for p in m.params.values())
    loss.backward()
    opt.step()
    opt.zero_grad()
    return opt


def _state_of(m, opt, name):
    return opt.state[m.params[name]]["exp_avg"]


def test_select_and_append_keep_adam_rows_with_their_gaussians():
    m = random_gaussians(6)
    opt = _adam_with_state(m)
    before = {k: _state_of(m, opt, k).clone() for k in PARAM_NAMES}
    keep = torch.tensor([True, False, True, True, False, True])
    m.select(keep, opt)
    for k in PARAM_NAMES:
        assert torch.equal(_state_of(m, opt, k), before[k][keep])
        assert opt.param_groups[[g["name"] for g in opt.param_groups].index(k)]["params"][0] is m.params[k]
    n = m.append(torch.zeros(3, 3), torch.full((3, 3), 0.02), colors=torch.rand(3, 3), optimizer=opt)
    assert n == 3 and m.num_gaussians == 7
    for k in PARAM_NAMES:
        s = _state_of(m, opt, k)
        assert torch.equal(s[:4], before[k][keep]) and float(s[4:].abs().sum()) == 0
    # the optimizer still steps the new tensors
    m.params["means"].grad = torch.ones_like(m.params["means"])
    old = m.means.detach().clone()
    opt.step()
    assert not torch.equal(m.means.detach(), old)
    with pytest.raises(DataError):
        m.append(torch.zeros(1, 3), torch.ones(1, 3), colors=torch.full((1, 3), float("nan")), optimizer=opt)
    assert m.num_gaussians == 7
