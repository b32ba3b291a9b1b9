"""splat.prepare (projection + binning) is the one setup both rasterize and the FisherRF Hessian use, and the
splat layer imports nothing from fisher."""

from __future__ import annotations

import ast
from pathlib import Path

import torch

import nbs_edge.splat
from nbs_edge.fisher import hessian
from nbs_edge.fisher.params import GaussianParams
from nbs_edge.splat import prepare as prepare_module
from nbs_edge.splat import rasterize as rasterize_module
from nbs_edge.splat.binning import bin_gaussians
from nbs_edge.splat.project import project_gaussians
from nbs_edge.splat.rasterize import rasterize
from tests.torch_threads import one_thread


def test_prepare_is_projection_then_binning(scene_factory, camera_factory):
    params, cam = scene_factory(200, seed=1), camera_factory()
    prep = prepare_module.prepare(*params[:4], cam)
    proj = project_gaussians(*params[:3], cam.viewmat, cam.K, cam.width, cam.height, cam.near, cam.far,
                             opacities=params[3])
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, cam.width, cam.height, extents=proj.extents)
    assert torch.equal(prep.proj.means2d, proj.means2d) and torch.equal(prep.proj.radii, proj.radii)
    assert torch.equal(prep.bins.isect_gauss, bins.isect_gauss) and torch.equal(prep.bins.tile_offsets,
                                                                                  bins.tile_offsets)


def test_rasterize_and_exact_hessian_each_prepare_once(monkeypatch, scene_factory, camera_factory):
    params, cam = scene_factory(120, seed=2), camera_factory()
    calls: list[str] = []
    real = prepare_module.prepare

    def spy(*args, **kw):
        calls.append("prepare")
        return real(*args, **kw)

    monkeypatch.setattr(rasterize_module, "prepare", spy)
    monkeypatch.setattr(hessian, "prepare", spy)
    with one_thread():
        out = rasterize(*params, cam, backend="reference")
        assert calls == ["prepare"] and out.radii.shape == (120,)
        calls.clear()
        gp = GaussianParams(params[0], params[1], params[2], params[3], params[4])
        h = hessian.compute_hessian(gp, cam, "exact")
    assert calls == ["prepare"] and float(h.rgb.abs().max()) > 0


def test_splat_imports_nothing_from_fisher():
    root = Path(nbs_edge.splat.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.name}: {n}" for n in names if n.startswith("nbs_edge.fisher")]
    assert offenders == []
