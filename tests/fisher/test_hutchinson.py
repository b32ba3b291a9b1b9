"""Hutchinson estimates converge to the exact diagonal (error ~ sqrt(2/S)) and are labelled estimates."""

from __future__ import annotations

import pytest
import torch

from nbs_edge.fisher.hessian import exact_hessian, hutchinson_hessian

BG = torch.tensor([0.2, 0.5, 0.1], dtype=torch.float64)


def _err(est, exact) -> float:
    num = (est.rgb - exact.rgb).norm() ** 2 + (est.depth - exact.depth).norm() ** 2
    return float(torch.sqrt(num / (exact.rgb.norm() ** 2 + exact.depth.norm() ** 2)))


@pytest.mark.parametrize("variant", ["per_channel", "channel_sum"])
def test_error_shrinks_with_probes(tiny, variant):
    params, cam = tiny
    exact = exact_hessian(params, cam, variant, BG)
    errs = {}
    for S in (8, 128):
        e = [_err(hutchinson_hessian(params, cam, S, variant, BG, backend="reference",
                                     generator=torch.Generator().manual_seed(seed)), exact) for seed in range(3)]
        errs[S] = sum(e) / len(e)
    assert errs[128] < 0.5 * errs[8], errs  # theory: 4x smaller
    assert errs[128] < 0.3


def test_estimate_is_labelled_and_nonnegative(tiny):
    params, cam = tiny
    h = hutchinson_hessian(params, cam, 4, backend="reference", generator=torch.Generator().manual_seed(0))
    assert h.estimate and h.probes == 4 and h.method == "hutchinson-4"
    assert float(h.rgb.min()) >= 0 and float(h.depth.min()) >= 0
    assert not exact_hessian(params, cam).estimate


def test_unbiased_on_average(tiny):
    params, cam = tiny
    exact = exact_hessian(params, cam, "per_channel", BG)
    mean = sum(hutchinson_hessian(params, cam, 16, "per_channel", BG, backend="reference",
                                  generator=torch.Generator().manual_seed(s)).rgb for s in range(8)) / 8
    total_rel = float((mean.sum() - exact.rgb.sum()).abs() / exact.rgb.sum())
    assert total_rel < 0.1


def test_probes_must_be_positive(tiny):
    from nbs_edge.errors import DataError

    params, cam = tiny
    with pytest.raises(DataError, match="probes"):
        hutchinson_hessian(params, cam, 0)
