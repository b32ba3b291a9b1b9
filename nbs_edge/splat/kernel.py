"""The compiled CPU compositing kernel (csrc/raster.c) behind a ``torch.autograd.Function``.

The shared library is a plain C extension built by the package build (build_ext_config.py); it is
loaded with ctypes and called on tensor ``data_ptr()``s, so it never links against libtorch. It exports
its ABI version and constants (``nbs_raster_*`` symbols); ``_load`` refuses a library whose values differ
from ``EXPECTED`` (the binning's tile size, the reference's cut-offs, the row layouts used here).
The backward writes one gradient row per (tile, Gaussian) intersection; rows are reduced here with
``index_add_`` (no races between tiles). ``gram_kernel`` is the FisherRF Gram mode (same contract as the
pure-torch oracle ``nbs_edge.fisher.gram.gram_torch``): one forward plus one back-to-front sweep writing per-intersection
rows of the per-Gaussian Gram matrices' upper triangles, reduced the same way.
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import logging
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, fields
from pathlib import Path

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.binning import TILE_SIZE, TileBins
from nbs_edge.splat.reference import ALPHA_MAX, ALPHA_MIN, T_STOP
from nbs_edge.splat.types import GramStats

_log = logging.getLogger(__name__)
ROW_FIXED = 6  # == KernelConstants.row_fixed (checked at load): mean2d (2), conic (3), opacity (1), features
GRAM_ROW = 21 + 28 + 1  # == KernelConstants.gram_row (checked at load): triangles of a 6x6 and a 7x7, sum w^2
BLOCKS_DMAX = 8  # features the block path (csrc/composite_blocks.c) takes; nbs_raster_blocks_dmax can lower it
PACKED_ROW = 20  # == KernelConstants.packed_row: floats per intersection of the forward's packed records

LIB_STEM = "_raster_kernel"
ABI_VERSION = 6  # nbs_raster_abi_version of the raster.c this module is written for
_lib: ctypes.CDLL | None = None
_error: str | None = None
_loaded = False

_i, _p, _f = ctypes.c_int, ctypes.c_void_p, ctypes.c_float
_COMMON = [_i, _i, _i, _i, _p, _p, _p, _p, _p, _p, _i]  # W, H, tiles x, y, bins (2), Gaussians (4), D
_FORWARD_ARGS = [_i] + _COMMON + [_p, _p, _p, _p, _i]  # N first; outputs, packed records
_BACKWARD_ARGS = [_i] + _COMMON + [_p, _p, _p, _p, _p, _p, _i]
_GRAM_ARGS = [_i] + _COMMON + [_p, _i, _i, _p, _i]
_VIEW = [_p, _p, _i, _i, _f, _f, _f]  # viewmat [16], intrinsics (fx, fy, cx, cy), W, H, near, far, eps2d
# name: (argument types, result type); csrc/*.c
SIGNATURES: dict[str, tuple[list, type | None]] = {
    "nbs_raster_forward": (_FORWARD_ARGS, _i),
    "nbs_raster_backward": (_BACKWARD_ARGS, _i),
    "nbs_raster_gram": (_GRAM_ARGS, _i),
    "nbs_raster_v1_forward": (_COMMON + [_p, _p, _p, _i], _i),  # round 1 (csrc/raster_v1.c): no N
    "nbs_raster_v1_backward": (_COMMON + [_p, _p, _p, _p, _p, _i], _i),
    "nbs_project_forward": ([_i, _p, _p, _p, _p, *_VIEW, _p, _p, _p, _p, _p, _p, _i], _i),
    "nbs_project_backward": ([_i, _p, _p, _p, _p, *_VIEW, _p, _p, _p, _p, _p, _p, _p, _p, _i], _i),
    "nbs_sh_forward": ([_i, _i, _i, _p, _p, _p, _p, _p, _i], None),
    "nbs_sh_backward": ([_i, _i, _i, _p, _p, _p, _p, _p, _p, _p, _p, _p, _i], _i),
    "nbs_sh_color_jacobian": ([_i, _i, _i, _p, _p, _p, _p, _i], None),
    "nbs_bin_count": ([_i, _p, _p, _p, _i, _i, _p, _p], ctypes.c_int64),
    "nbs_bin_fill": ([_i, _p, _p, _p, _p, _i, _i, _p, _p, _p, _p, _p, _p, _p], _i),
    "nbs_reduce_rows": ([_i, _i, _p, _p, _p, _p, _i], None),
    "nbs_image_losses": ([_i, _i, _i, _p, _p, _p, _p, _p, _i, _p, _p, _p, _p, _p, _p, _p, _p, _p, _p, _p, _p, _p,
                          _i], _i),
    "nbs_raster_block_pairs": ([_i, _i, _i, _i, _i, _p, _p, _p, _p, _p, _i], ctypes.c_int64),
    "nbs_raster_fma_ceiling": ([_i, _i], ctypes.c_int64),
    "nbs_hessian_diag": ([_i, _p, _p, _p, _p, *_VIEW, _p, _i, _p, _p, _i], None),
    "nbs_check_gaussians": ([_i, _p, _p, _p, _p, _p, _i, _p, _i], _i),
    "nbs_raster_openmp_threads": ([], _i),
    "nbs_raster_simd_level": ([], _i),
}
SIMD_LEVELS = ("portable", "AVX2", "AVX-512 (x86-64-v4)")
GRAM_VARIANTS = ("per_channel", "channel_sum")
DEPTH_TARGETS = ("normalized", "expected")  # the depth output of the Gram mode: D / alpha, or D


@dataclass(frozen=True)
class KernelConstants:
    """Constants exported by the library (``nbs_raster_*`` symbols), checked against this side's at load."""

    tile: int  # tile side in pixels (== binning.TILE_SIZE)
    row_fixed: int  # gradient row per intersection: mean2d (2), conic (3), opacity (1), then features (D)
    gram_row: int  # Gram row per intersection: upper triangles of the rgb 6x6 (21) and depth 7x7 (28) Grams
    packed_row: int  # floats per intersection record the forward packs for the backward (block path)
    alpha_max: float
    alpha_min: float
    t_stop: float


