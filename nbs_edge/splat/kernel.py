"""The compiled CPU compositing kernel (csrc/raster.c) behind a ``torch.autograd.Function``.

The shared library is a plain C extension built by the package build (build_ext_config.py); it is
loaded with ctypes and called on tensor ``data_ptr()``s, so it never links against libtorch.
The backward writes one gradient row per (tile, Gaussian) intersection; rows are reduced here with
``index_add_`` (no races between tiles).
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import os
from pathlib import Path

import torch
from torch import Tensor

from nbs_edge.splat.binning import TileBins

LIB_STEM = "_raster_kernel"
ROW_FIXED = 6  # gradient row per intersection: mean2d (2), conic (3), opacity (1), then features (D)
_lib: ctypes.CDLL | None = None
_error: str | None = None
_loaded = False

_i, _p = ctypes.c_int, ctypes.c_void_p
_COMMON = [_i, _i, _i, _i, _p, _p, _p, _p, _p, _p, _i]
_FORWARD_ARGS = _COMMON + [_p, _p, _p, _i]
_BACKWARD_ARGS = _COMMON + [_p, _p, _p, _p, _p, _i]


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


def kernel_threads() -> int:
    """OpenMP threads for one kernel call: NBS_RASTER_THREADS if set, else torch's intra-op thread count."""
    env = os.environ.get("NBS_RASTER_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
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
