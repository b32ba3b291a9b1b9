"""The C binning (native.bin_native) against the torch reference bin_gaussians: the same intersection lists bit
for bit, the per-Gaussian row lists are their transpose, binning by the footprint renders exactly what binning
every Gaussian into every tile renders, and the per-tile cap refuses instead of truncating."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.splat import kernel
from nbs_edge.splat.binning import TileBins, bin_gaussians
from nbs_edge.splat.native import RasterCapacityError, bin_native, project_native
from tests.torch_threads import one_thread

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")


@pytest.fixture(autouse=True)
def _one_thread():
    with one_thread():
        yield


def _bins(params, cam):
    proj = project_native(*params[:4], cam)
    return proj, bin_native(proj.means2d, proj.radii, proj.depths, proj.extents, cam.width, cam.height)


@pytest.mark.parametrize("scene", ["random", "edge"])
def test_same_bins_as_torch(scene, scene_factory, camera_factory, edge_scene):
    params, cam = (scene_factory(400, seed=2), camera_factory()) if scene == "random" else edge_scene()
    params[0][:30, 2] = params[0][30:60, 2]  # equal depths: the sort must keep index order (stable)
    proj, native = _bins(params, cam)
    ref = bin_gaussians(proj.means2d, proj.radii, proj.depths, cam.width, cam.height, extents=proj.extents)
    assert native.num_intersections > 0
    for name in ("isect_gauss", "isect_tile", "tile_offsets"):
        assert torch.equal(getattr(native, name), getattr(ref, name)), name
    rows = native.gauss_rows.long()
    owner = torch.repeat_interleave(torch.arange(400 if scene == "random" else len(params[0])),
                                    (native.gauss_offsets[1:] - native.gauss_offsets[:-1]).long())
    assert torch.equal(native.isect_gauss.long()[rows], owner)
    assert torch.equal(torch.sort(rows).values, torch.arange(native.num_intersections))


def test_footprint_binning_renders_exactly_like_every_tile(scene_factory, camera_factory):
    params = scene_factory(300, seed=7, opacity=(0.01, 1.0))
    cam = camera_factory(width=80, height=56)
    proj, bins = _bins(params, cam)
    order = torch.nonzero(proj.visible).squeeze(1)
    order = order[torch.argsort(proj.depths[order], stable=True)].to(torch.int32)
    T = bins.tiles_x * bins.tiles_y
    every = TileBins(isect_gauss=order.repeat(T), isect_tile=torch.arange(T).repeat_interleave(len(order)).int(),
                     tile_offsets=(torch.arange(T + 1) * len(order)).int(), tiles_x=bins.tiles_x, tiles_y=bins.tiles_y,
                     width=cam.width, height=cam.height)
    assert every.num_intersections > 3 * bins.num_intersections
    feats = torch.cat([params[4], proj.depths[:, None]], 1)
    args = (proj.means2d, proj.conics, params[3], feats)
    out_a, alpha_a = kernel.composite_kernel(*args, bins)
    out_b, alpha_b = kernel.composite_kernel(*args, every)
    assert torch.equal(out_a, out_b) and torch.equal(alpha_a, alpha_b)


def test_per_tile_cap_is_a_clear_error(scene_factory, camera_factory):
    params = scene_factory(300, seed=1)
    cam = camera_factory()
    proj = project_native(*params[:4], cam)
    with pytest.raises(RasterCapacityError, match="per-tile cap 20"):
        bin_native(proj.means2d, proj.radii, proj.depths, proj.extents, cam.width, cam.height, max_per_tile=20)
