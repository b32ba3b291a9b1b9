"""Densification: Adam rows follow their Gaussians through clone/split/prune/append; refine decisions."""

from __future__ import annotations

import torch
from splat_train_utils import one_torch_thread, random_gaussians  # noqa: F401 (autouse fixture)

from nbs_edge.config import DensifyConfig, LearningRates
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.splat.densify import SPLIT_SAMPLES, DensifyStrategy
from nbs_edge.splat.model import PARAM_NAMES, Gaussians
from nbs_edge.splat.project import quat_to_rotmat
from nbs_edge.splat.views import TrainingView


def _trained(n=8, seed=0):
    """A model whose Adam has non-zero, row-distinct moments."""
    m = random_gaussians(n, seed)
    opt = m.make_optimizer(LearningRates())
    loss = sum((p * torch.arange(1, p.numel() + 1).reshape(p.shape)).sin().sum() for p in m.params.values())
    loss.backward()
    opt.step()
    opt.zero_grad()
    return m, opt


def _moments(m, opt):
    return {k: (opt.state[m.params[k]]["exp_avg"].clone(), opt.state[m.params[k]]["exp_avg_sq"].clone())
            for k in PARAM_NAMES}


def _strategy(n, **cfg):
    s = DensifyStrategy(DensifyConfig(**cfg), scene_extent=1.0)
    s.reset_stats(n)
    s.grad2d = torch.arange(n, dtype=torch.float32)
    s.count = torch.ones(n)
    return s


def test_duplicate_keeps_rows_and_zeroes_new_state():
    m, opt = _trained()
    before, params = _moments(m, opt), {k: v.detach().clone() for k, v in m.params.items()}
    s = _strategy(8)
    mask = torch.tensor([0, 1, 0, 0, 1, 1, 0, 0], dtype=torch.bool)
    s.duplicate(m, opt, mask)
    assert m.num_gaussians == 11 and s.grad2d.shape == (11,)
    for k in PARAM_NAMES:
        ea, eas = _moments(m, opt)[k]
        assert torch.equal(ea[:8], before[k][0]) and torch.equal(eas[:8], before[k][1])
        assert float(ea[8:].abs().sum()) == 0 and float(eas[8:].abs().sum()) == 0
        assert torch.equal(m.params[k].detach()[8:], params[k][mask])
    assert torch.equal(s.grad2d[:8], torch.arange(8.0))


def test_split_samples_children_and_moves_state():
    m, opt = _trained()
    before, params = _moments(m, opt), {k: v.detach().clone() for k, v in m.params.items()}
    s = _strategy(8)
    mask = torch.tensor([1, 0, 0, 1, 0, 0, 0, 0], dtype=torch.bool)
    s.split(m, opt, mask, torch.Generator().manual_seed(0))
    assert m.num_gaussians == 8 - 2 + 2 * SPLIT_SAMPLES
    for k in PARAM_NAMES:
        ea, _ = _moments(m, opt)[k]
        assert torch.equal(ea[:6], before[k][0][~mask]) and float(ea[6:].abs().sum()) == 0
        assert torch.equal(m.params[k].detach()[:6], params[k][~mask])
    assert torch.equal(s.grad2d[:6], torch.arange(8.0)[~mask])
    child_scales = m.scales.detach()[6:]
    parent = torch.exp(params["scales"][mask]).repeat(SPLIT_SAMPLES, 1)
    assert torch.allclose(child_scales, parent / 1.6, rtol=1e-5)
    # children are samples of the parent's Gaussian: offsets in the parent frame, whitened, are O(1)
    R = quat_to_rotmat(params["quats"][mask]).repeat(SPLIT_SAMPLES, 1, 1)
    off = m.means.detach()[6:] - params["means"][mask].repeat(SPLIT_SAMPLES, 1)
    local = torch.einsum("nji,nj->ni", R, off) / parent
    assert float(local.abs().max()) < 5 and float(local.abs().max()) > 1e-3


def test_remove_and_append_follow_rows():
    m, opt = _trained()
    before = _moments(m, opt)
    s = _strategy(8)
    mask = torch.tensor([0, 0, 1, 0, 0, 0, 1, 1], dtype=torch.bool)
    s.remove(m, opt, mask)
    for k in PARAM_NAMES:
        assert torch.equal(_moments(m, opt)[k][0], before[k][0][~mask])
    m.append(torch.zeros(2, 3), torch.full((2, 3), 0.01), optimizer=opt)
    s.on_extend(2)
    assert s.grad2d.shape == (7,) and torch.equal(s.grad2d[:5], torch.arange(8.0)[~mask])
    for k in PARAM_NAMES:
        ea = _moments(m, opt)[k][0]
        assert torch.equal(ea[:5], before[k][0][~mask]) and float(ea[5:].abs().sum()) == 0


