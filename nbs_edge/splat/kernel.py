"""The compiled CPU compositing kernel (csrc/raster.c) behind a ``torch.autograd.Function``.

The shared library is a plain C extension built by the package build (build_ext_config.py); it is
loaded with ctypes and called on tensor ``data_ptr()``s, so it never links against libtorch.
The backward writes one gradient row per (tile, Gaussian) intersection; rows are reduced here with
``index_add_`` (no races between tiles). ``gram_kernel`` is the FisherRF Gram mode (same contract as
``nbs_edge.fisher.gram.gram_torch``): one forward plus one back-to-front sweep writing per-intersection
rows of the per-Gaussian Gram matrices' upper triangles, reduced the same way.
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import os
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.binning import TileBins

if TYPE_CHECKING:
    from nbs_edge.fisher.gram import GramStats

LIB_STEM = "_raster_kernel"
ROW_FIXED = 6  # gradient row per intersection: mean2d (2), conic (3), opacity (1), then features (D)
_lib: ctypes.CDLL | None = None
_error: str | None = None
_loaded = False

_i, _p = ctypes.c_int, ctypes.c_void_p
_COMMON = [_i, _i, _i, _i, _p, _p, _p, _p, _p, _p, _i]
_FORWARD_ARGS = _COMMON + [_p, _p, _p, _i]
_BACKWARD_ARGS = _COMMON + [_p, _p, _p, _p, _p, _i]
_GRAM_ARGS = _COMMON + [_p, _i, _p, _i]
GRAM_ROW = 49  # Gram row per intersection: upper triangles of the rgb 6x6 (21) and depth 7x7 (28) Grams
GRAM_VARIANTS = ("per_channel", "channel_sum")


def library_path() -> Path | None:
    """The built shared library next to this file (any ABI suffix), or None."""
    here = Path(__file__).resolve().parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = here / f"{LIB_STEM}{suffix}"
        if candidate.exists():
            return candidate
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
        lib.nbs_raster_forward.argtypes = _FORWARD_ARGS
        lib.nbs_raster_backward.argtypes = _BACKWARD_ARGS
        lib.nbs_raster_forward.restype = ctypes.c_int
        lib.nbs_raster_backward.restype = ctypes.c_int
        if hasattr(lib, "nbs_raster_gram"):  # a library built before the Gram mode still renders
            lib.nbs_raster_gram.argtypes = _GRAM_ARGS
            lib.nbs_raster_gram.restype = ctypes.c_int
        lib.nbs_raster_openmp_threads.restype = ctypes.c_int
    except (OSError, AttributeError) as exc:
        _error = f"{path}: {exc}"
        return None
    _lib = lib
    return lib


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


def set_kernel_threads(n: int | None) -> None:
    """Threads for kernel calls (``SplatConfig.raster_threads``); None = follow torch's thread count."""
    global _configured_threads
    _configured_threads = n if n is None else max(1, int(n))


def kernel_threads() -> int:
    """OpenMP threads for one kernel call: NBS_RASTER_THREADS if set, else the configured count, else torch's."""
    env = os.environ.get("NBS_RASTER_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
    if _configured_threads is not None:
        return _configured_threads
    return torch.get_num_threads()


def _ptr(t: Tensor) -> int:
    return t.data_ptr()


def _common_args(bins: TileBins, tensors: tuple[Tensor, ...], D: int) -> list:
    return [bins.width, bins.height, bins.tiles_x, bins.tiles_y, *(_ptr(t) for t in tensors), D]


class _CompositeFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                bins: TileBins) -> tuple[Tensor, Tensor]:
        lib = _load()
        if lib is None:
            raise RuntimeError(f"compiled raster kernel unavailable: {_error}")
        dtype = features.dtype
        inputs = (bins.tile_offsets.contiguous(), bins.isect_gauss.contiguous(),
                  means2d.detach().float().contiguous(), conics.detach().float().contiguous(),
                  opacities.detach().float().contiguous(), features.detach().float().contiguous())
        H, W, D = bins.height, bins.width, features.shape[1]
        out = torch.empty(H, W, D, dtype=torch.float32)
        t_final = torch.empty(H, W, dtype=torch.float32)
        last = torch.empty(H, W, dtype=torch.int32)
        threads = kernel_threads()
        rc = lib.nbs_raster_forward(*_common_args(bins, inputs, D), _ptr(out), _ptr(t_final), _ptr(last), threads)
        if rc != 0:
            raise MemoryError(f"raster kernel forward failed (code {rc})")
        ctx.bins = bins
        ctx.dtypes = (means2d.dtype, conics.dtype, opacities.dtype, dtype)
        ctx.save_for_backward(*inputs, t_final, last)
        ctx.mark_non_differentiable(last)
        return out.to(dtype), (1.0 - t_final).to(dtype)

    @staticmethod
    def backward(ctx, grad_out: Tensor, grad_alpha: Tensor):
        lib = _load()
        bins: TileBins = ctx.bins
        *inputs, t_final, last = ctx.saved_tensors
        N, D = inputs[5].shape
        M = bins.num_intersections
        g_out = (torch.zeros(bins.height, bins.width, D) if grad_out is None else grad_out).float().contiguous()
        g_alpha = (torch.zeros(bins.height, bins.width) if grad_alpha is None else grad_alpha).float().contiguous()
        rows = torch.empty(M, ROW_FIXED + D, dtype=torch.float32)
        rc = lib.nbs_raster_backward(*_common_args(bins, tuple(inputs), D), _ptr(t_final), _ptr(last),
                                     _ptr(g_out), _ptr(g_alpha), _ptr(rows), kernel_threads())
        if rc != 0:
            raise MemoryError(f"raster kernel backward failed (code {rc})")
        idx = bins.isect_gauss.long()
        summed = torch.zeros(N, ROW_FIXED + D, dtype=torch.float32).index_add_(0, idx, rows)
        dt_m, dt_q, dt_o, dt_f = ctx.dtypes
        return (summed[:, 0:2].to(dt_m), summed[:, 2:5].to(dt_q), summed[:, 5].to(dt_o),  # see ROW_FIXED
                summed[:, ROW_FIXED:].to(dt_f), None)


