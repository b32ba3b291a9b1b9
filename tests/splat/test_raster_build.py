"""The C kernel build: flags (OpenMP optional), no libtorch/libpython linkage, and a build without
OpenMP gives the same results as the packaged one."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

import build_ext_config
from nbs_edge.splat import kernel
from nbs_edge.splat.binning import bin_gaussians
from nbs_edge.splat.project import project_gaussians

ROOT = Path(build_ext_config.__file__).resolve().parent


def test_flags_with_and_without_openmp(monkeypatch):
    monkeypatch.setattr(build_ext_config, "compiler_accepts", lambda flags: True)
    compile_flags, link_flags = build_ext_config.kernel_flags()
    assert "-fopenmp" in compile_flags and "-fopenmp" in link_flags and "-O3" in compile_flags
    monkeypatch.setattr(build_ext_config, "compiler_accepts", lambda flags: False)
    compile_flags, link_flags = build_ext_config.kernel_flags()
    assert "-fopenmp" not in compile_flags and link_flags == []
    (ext,) = build_ext_config.extension_modules()
    assert ext.name == "nbs_edge.splat._raster_kernel"
    assert all((ROOT / src).exists() for src in ext.sources)


@pytest.mark.skipif(not kernel.available(), reason="kernel not built")
def test_library_does_not_link_torch_or_python():
    data = kernel.library_path().read_bytes()
    for name in (b"libtorch", b"libc10", b"libpython"):
        assert name not in data
    if shutil.which("readelf"):
        needed = subprocess.run(["readelf", "-d", str(kernel.library_path())], capture_output=True, text=True).stdout
        assert "torch" not in needed and "python" not in needed


@pytest.mark.skipif(shutil.which("cc") is None or not kernel.available(), reason="needs a C compiler and the kernel")
def test_serial_build_without_openmp_gives_identical_forward(tmp_path, scene_factory, camera_factory):
    compile_flags, _ = build_ext_config.kernel_flags()
    flags = [f for f in compile_flags if f != "-fopenmp"]
    lib_path = tmp_path / "serial.so"
    src = ROOT / build_ext_config.KERNEL_SOURCES[0]
    subprocess.run(["cc", *flags, "-Wno-unknown-pragmas", "-shared", "-fPIC", str(src), "-o", str(lib_path), "-lm"],
                   check=True, capture_output=True)
    serial = ctypes.CDLL(str(lib_path))
    serial.nbs_raster_forward.argtypes = kernel._FORWARD_ARGS
    assert serial.nbs_raster_openmp_threads() == 1

    params = scene_factory(200, seed=4)
    cam = camera_factory()
    proj = project_gaussians(*params[:3], cam.viewmat, cam.K, cam.width, cam.height)
    bins = bin_gaussians(proj.means2d, proj.radii, proj.depths, cam.width, cam.height)
    feats = torch.cat([params[4], proj.depths[:, None]], 1).contiguous()
    ref_out, ref_alpha = kernel.composite_kernel(proj.means2d.detach(), proj.conics.detach(), params[3], feats, bins)
    H, W, D = cam.height, cam.width, feats.shape[1]
    out, t_final, last = torch.empty(H, W, D), torch.empty(H, W), torch.empty(H, W, dtype=torch.int32)
    inputs = (bins.tile_offsets, bins.isect_gauss, proj.means2d.detach().contiguous(),
              proj.conics.detach().contiguous(), params[3].contiguous(), feats)
    rc = serial.nbs_raster_forward(W, H, bins.tiles_x, bins.tiles_y, *(t.data_ptr() for t in inputs), D,
                                   out.data_ptr(), t_final.data_ptr(), last.data_ptr(), 1)
    assert rc == 0
    assert torch.equal(out, ref_out) and torch.equal(1 - t_final, ref_alpha)
