"""Thread counts of the process: set once by an entry point (CLI command, training thread, benchmark), never by
a constructor. torch's intra-op pool gets ``SplatConfig.torch_threads``, the C kernel's OpenMP team
``SplatConfig.raster_threads`` (measured on 2 cores: torch 1 + kernel 2 beats 2 + 2 for the training step)."""

from __future__ import annotations

import torch

from nbs_edge.config import SplatConfig
from nbs_edge.splat import kernel


def apply_thread_config(splat: SplatConfig) -> None:
    """Set torch's intra-op threads and the kernel's process-wide default from ``splat``."""
    torch.set_num_threads(splat.torch_threads)
    kernel.set_kernel_threads(splat.raster_threads)