EXPECTED = KernelConstants(tile=TILE_SIZE, row_fixed=ROW_FIXED, gram_row=GRAM_ROW, packed_row=PACKED_ROW,
                           alpha_max=ALPHA_MAX, alpha_min=ALPHA_MIN, t_stop=T_STOP)
_INT_CONSTANTS = ("tile", "row_fixed", "gram_row", "packed_row")


def library_path() -> Path | None:
    """The built shared library next to this file (any ABI suffix), or None; NBS_RASTER_LIBRARY names another
    build of the same sources instead (``make asan``: the AddressSanitizer build)."""
    override = os.environ.get("NBS_RASTER_LIBRARY")
    if override:
        return Path(override) if Path(override).exists() else None
    here = Path(__file__).resolve().parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = here / f"{LIB_STEM}{suffix}"
        if candidate.exists():
            return candidate
    return None


def read_constants(lib: ctypes.CDLL) -> tuple[int, KernelConstants]:
    """(ABI version, constants) exported by a loaded library; AttributeError if a symbol is missing."""
    version = ctypes.c_int32.in_dll(lib, "nbs_raster_abi_version").value
    values = {f.name: (ctypes.c_int32 if f.name in _INT_CONSTANTS else ctypes.c_float).in_dll(
        lib, f"nbs_raster_{f.name}").value for f in fields(KernelConstants)}
    return version, KernelConstants(**values)


def check_constants(version: int, found: KernelConstants) -> str | None:
    """Why a library with this ABI version and these constants cannot be used here, or None."""
    if version != ABI_VERSION:
        return f"ABI version {version}, this nbs_edge needs {ABI_VERSION}"
    for f in fields(KernelConstants):
        a, b = getattr(found, f.name), getattr(EXPECTED, f.name)
        if (a != b) if f.name in _INT_CONSTANTS else not math.isclose(a, b, rel_tol=1e-6):
            return f"constant {f.name} is {a} in the library, {b} here"
    return None


def _load() -> ctypes.CDLL | None:
    global _lib, _error, _loaded
    if _loaded:
        return _lib
    _loaded = True
    path = library_path()
    if path is None:
        _error = f"no {LIB_STEM}*.so in {Path(__file__).resolve().parent}"
        return None
    try:
        lib = ctypes.CDLL(str(path))
        mismatch = check_constants(*read_constants(lib))
        if mismatch is not None:
            _error = f"{path}: {mismatch}; rebuild with `pip install -e .`"
            return None
        for name, (args, result) in SIGNATURES.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = args, result
    except (OSError, AttributeError, ValueError) as exc:
        _error = f"{path}: {exc}"
        return None
    _lib = lib
    level = simd_level()
    log = _log.info if level > 0 else _log.warning
    log("nbs_edge.splat kernel: %s inner loops%s", SIMD_LEVELS[level],
        "" if level > 0 else " (no AVX2 on this CPU, or a build without SIMD clones: slower, same results)")
    return lib


