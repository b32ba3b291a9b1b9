"""Kernel thread count: NBS_RASTER_THREADS wins, then SplatConfig.raster_threads (set by the Trainer), then torch's."""

from __future__ import annotations

import torch

from nbs_edge.config import SplatConfig
from nbs_edge.splat import kernel
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.trainer import Trainer


def test_precedence(monkeypatch):
    monkeypatch.delenv("NBS_RASTER_THREADS", raising=False)
    try:
        kernel.set_kernel_threads(None)
        assert kernel.kernel_threads() == torch.get_num_threads()
        kernel.set_kernel_threads(3)
        assert kernel.kernel_threads() == 3
        monkeypatch.setenv("NBS_RASTER_THREADS", "5")
        assert kernel.kernel_threads() == 5
    finally:
        kernel.set_kernel_threads(None)


def test_trainer_applies_config(monkeypatch):
    monkeypatch.delenv("NBS_RASTER_THREADS", raising=False)
    before = torch.get_num_threads()
    try:
        Trainer(Gaussians.empty(1, 1), [], splat=SplatConfig(torch_threads=1, raster_threads=2))
        assert torch.get_num_threads() == 1 and kernel.kernel_threads() == 2
    finally:
        kernel.set_kernel_threads(None)
        torch.set_num_threads(before)
