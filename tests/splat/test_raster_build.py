"""The C kernel build: flags (OpenMP optional), no libtorch/libpython linkage, and a portable build without
OpenMP or SIMD clones gives the same results as the packaged one."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import torch

import build_ext_config
from nbs_edge.splat import kernel
from nbs_edge.splat.rasterize import rasterize
from tests.torch_threads import one_thread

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


def _swap_library(monkeypatch, path: Path) -> None:
    """Make kernel._load load ``path`` (restored by monkeypatch)."""
    for name, value in (("library_path", lambda: path), ("_loaded", False), ("_lib", None), ("_error", None)):
        monkeypatch.setattr(kernel, name, value)


def _render(params, cam):
    leaves = [p.detach().clone().requires_grad_(True) for p in params[:3]] + [params[3]]
    sh0, shN = params[4][:, None].clone().requires_grad_(True), (0.3 * params[4][:, None].repeat(1, 8, 1)).requires_grad_(True)
    from nbs_edge.splat.native import sh_colors_native

    campos = torch.tensor([0.3, -0.2, -2.8])
    colors = sh_colors_native(leaves[0], campos, sh0, shN, 2)
    out = rasterize(*leaves, colors, cam, render_normals=True, backend="kernel")
    (out.color.sum() + out.depth.sum() + 0.3 * out.normals.sum() + out.alpha.sum()).backward()
    return [out.color, out.depth, out.normals, out.alpha], [leaves[0].grad, leaves[1].grad, leaves[2].grad, sh0.grad,
                                                             shN.grad]


@pytest.mark.skipif(shutil.which("cc") is None or not kernel.available(), reason="needs a C compiler and the kernel")
def test_portable_serial_build_gives_the_same_results(tmp_path, monkeypatch, scene_factory, camera_factory, rel_err,
                                                     caplog):
    """Without OpenMP and without SIMD clones (-DNBS_PORTABLE: what a CPU without AVX2 runs): the same outputs and
    gradients to float tolerance (the AVX2 / AVX-512 builds use FMA, and vector reductions add in another order)."""
    compile_flags, _ = build_ext_config.kernel_flags()
    flags = [f for f in compile_flags if f != "-fopenmp"] + ["-DNBS_PORTABLE", "-Wno-unknown-pragmas"]
    lib_path = tmp_path / "serial.so"
    sources = [str(ROOT / src) for src in build_ext_config.KERNEL_SOURCES]
    subprocess.run(["cc", *flags, "-shared", "-fPIC", *sources, "-o", str(lib_path), "-lm"], check=True,
                   capture_output=True)
    params, cam = scene_factory(200, seed=4), camera_factory()
    with one_thread():
        ref_out, ref_grads = _render(params, cam)
        _swap_library(monkeypatch, lib_path)
        with caplog.at_level("INFO", logger="nbs_edge.splat.kernel"):
            assert kernel.simd_level() == 0 and kernel.openmp_max_threads() == 1
        lines = [r for r in caplog.records if r.name == "nbs_edge.splat.kernel"]
        assert len(lines) == 1 and lines[0].levelname == "WARNING" and "portable" in lines[0].getMessage()
        out, grads = _render(params, cam)
    for a, b in zip(out, ref_out, strict=True):
        assert rel_err(a, b) <= 1e-6
    for a, b in zip(grads, ref_grads, strict=True):
        assert float(b.abs().max()) > 0 and rel_err(a, b) <= 1e-5