def library() -> ctypes.CDLL:
    """The loaded library, or RuntimeError saying why it is unavailable."""
    lib = _load()
    if lib is None:
        raise RuntimeError(f"compiled raster kernel unavailable: {_error}")
    return lib


def simd_level() -> int:
    """Which clone of the hot loops runs: 0 portable, 1 AVX2, 2 AVX-512 (index into SIMD_LEVELS)."""
    lib = _lib if _lib is not None else _load()
    return int(lib.nbs_raster_simd_level()) if lib is not None else 0


def available() -> bool:
    return _load() is not None


def load_error() -> str | None:
    _load()
    return _error


def openmp_max_threads() -> int:
    """Threads the kernel's OpenMP runtime offers (1 when built without OpenMP)."""
    lib = _load()
    return int(lib.nbs_raster_openmp_threads()) if lib is not None else 0


_configured_threads: int | None = None
_scoped_threads: ContextVar[int | None] = ContextVar("nbs_raster_threads", default=None)


def set_kernel_threads(n: int | None) -> None:
    """Process-wide thread count for kernel calls; entry points only (``splat.threads.apply_thread_config``).
    None = follow torch's thread count."""
    global _configured_threads
    _configured_threads = n if n is None else max(1, int(n))


@contextmanager
def scoped_threads(n: int | None) -> Iterator[None]:
    """Kernel calls made inside the block (this thread / task only) use ``n`` threads (None: no override)."""
    token = _scoped_threads.set(n if n is None else max(1, int(n)))
    try:
        yield
    finally:
        _scoped_threads.reset(token)


def kernel_threads() -> int:
    """OpenMP threads for one kernel call: NBS_RASTER_THREADS if set, else a ``scoped_threads`` block's count,
    else the process-wide count, else torch's."""
    env = os.environ.get("NBS_RASTER_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
    for n in (_scoped_threads.get(), _configured_threads):
        if n is not None:
            return n
    return torch.get_num_threads()


def _ptr(t: Tensor) -> int:
    return t.data_ptr()


def inputs_certainly_valid(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                           background: Tensor | None) -> bool:
    """One native pass (csrc/validate.c) over float32 CPU contiguous inputs: True when every value is finite,
    scales > 0, opacities in [0, 1] and no quaternion is (near) zero. False on any doubt, or when the kernel or
    the layout does not fit: the caller then runs the torch checks (``rasterize.validate_inputs``)."""
    tensors = [t.detach() for t in (means, quats, scales, opacities, colors)]
    if background is not None:
        tensors.append(background.detach())
    if any(t.dtype != torch.float32 or t.device.type != "cpu" or not t.is_contiguous() for t in tensors):
        return False
    lib = _lib if _lib is not None else _load()
    if lib is None:
        return False
    bg = tensors[5].data_ptr() if background is not None else None
    return lib.nbs_check_gaussians(means.shape[0], *(_ptr(t) for t in tensors[:5]), colors.shape[1], bg,
                                   kernel_threads()) == -1


def _common_args(bins: TileBins, tensors: tuple[Tensor, ...], D: int) -> list:
    return [bins.width, bins.height, bins.tiles_x, bins.tiles_y, *(_ptr(t) for t in tensors), D]


def reduce_rows(bins: TileBins, rows: Tensor, N: int) -> Tensor:
    """Per-Gaussian sums [N, L] of per-intersection rows [M, L] (float32): in C over the bins' per-Gaussian
    row lists when the native binning made them, else ``index_add_`` (torch binning, round 1's path)."""
    if bins.gauss_rows is None:
        return torch.zeros(N, rows.shape[1], dtype=torch.float32).index_add_(0, bins.isect_gauss.long(), rows)
    out = torch.empty(N, rows.shape[1], dtype=torch.float32)
    library().nbs_reduce_rows(N, rows.shape[1], _ptr(bins.gauss_offsets), _ptr(bins.gauss_rows), _ptr(rows),
                              _ptr(out), kernel_threads())
    return out


class _CompositeFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                bins: TileBins, v1: bool) -> tuple[Tensor, Tensor]:
        lib = library()
        dtype = features.dtype
        inputs = (bins.tile_offsets.contiguous(), bins.isect_gauss.contiguous(),
                  means2d.detach().float().contiguous(), conics.detach().float().contiguous(),
                  opacities.detach().float().contiguous(), features.detach().float().contiguous())
        H, W, D = bins.height, bins.width, features.shape[1]
        out = torch.empty(H, W, D, dtype=torch.float32)
        t_final = torch.empty(H, W, dtype=torch.float32)
        last = torch.empty(H, W, dtype=torch.int32)
        threads = kernel_threads()
        outputs = (_ptr(out), _ptr(t_final), _ptr(last))
        packed = None  # the block path's per-intersection records, packed once here and read again by the backward
        if v1:
            rc = lib.nbs_raster_v1_forward(*_common_args(bins, inputs, D), *outputs, threads)
        else:
            blocks_dmax = min(BLOCKS_DMAX, ctypes.c_int32.in_dll(lib, "nbs_raster_blocks_dmax").value)
            if blocks_dmax >= features.shape[1]:  # the block path runs
                packed = torch.empty(max(bins.num_intersections, 1) * PACKED_ROW, dtype=torch.float32)
            rc = lib.nbs_raster_forward(features.shape[0], *_common_args(bins, inputs, D), *outputs,
                                        None if packed is None else _ptr(packed), threads)
        if rc != 0:
            raise MemoryError(f"raster kernel forward failed (code {rc})")
        ctx.bins, ctx.v1, ctx.packed = bins, v1, packed
        ctx.dtypes = (means2d.dtype, conics.dtype, opacities.dtype, dtype)
        ctx.save_for_backward(*inputs, t_final, last)
        ctx.mark_non_differentiable(last)
        return out.to(dtype), (1.0 - t_final).to(dtype)

    @staticmethod
    def backward(ctx, grad_out: Tensor, grad_alpha: Tensor):
        lib = library()
        bins: TileBins = ctx.bins
        *inputs, t_final, last = ctx.saved_tensors
        N, D = inputs[5].shape
        M = bins.num_intersections
        g_out = (torch.zeros(bins.height, bins.width, D) if grad_out is None else grad_out).float().contiguous()
        g_alpha = (torch.zeros(bins.height, bins.width) if grad_alpha is None else grad_alpha).float().contiguous()
        rows = torch.empty(M, ROW_FIXED + D, dtype=torch.float32)
        args = (*_common_args(bins, tuple(inputs), D), _ptr(t_final), _ptr(last), _ptr(g_out), _ptr(g_alpha),
                _ptr(rows))
        if ctx.v1:
            rc = lib.nbs_raster_v1_backward(*args, kernel_threads())
        else:
            rc = lib.nbs_raster_backward(N, *args, None if ctx.packed is None else _ptr(ctx.packed), kernel_threads())
        if rc != 0:
            raise MemoryError(f"raster kernel backward failed (code {rc})")
        summed = reduce_rows(bins, rows, N)
        dt_m, dt_q, dt_o, dt_f = ctx.dtypes
        return (summed[:, 0:2].to(dt_m), summed[:, 2:5].to(dt_q), summed[:, 5].to(dt_o),  # see ROW_FIXED
                summed[:, ROW_FIXED:].to(dt_f), None, None)


