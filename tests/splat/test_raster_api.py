"""rasterize(): bad input gives typed errors naming the argument, empty/invisible models render the
background, outputs are consistent with each other, and the kernel-missing fallback warns once."""

from __future__ import annotations

import warnings

import pytest
import torch

from nbs_edge.errors import ConfigError, DataError
from nbs_edge.splat import kernel
from nbs_edge.splat import rasterize as rasterize_module
from nbs_edge.splat.rasterize import rasterize
from nbs_edge.splat.types import RasterCamera


@pytest.fixture
def scene(scene_factory, camera_factory):
    return scene_factory(80, seed=2), camera_factory(width=32, height=24)


@pytest.mark.parametrize("index,name", [(0, "means"), (1, "quats"), (2, "scales"), (3, "opacities"), (4, "colors")])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_parameters_name_the_argument(scene, index, name, bad):
    params, cam = scene
    params = [p.clone() for p in params]
    params[index].view(-1)[3] = bad
    with pytest.raises(DataError, match=rf"\b{name}\b"):
        rasterize(*params, cam, backend="reference")


def test_non_finite_pose_and_background(scene):
    params, cam = scene
    viewmat = cam.viewmat.clone()
    viewmat[0, 3] = float("nan")
    with pytest.raises(DataError, match="viewmat"):
        rasterize(*params, RasterCamera(viewmat, cam.K, 32, 24), backend="reference")
    with pytest.raises(DataError, match="background"):
        rasterize(*params, cam, background=torch.tensor([0.0, float("inf"), 0.0]))


@pytest.mark.parametrize("width,height", [(0, 24), (32, 0), (-1, 5)])
def test_zero_size_image(scene, width, height):
    params, cam = scene
    with pytest.raises(DataError, match="image size"):
        rasterize(*params, RasterCamera(cam.viewmat, cam.K, width, height))


@pytest.mark.parametrize("fx,fy", [(0.0, 30.0), (30.0, -1.0)])
def test_non_positive_focal_length(scene, fx, fy):
    params, cam = scene
    K = cam.K.clone()
    K[0, 0], K[1, 1] = fx, fy
    with pytest.raises(DataError, match="focal"):
        rasterize(*params, RasterCamera(cam.viewmat, K, 32, 24))


def test_mismatched_shapes_name_the_argument(scene):
    params, cam = scene
    means, quats, scales, opacities, colors = params
    cases = {
        "means": (means[:, :2], quats, scales, opacities, colors),
        "quats": (means, quats[:-1], scales, opacities, colors),
        "scales": (means, quats, scales[:, :1], opacities, colors),
        "opacities": (means, quats, scales, opacities[:, None], colors),
        "colors": (means, quats, scales, opacities, colors[:-2]),
    }
    for name, args in cases.items():
        with pytest.raises(DataError, match=name):
            rasterize(*args, cam)
    with pytest.raises(DataError, match="background"):
        rasterize(*params, cam, background=torch.zeros(4))
    with pytest.raises(DataError, match="viewmat"):
        rasterize(*params, RasterCamera(cam.viewmat[:3], cam.K, 32, 24))
    with pytest.raises(DataError, match="backend"):
        rasterize(*params, cam, backend="vulkan")


def test_inactive_parameters_are_rejected(scene):
    params, cam = scene
    means, quats, scales, opacities, colors = params
    with pytest.raises(DataError, match="scales"):
        rasterize(means, quats, -scales, opacities, colors, cam)
    with pytest.raises(DataError, match="opacities"):
        rasterize(means, quats, scales, opacities * 3, colors, cam)


