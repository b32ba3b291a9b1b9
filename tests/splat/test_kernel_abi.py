"""The kernel library exports its ABI version and constants; kernel._load refuses one whose values differ."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess

import pytest

import build_ext_config
from nbs_edge.splat import kernel
from nbs_edge.splat.binning import TILE_SIZE

pytestmark = pytest.mark.skipif(not kernel.available(), reason=f"kernel not built: {kernel.load_error()}")


def test_built_library_exports_the_expected_constants():
    import ctypes

    version, found = kernel.read_constants(ctypes.CDLL(str(kernel.library_path())))
    assert version == kernel.ABI_VERSION and kernel.check_constants(version, found) is None
    assert found.tile == TILE_SIZE and found.row_fixed == kernel.ROW_FIXED and found.gram_row == kernel.GRAM_ROW


def test_check_names_the_mismatch():
    assert kernel.check_constants(kernel.ABI_VERSION, kernel.EXPECTED) is None
    assert "ABI version 1" in kernel.check_constants(1, kernel.EXPECTED)
    wrong_tile = dataclasses.replace(kernel.EXPECTED, tile=8)
    assert "tile is 8" in kernel.check_constants(kernel.ABI_VERSION, wrong_tile)
    wrong_cut = dataclasses.replace(kernel.EXPECTED, alpha_min=0.01)
    assert "alpha_min" in kernel.check_constants(kernel.ABI_VERSION, wrong_cut)


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_a_library_of_another_abi_is_refused(tmp_path, monkeypatch):
    root = build_ext_config.Path(build_ext_config.__file__).parent
    sources = [root / s for s in build_ext_config.KERNEL_SOURCES]
    src = sources[0].read_text()
    marker = f"#define NBS_RASTER_ABI {kernel.ABI_VERSION}\n"
    assert marker in src
    (tmp_path / "raster.c").write_text(src.replace(marker, f"#define NBS_RASTER_ABI {kernel.ABI_VERSION + 7}\n"))
    lib = tmp_path / "old.so"
    subprocess.run(["cc", "-O1", "-std=c11", "-fopenmp", "-DNBS_PORTABLE", "-shared", "-fPIC", f"-I{sources[0].parent}",
                    str(tmp_path / "raster.c"), *map(str, sources[1:]), "-o", str(lib), "-lm"], check=True,
                   capture_output=True)
    monkeypatch.setattr(kernel, "library_path", lambda: lib)
    monkeypatch.setattr(kernel, "_loaded", False)
    monkeypatch.setattr(kernel, "_lib", None)
    monkeypatch.setattr(kernel, "_error", None)
    assert kernel._load() is None
    assert f"ABI version {kernel.ABI_VERSION + 7}" in kernel.load_error() and "rebuild" in kernel.load_error()
