"""Kernel thread count: NBS_RASTER_THREADS wins, then a scoped block, then the process-wide setting (entry points),
then torch's. The trainer runs its kernel calls with SplatConfig.raster_threads and sets no process-wide count."""

from __future__ import annotations

import threading

import torch
from splat_train_utils import perturbed_init, scene

from nbs_edge.config import SplatConfig
from nbs_edge.splat import kernel
from nbs_edge.splat.threads import apply_thread_config
from nbs_edge.splat.trainer import Trainer
from tests.torch_threads import one_thread


def test_precedence(monkeypatch):
    monkeypatch.delenv("NBS_RASTER_THREADS", raising=False)
    try:
        kernel.set_kernel_threads(None)
        assert kernel.kernel_threads() == torch.get_num_threads()
        kernel.set_kernel_threads(3)
        assert kernel.kernel_threads() == 3
        with kernel.scoped_threads(4):
            assert kernel.kernel_threads() == 4
            seen = []
            t = threading.Thread(target=lambda: seen.append(kernel.kernel_threads()))
            t.start()
            t.join()
            assert seen == [3]  # the scope is this thread's only
        assert kernel.kernel_threads() == 3
        monkeypatch.setenv("NBS_RASTER_THREADS", "5")
        assert kernel.kernel_threads() == 5
    finally:
        kernel.set_kernel_threads(None)


def test_entry_point_applies_config(monkeypatch):
    monkeypatch.delenv("NBS_RASTER_THREADS", raising=False)
    before = torch.get_num_threads()
    try:
        apply_thread_config(SplatConfig(torch_threads=1, raster_threads=2))
        assert torch.get_num_threads() == 1 and kernel.kernel_threads() == 2
    finally:
        kernel.set_kernel_threads(None)
        torch.set_num_threads(before)


def test_trainer_sets_no_thread_count_and_steps_with_raster_threads(monkeypatch):
    monkeypatch.delenv("NBS_RASTER_THREADS", raising=False)
    gt, views = scene(n=40, size=16, views=1, seed=2)
    seen: list[int] = []
    real = kernel.composite_kernel

    def spy(*args, **kw):
        seen.append(kernel.kernel_threads())
        return real(*args, **kw)

    monkeypatch.setattr(kernel, "composite_kernel", spy)
    with one_thread():
        trainer = Trainer(perturbed_init(gt), views[:1], splat=SplatConfig(torch_threads=2, raster_threads=3),
                          backend="kernel")
        assert torch.get_num_threads() == 1  # the constructor left the process-wide count alone
        trainer.step()
        assert torch.get_num_threads() == 1
    assert seen == [3] and kernel.kernel_threads() == torch.get_num_threads()