def composite_kernel(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                     bins: TileBins, v1: bool = False) -> tuple[Tensor, Tensor]:
    """Same contract as reference.composite_reference: -> (out [H,W,D], alpha [H,W]) in float32 maths.
    ``v1``: round 1's compositing (csrc/raster_v1.c, backend ``kernel-v1``), same results to float tolerance."""
    return _CompositeFunction.apply(means2d, conics, opacities, features, bins, v1)


def _symmetric_index(n: int) -> Tensor:
    """[n * n] position in the row-major upper triangle of each (i, j) entry of a symmetric n x n matrix."""
    tri = torch.full((n, n), -1, dtype=torch.long)
    rows, cols = torch.triu_indices(n, n)
    tri[rows, cols] = torch.arange(rows.numel())
    return torch.maximum(tri, tri.T).reshape(-1)


_SYM6, _SYM7 = _symmetric_index(6), 21 + _symmetric_index(7)  # columns of a Gram row (row[49]: sum w^2)


def _check_gram_inputs(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, depths: Tensor,
                       background: Tensor | None, variant: str, depth_target: str) -> None:
    if variant not in GRAM_VARIANTS:
        raise DataError(f"gram: variant must be one of {GRAM_VARIANTS}, got {variant!r}")
    if depth_target not in DEPTH_TARGETS:
        raise DataError(f"gram: depth_target must be one of {DEPTH_TARGETS}, got {depth_target!r}")
    if colors.dim() != 2 or colors.shape[1] < 1:
        raise DataError(f"gram_kernel: colors must be [N, C>=1], got {tuple(colors.shape)}")
    N, C = colors.shape
    for name, t, shape in (("means2d", means2d, (N, 2)), ("conics", conics, (N, 3)),
                           ("opacities", opacities, (N,)), ("depths", depths, (N,))):
        if tuple(t.shape) != shape:
            raise DataError(f"gram_kernel: {name} must be {list(shape)} for N={N}, got {tuple(t.shape)}")
    for name, t in (("means2d", means2d), ("conics", conics), ("opacities", opacities), ("colors", colors),
                    ("depths", depths), ("background", background)):
        if t is not None and t.device.type != "cpu":
            raise DataError(f"gram_kernel: {name} is on {t.device}; the compiled kernel runs on the CPU")
    if background is not None and tuple(background.shape) != (C,):
        raise DataError(f"gram_kernel: background must be [{C}] (one value per colour channel), got "
                        f"{tuple(background.shape)}")