def test_refine_clones_small_splits_large_prunes_transparent():
    scales = torch.tensor([[0.005] * 3, [0.05] * 3, [0.005] * 3, [0.05] * 3, [0.005] * 3])
    op = torch.tensor([0.5, 0.5, 0.5, 0.5, 0.05])
    m = Gaussians.create(torch.zeros(5, 3), scales, opacities=op)
    opt = m.make_optimizer(LearningRates())
    s = DensifyStrategy(DensifyConfig(grad_threshold=2e-4, size_threshold=0.01, cull_alpha=0.1), scene_extent=1.0)
    s.reset_stats(5)
    s.grad2d = torch.tensor([5e-4, 5e-4, 1e-4, 1e-4, 1e-4]) * 4
    s.count = torch.full((5,), 4.0)
    report = s.refine(m, opt, step=600, generator=torch.Generator().manual_seed(0))
    assert report["cloned"] == 1 and report["split"] == 1 and report["pruned"] == 1
    assert m.num_gaussians == 5 + 1 + 1 - 1  # +clone, split 1 -> 2, -1 pruned
    assert float(s.grad2d.abs().sum()) == 0 and s.grad2d.shape == (m.num_gaussians,)
    assert (m.opacities > 0.1).all()
    # after stop_split_step nothing grows
    s2 = DensifyStrategy(DensifyConfig(stop_split_step=100), scene_extent=1.0)
    s2.reset_stats(m.num_gaussians)
    s2.grad2d += 1.0
    s2.count += 1
    n = m.num_gaussians
    assert s2.refine(m, opt, step=200)["cloned"] == 0 and m.num_gaussians == n


def test_refine_respects_max_gaussians():
    m = Gaussians.create(torch.rand(10, 3), torch.full((10, 3), 0.001), opacities=0.5)
    opt = m.make_optimizer(LearningRates())
    s = DensifyStrategy(DensifyConfig(max_gaussians=13), scene_extent=1.0)
    s.reset_stats(10)
    s.grad2d = torch.linspace(1e-3, 2e-3, 10)
    s.count = torch.ones(10)
    report = s.refine(m, opt, step=600)
    assert report["cloned"] == 3 and m.num_gaussians == 13
    # the three highest-gradient Gaussians were the ones cloned
    assert torch.equal(m.means.detach()[10:], m.means.detach()[7:10])


def test_opacity_reset_every_n_refinements():
    m = Gaussians.create(torch.zeros(3, 3), torch.full((3, 3), 0.001), opacities=0.9)
    opt = m.make_optimizer(LearningRates())
    s = DensifyStrategy(DensifyConfig(reset_every=2, cull_alpha=0.1), scene_extent=1.0)
    s.reset_stats(3)
    assert not s.refine(m, opt, step=600)["reset"]
    assert s.refine(m, opt, step=700)["reset"]
    assert torch.allclose(m.opacities, torch.full((3,), 0.2), atol=1e-5)


def test_accumulates_ndc_gradient_of_a_real_render():
    m = random_gaussians(40, seed=5)
    cam = PinholeCamera.from_fov(32, 24, 60)
    view = TrainingView(torch.zeros(24, 32, 3), cam, look_at([1.2, 0, 0.4], [0, 0, 0]))
    s = DensifyStrategy(DensifyConfig(warmup_steps=0, every=1000), scene_extent=1.0)
    s.reset_stats(40)
    with torch.no_grad():
        m.params["means"][0] = torch.tensor([3.0, 0.0, 1.0])  # behind the camera
    out = m.render(view.raster_camera, backend="reference")
    s.step_pre_backward(out)
    out.color.sum().backward()
    g = out.means2d.grad.clone()
    s.step_post_backward(m, m.make_optimizer(LearningRates()), out, step=1)
    vis = out.radii > 0
    assert vis.sum() > 20 and not vis[0]
    expected = torch.stack([g[:, 0] * 16, g[:, 1] * 12], -1).norm(dim=-1)
    assert torch.allclose(s.grad2d[vis], expected[vis])
    assert torch.equal(s.count, vis.float())
