"""The C projection (native.project_native) against the torch reference project_gaussians in float64: every
output and every gradient (means, quats, scales, viewmat, through means2d, conics, depths and normals), the
opacity-aware footprint's guarantee, and bad input.

Metric: per-tensor relative error max|native - reference| / max|reference| <= 1e-5 (conftest.relative_error).
"""

from __future__ import annotations

import pytest
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat import kernel
from nbs_edge.splat.native import project_native
from nbs_edge.splat.project import camera_normals, project_gaussians
from nbs_edge.splat.types import RasterCamera
from tests.torch_threads import one_thread

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")
TOL = 1e-5


@pytest.fixture(autouse=True)
def _one_thread():
    with one_thread():
        yield


def _camera(cam: RasterCamera, dtype: torch.dtype, viewmat: torch.Tensor) -> RasterCamera:
    return RasterCamera(viewmat=viewmat, K=cam.K.to(dtype), width=cam.width, height=cam.height, near=cam.near,
                        far=cam.far)


def project_with_grads(params, cam, native: bool, seed: int = 0):
    """Project (native in float32, reference in float64), backprop random cotangents on the visible
    Gaussians' outputs; -> (outputs dict, grads dict)."""
    dtype = torch.float32 if native else torch.float64
    means, quats, scales, opac = (p.detach().to(dtype).clone().requires_grad_(i < 3) for i, p in enumerate(params[:4]))
    viewmat = cam.viewmat.detach().to(dtype).clone().requires_grad_(True)
    c = _camera(cam, dtype, viewmat)
    if native:
        proj = project_native(means, quats, scales, opac, c, normals=True)
        normals = proj.normals
    else:
        proj = project_gaussians(means, quats, scales, viewmat, c.K, c.width, c.height, c.near, c.far, opacities=opac)
        normals = camera_normals(proj.rot_cam, proj.means_cam, scales)
    vis = proj.visible.to(dtype)
    g = torch.Generator().manual_seed(seed)
    outs = {"means2d": proj.means2d, "conics": proj.conics, "depths": proj.depths, "normals": normals}
    loss = sum((t * torch.randn(t.shape, generator=g).to(dtype) * (vis[:, None] if t.dim() == 2 else vis)).sum()
               for t in outs.values())
    loss.backward()
    outs["extents"] = proj.extents
    return outs, {"means": means.grad, "quats": quats.grad, "scales": scales.grad, "viewmat": viewmat.grad}, proj


def assert_native_matches(params, cam, rel_err):
    ref_out, ref_grads, ref = project_with_grads(params, cam, native=False)
    nat_out, nat_grads, nat = project_with_grads(params, cam, native=True)
    assert torch.equal(ref.visible, nat.visible) and int((ref.radii - nat.radii).abs().max()) <= 1
    vis = ref.visible
    for name in ref_out:
        a, b = nat_out[name][vis].detach(), ref_out[name][vis].detach()
        assert float(b.abs().max()) > 0, name
        assert rel_err(a, b) <= TOL, (name, rel_err(a, b))
    for name in ref_grads:
        assert float(ref_grads[name].abs().max()) > 0, name
        assert rel_err(nat_grads[name], ref_grads[name]) <= TOL, (name, rel_err(nat_grads[name], ref_grads[name]))
    return ref


def test_random_scene_outputs_and_gradients(scene_factory, camera_factory, rel_err):
    assert_native_matches(scene_factory(300, seed=11), camera_factory(), rel_err)


def test_edge_scene_outputs_and_gradients(edge_scene, rel_err):
    """Behind the camera, beyond far, straddling the border, needle-thin, beyond the 1.3x FoV clamp."""
    params, cam = edge_scene()
    params[0][:5, 0] += 3.0  # far outside the field of view: x/z clamped in the perspective Jacobian
    ref = assert_native_matches(params, cam, rel_err)
    assert not ref.visible[120:140].any() and ref.visible.sum() > 300


def test_faint_gaussians_are_culled_and_footprints_shrink(scene_factory, camera_factory):
    params = scene_factory(200, seed=3)
    params[3][:50] = 0.003  # below 1/255: no pixel can reach alpha 1/255
    cam = camera_factory()
    proj = project_native(*params[:4], cam)
    assert not proj.visible[:50].any() and proj.visible[50:].any()
    legacy = project_gaussians(*params[:3], cam.viewmat, cam.K, cam.width, cam.height)  # 3-sigma squares
    vis = proj.visible
    area = (proj.extents[vis, 0] * proj.extents[vis, 1]).sum()
    assert float(area) < float((legacy.radii[vis].float() ** 2).sum())


def test_footprint_contains_every_pixel_the_compositing_uses(scene_factory, camera_factory):
    """Every pixel centre where alpha = o exp(-sigma) >= 1/255 lies inside the extents box (dense check)."""
    params = scene_factory(150, seed=5, opacity=(0.004, 1.0))
    cam = camera_factory(width=64, height=48)
    proj = project_native(*params[:4], cam)
    ys, xs = torch.meshgrid(torch.arange(48) + 0.5, torch.arange(64) + 0.5, indexing="ij")
    m, q, o = proj.means2d.double(), proj.conics.double(), params[3].double()
    dx, dy = m[:, 0, None, None] - xs, m[:, 1, None, None] - ys  # [N, H, W]
    sigma = 0.5 * (q[:, 0, None, None] * dx * dx + q[:, 2, None, None] * dy * dy) + q[:, 1, None, None] * dx * dy
    used = (o[:, None, None] * torch.exp(-sigma) >= 1.0 / 255.0) & (sigma >= 0)
    e = proj.extents.double()
    inside = (dx.abs() <= e[:, 0, None, None]) & (dy.abs() <= e[:, 1, None, None])
    assert used.any()
    assert not (used & ~inside).any()
    assert not (used & ~proj.visible[:, None, None]).any()


def test_non_finite_input_names_the_first_gaussian(scene_factory, camera_factory):
    params = scene_factory(40, seed=1)
    params[2][17, 1] = float("inf")
    params[0][23, 0] = float("nan")
    with pytest.raises(DataError, match="Gaussian 17"):
        project_native(*params[:4], camera_factory())


def test_rasterize_names_the_first_non_finite_gaussian(scene_factory, camera_factory):
    from nbs_edge.splat.rasterize import rasterize

    params = scene_factory(30, seed=2)
    params[1][11, 2] = float("nan")
    params[1][25, 0] = float("inf")
    with pytest.raises(DataError, match=r"quats contains NaN or inf \(first at Gaussian 11\)"):
        rasterize(*params, camera_factory(), backend="kernel")