def composite_kernel(means2d: Tensor, conics: Tensor, opacities: Tensor, features: Tensor,
                     bins: TileBins) -> tuple[Tensor, Tensor]:
    """Same contract as reference.composite_reference: -> (out [H,W,D], alpha [H,W]) in float32 maths."""
    return _CompositeFunction.apply(means2d, conics, opacities, features, bins)


def _symmetric_index(n: int) -> Tensor:
    """[n * n] position in the row-major upper triangle of each (i, j) entry of a symmetric n x n matrix."""
    tri = torch.full((n, n), -1, dtype=torch.long)
    rows, cols = torch.triu_indices(n, n)
    tri[rows, cols] = torch.arange(rows.numel())
    return torch.maximum(tri, tri.T).reshape(-1)


_SYM6, _SYM7 = _symmetric_index(6), 21 + _symmetric_index(7)  # columns of a Gram row


def _check_gram_inputs(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, depths: Tensor,
                       background: Tensor | None, variant: str) -> None:
    if variant not in GRAM_VARIANTS:
        raise DataError(f"gram: variant must be one of {GRAM_VARIANTS}, got {variant!r}")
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


def gram_kernel(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, depths: Tensor,
                bins: TileBins, background: Tensor | None = None, variant: str = "per_channel") -> GramStats:
    """Same contract as ``nbs_edge.fisher.gram.gram_torch`` (float32 maths, no autograd):
    means2d [N,2], conics [N,3], opacities [N], colors [N,C], depths [N] -> GramStats(rgb [N,6,6],
    depth [N,7,7], w2 [N]) in the dtype of ``colors``."""
    from nbs_edge.fisher.gram import GramStats

    _check_gram_inputs(means2d, conics, opacities, colors, depths, background, variant)
    lib = _load()
    if lib is None:
        raise RuntimeError(f"compiled raster kernel unavailable: {_error}")
    if not hasattr(lib, "nbs_raster_gram"):
        raise RuntimeError(f"{library_path()} has no Gram mode (built from an older raster.c); rebuild with "
                           "`pip install -e .`")
    N, C = colors.shape
    dtype = colors.dtype
    with torch.no_grad():
        features = torch.cat([colors.detach().float(), depths.detach().float()[:, None]], dim=1).contiguous()
        bg = (torch.zeros(C) if background is None else background.detach().float()).contiguous()
        inputs = (bins.tile_offsets.contiguous(), bins.isect_gauss.contiguous(),
                  means2d.detach().float().contiguous(), conics.detach().float().contiguous(),
                  opacities.detach().float().contiguous(), features)
        rows = torch.empty(bins.num_intersections, GRAM_ROW, dtype=torch.float32)
        rc = lib.nbs_raster_gram(*_common_args(bins, inputs, C + 1), _ptr(bg), int(variant == "channel_sum"),
                                 _ptr(rows), kernel_threads())
        if rc != 0:
            raise MemoryError(f"raster kernel Gram mode failed (code {rc})")
        # a Gaussian has rows in a few tiles only: float32 sums lose nothing measurable (tests: 1e-5)
        tri = torch.zeros(N, GRAM_ROW, dtype=torch.float32).index_add_(0, bins.isect_gauss.long(), rows).to(dtype)
        rgb = tri.index_select(1, _SYM6).reshape(N, 6, 6)
        depth = tri.index_select(1, _SYM7).reshape(N, 7, 7)
        return GramStats(rgb=rgb, depth=depth, w2=tri[:, GRAM_ROW - 1].clone())