@pytest.mark.parametrize("backend", ["reference", "auto"])
def test_empty_model_renders_background(camera_factory, backend):
    cam = camera_factory(width=20, height=10)
    empty = [torch.zeros(0, 3), torch.zeros(0, 4), torch.zeros(0, 3), torch.zeros(0), torch.zeros(0, 4)]
    bg = torch.tensor([0.1, 0.2, 0.3, 0.4])
    out = rasterize(*empty, cam, background=bg, render_normals=True, backend=backend)
    assert out.color.shape == (10, 20, 4) and torch.equal(out.color, bg.expand(10, 20, 4))
    assert torch.count_nonzero(out.alpha) == 0 and torch.count_nonzero(out.depth) == 0
    assert out.means2d.shape == (0, 2) and out.normals.shape == (10, 20, 3)


def test_nothing_visible_renders_background(scene_factory, camera_factory):
    cam = camera_factory(width=20, height=10, eye=(0.0, 0.0, -3.0))
    params = scene_factory(30)
    params[0] = params[0].clone()
    params[0][:, 2] = -10.0  # all behind the camera
    out = rasterize(*params, cam, background=torch.tensor([1.0, 0.0, 0.5]))
    assert torch.equal(out.color, torch.tensor([1.0, 0.0, 0.5]).expand(10, 20, 3))
    assert not out.visible.any() and out.radii.shape == (30,)


def test_outputs_are_consistent(scene):
    params, cam = scene
    leaves = [p.clone().requires_grad_(True) for p in params]
    bg = torch.tensor([0.3, 0.1, 0.9])
    out = rasterize(*leaves, cam, background=bg, render_normals=True)
    plain = rasterize(*params, cam)
    assert out.alpha.min() >= 0 and out.alpha.max() <= 1 and out.alpha.max() > 0.5
    torch.testing.assert_close(out.color, plain.color + (1 - plain.alpha)[..., None] * bg)
    covered = out.alpha > 1e-3
    torch.testing.assert_close(out.depth_normalized[covered], (out.depth / out.alpha)[covered])
    z = out.depths.detach()[out.visible]
    assert out.depth_normalized[covered].min() >= z.min() - 1e-4
    assert out.depth_normalized[covered].max() <= z.max() + 1e-4
    norms = out.normals.norm(dim=-1)
    torch.testing.assert_close(norms[covered], torch.ones_like(norms[covered]))
    out.color.sum().backward()
    assert out.means2d.grad is not None and out.means2d.grad.shape == (80, 2)
    assert out.means2d.grad[out.visible].abs().sum() > 0
    assert torch.count_nonzero(out.means2d.grad[~out.visible]) == 0


def test_missing_kernel_falls_back_with_one_warning(scene, monkeypatch):
    params, cam = scene
    monkeypatch.setattr(kernel, "_load", lambda: None)
    monkeypatch.setattr(kernel, "_error", "simulated: not built")
    monkeypatch.setattr(rasterize_module, "_warned_missing_kernel", False)
    with pytest.warns(RuntimeWarning, match="simulated: not built"):
        out = rasterize(*params, cam)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = rasterize(*params, cam)
    reference = rasterize(*params, cam, backend="reference")
    assert torch.equal(out.color, reference.color) and torch.equal(again.color, reference.color)
    with pytest.raises(ConfigError, match="kernel"):
        rasterize(*params, cam, backend="kernel")


def test_gsplat_backend_without_gsplat_names_the_extra():
    import importlib.util

    import pytest
    import torch

    from nbs_edge.errors import MissingExtraError
    from nbs_edge.splat.rasterize import rasterize
    from nbs_edge.splat.types import RasterCamera

    if importlib.util.find_spec("gsplat") is not None:
        pytest.skip("gsplat is installed here")
    cam = RasterCamera(torch.eye(4), torch.tensor([[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]]), 8, 8)
    n = 2
    with pytest.raises(MissingExtraError, match=r"nbs-edge\[gpu\]"):
        rasterize(torch.zeros(n, 3) + torch.tensor([0, 0, 2.0]), torch.tensor([[1.0, 0, 0, 0]] * n),
                  torch.full((n, 3), 0.1), torch.full((n,), 0.5), torch.ones(n, 3), cam, backend="gsplat")
