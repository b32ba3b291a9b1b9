"""C extensions built by the package build (the CPU splat kernel). Kept apart from setup.py so tests can read the flags.

The kernel is plain C loaded with ctypes (no Python.h, no libtorch). OpenMP is used when the compiler
accepts ``-fopenmp``; otherwise the kernel builds single-threaded.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from setuptools import Extension

KERNEL_NAME = "nbs_edge.splat._raster_kernel"
KERNEL_SOURCES = [f"nbs_edge/splat/csrc/{name}.c" for name in (
    "raster", "composite_blocks_base", "composite_blocks_avx2", "composite_blocks_v4", "gram", "project", "sh", "binning",
    "losses", "raster_v1", "validate")]
KERNEL_HEADERS = [f"nbs_edge/splat/csrc/{name}" for name in ("nbs_common.h", "tile.h", "composite_blocks.c")]
# -fno-wrapv undoes the -fwrapv of CPython's CFLAGS: with it GCC vectorises the pixel loops ~3.5x worse
BASE_FLAGS = ["-O3", "-std=c11", "-fno-wrapv", "-fopenmp-simd", "-fno-math-errno", "-fno-trapping-math",
              "-ffp-contract=off"]
OPENMP_FLAG = "-fopenmp"


def arch_flags() -> list[str]:
    """Portable SIMD baseline: x86-64-v2 (SSE4.2) on x86_64, nothing elsewhere."""
    return ["-march=x86-64-v2", "-mtune=generic"] if platform.machine().lower() in ("x86_64", "amd64") else []


def compiler_accepts(flags: list[str]) -> bool:
    """Compile and link a tiny OpenMP program with the C compiler Python was built with."""
    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        return False
    src = "#include <omp.h>\nint main(void){return omp_get_max_threads() > 0 ? 0 : 1;}\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "probe.c"
        path.write_text(src)
        try:
            proc = subprocess.run([cc, *flags, str(path), "-o", str(Path(tmp) / "probe")],
                                  capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            return False
    return proc.returncode == 0


def kernel_flags() -> tuple[list[str], list[str]]:
    """(compile flags, link flags) for the raster kernel."""
    compile_flags = BASE_FLAGS + arch_flags()
    if sys.platform != "win32" and compiler_accepts([OPENMP_FLAG]):
        return compile_flags + [OPENMP_FLAG], [OPENMP_FLAG]
    return compile_flags + ["-Wno-unknown-pragmas"], []


def extension_modules() -> list[Extension]:
    compile_flags, link_flags = kernel_flags()
    return [Extension(KERNEL_NAME, sources=KERNEL_SOURCES, depends=KERNEL_HEADERS, extra_compile_args=compile_flags,
                      extra_link_args=link_flags, py_limited_api=False)]