def gram_rows(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, depths: Tensor, bins: TileBins,
              background: Tensor | None = None, variant: str = "per_channel",
              depth_target: str = "normalized") -> Tensor:
    """The Gram mode's per-Gaussian rows [N, GRAM_ROW] float32 (csrc/gram.c's layout: upper triangles of the 6x6
    colour and 7x7 depth Grams, then sum w^2); arguments as ``gram_kernel``."""
    _check_gram_inputs(means2d, conics, opacities, colors, depths, background, variant, depth_target)
    lib = library()
    N, C = colors.shape
    with torch.no_grad():
        features = torch.cat([colors.detach().float(), depths.detach().float()[:, None]], dim=1).contiguous()
        bg = (torch.zeros(C) if background is None else background.detach().float()).contiguous()
        inputs = (bins.tile_offsets.contiguous(), bins.isect_gauss.contiguous(),
                  means2d.detach().float().contiguous(), conics.detach().float().contiguous(),
                  opacities.detach().float().contiguous(), features)
        rows = torch.empty(bins.num_intersections, GRAM_ROW, dtype=torch.float32)
        rc = lib.nbs_raster_gram(N, *_common_args(bins, inputs, C + 1), _ptr(bg), int(variant == "channel_sum"),
                                 int(depth_target == "normalized"), _ptr(rows), kernel_threads())
        if rc != 0:
            raise MemoryError(f"raster kernel Gram mode failed (code {rc})")
        # a Gaussian has rows in a few tiles only: float32 sums lose nothing measurable (tests: 1e-5)
        return reduce_rows(bins, rows, N)


def gram_kernel(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, depths: Tensor,
                bins: TileBins, background: Tensor | None = None, variant: str = "per_channel",
                depth_target: str = "normalized") -> GramStats:
    """Same contract as ``nbs_edge.fisher.gram.gram_torch`` (float32 maths, no autograd):
    means2d [N,2], conics [N,3], opacities [N], colors [N,C], depths [N] -> GramStats(rgb [N,6,6],
    depth [N,7,7], w2 [N]) in the dtype of ``colors``; the depth Gram is of D / alpha (``normalized``, what the
    trainer supervises) or of the expected depth D (``expected``)."""
    tri = gram_rows(means2d, conics, opacities, colors, depths, bins, background, variant, depth_target)
    tri = tri.to(colors.dtype)
    N = colors.shape[0]
    rgb = tri.index_select(1, _SYM6).reshape(N, 6, 6)
    depth = tri.index_select(1, _SYM7).reshape(N, 7, 7)
    return GramStats(rgb=rgb, depth=depth, w2=tri[:, GRAM_ROW - 1].clone())


def block_pairs(means2d: Tensor, conics: Tensor, opacities: Tensor, bins: TileBins) -> int:
    """Pixel-Gaussian pair evaluations the compositing is given for these bins (16 per 4x4 block and Gaussian whose
    alpha >= 1/255 box touches it; the forward stops saturated blocks early, so it evaluates at most this many)."""
    inputs = (bins.tile_offsets.contiguous(), bins.isect_gauss.contiguous(), means2d.detach().float().contiguous(),
              conics.detach().float().contiguous(), opacities.detach().float().contiguous())
    return int(library().nbs_raster_block_pairs(means2d.shape[0], bins.width, bins.height, bins.tiles_x, bins.tiles_y,
                                                *(_ptr(t) for t in inputs), kernel_threads()))


def fma_ceiling_pairs_per_s(seconds: float = 0.3, threads: int | None = None) -> float:
    """Pairs per second of the compositing's per-pair arithmetic (forward and backward) in a tight register loop
    on ``threads`` OpenMP threads (default: ``kernel_threads()``): this CPU's limit for the kernel's work."""
    import time

    lib, n = library(), threads or kernel_threads()
    iters = 1 << 14
    while True:
        t0 = time.perf_counter()
        pairs = int(lib.nbs_raster_fma_ceiling(iters, n))
        dt = time.perf_counter() - t0
        if dt >= seconds or iters >= 1 << 30:
            return pairs / dt
        iters *= 2
