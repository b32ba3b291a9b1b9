"""H_train cache: row identity through Gaussians.select/extend and densification, carried rows equal a rebuild
where nothing they depend on changed, inherited rows equal their parent's, rebuilds when it must."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nbs_edge.config import DensifyConfig
from nbs_edge.errors import DataError
from nbs_edge.fisher.h_train_cache import HTrainCache
from nbs_edge.fisher.hessian import compute_hessian
from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.splat.densify import DensifyStrategy
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.views import TrainingView

N_A, N_B = 12, 10  # two clusters that never share a pixel in these views, plus one Gaussian off-screen


def _model() -> Gaussians:
    g = torch.Generator().manual_seed(0)
    a = torch.tensor([-0.5, 0.0, 2.5]) + 0.12 * (torch.rand(N_A, 3, generator=g) - 0.5)
    b = torch.tensor([0.5, 0.0, 2.5]) + 0.12 * (torch.rand(N_B, 3, generator=g) - 0.5)
    off = torch.tensor([[6.0, 0.0, 2.5]])
    means = torch.cat([a, b, off])
    n = means.shape[0]
    scales = 0.03 * torch.exp(0.2 * torch.randn(n, 3, generator=g))
    colors = torch.rand(n, 3, generator=g)
    return Gaussians.create(means, scales, torch.randn(n, 4, generator=g), 0.6, colors, sh_degree=1)


def _view(k: int) -> TrainingView:
    cam = PinholeCamera(48, 32, 32.0, 32.0, 24.0, 16.0)
    eye = (0.1 * np.cos(k), 0.1 * np.sin(k), 0.0)
    T = look_at(eye, (0.0, 0.0, 2.5), up=(0.0, -1.0, 0.0))
    return TrainingView(torch.zeros(32, 48, 3), cam, T, name=f"v{k}")


def _hessian(params, cam):
    return compute_hessian(params, cam, "exact")


def test_row_ids_follow_select_extend_and_snapshots():
    m = _model()
    n = m.num_gaussians
    ids0, v0 = m.row_ids.clone(), m.row_version
    m.select(torch.arange(n - 1, -1, -1))  # reverse
    assert m.row_version == v0 + 1
    torch.testing.assert_close(m.rows_from(ids0), torch.arange(n - 1, -1, -1))
    rows = {k: p.detach()[:2] for k, p in m.params.items()}
    m.extend(rows, parents=m.row_ids[:2])  # two clones of the current rows 0, 1 (= old rows n-1, n-2)
    m.extend({k: p.detach()[:1] for k, p in m.params.items()})  # one without a parent
    assert m.row_version == v0 + 3
    src = m.rows_from(ids0)
    assert src[-3:].tolist() == [n - 1, n - 2, -1]
    snap = Gaussians.from_state_dict(m.state_dict())
    assert (snap.lineage, snap.row_version) == (m.lineage, m.row_version)
    torch.testing.assert_close(snap.rows_from(ids0), src)
    old = m.state_dict()
    del old["rows"]  # a state dict from before row identities: fresh ones
    fresh = Gaussians.from_state_dict(old)
    assert fresh.lineage != m.lineage and fresh.row_ids.tolist() == list(range(m.num_gaussians))
    with pytest.raises(DataError, match="parents"):
        m.extend(rows, parents=torch.tensor([0]))


def test_densify_exposes_the_index_map_through_chains_of_clones_and_splits():
    m = _model()
    n = m.num_gaussians
    ds = DensifyStrategy(DensifyConfig(), 1.0)
    ds.reset_stats(n)
    ids0 = m.row_ids.clone()
    ds.duplicate(m, None, torch.arange(n) == 3)  # clone of 3 at n
    ds.split(m, None, torch.arange(n + 1) == n, torch.Generator().manual_seed(0))  # split the clone
    ds.remove(m, None, torch.arange(m.num_gaussians) == 0)  # prune 0
    src = m.rows_from(ids0)
    assert src.tolist() == list(range(1, n)) + [3, 3]  # the clone's split samples trace back to row 3
    # refine() records the same map itself: rows 2 and 5 split (every Gaussian counts as large here)
    ds = DensifyStrategy(DensifyConfig(grad_threshold=1e-3, size_threshold=1e-6, cull_alpha=0.0), 1.0)
    ds.reset_stats(m.num_gaussians)
    ds.grad2d[[2, 5]] = 1.0
    ds.count[[2, 5]] = 1.0
    before = m.num_gaussians
    report = ds.refine(m, None, step=1000)
    assert (report["cloned"], report["split"], report["pruned"]) == (0, 2, 0)
    kept = [i for i in range(before) if i not in (2, 5)]
    assert ds.last_index_map.tolist() == kept + [2, 5, 2, 5]


def test_carried_rows_equal_a_rebuild_where_their_pixels_did_not_change():
    """Densify cluster B (split one, clone one), prune the off-screen Gaussian, add a view: cluster A's rows
    equal a rebuild; B's new rows inherit their parents' rows; only the new view is computed."""
    model = _model()
    views = [_view(0), _view(1)]
    cache = HTrainCache(_hessian)
    first = cache.get(model, views, 1)
    assert cache.last.action == "rebuilt" and cache.last.views_computed == 2
    old_rgb, old_depth, old_ids = first.rgb.clone(), first.depth.clone(), model.row_ids.clone()
    assert float(old_rgb[N_A + N_B].abs().max()) == 0.0 and float(old_rgb[:N_A + N_B].sum(1).min()) > 0

    ds = DensifyStrategy(DensifyConfig(), 1.0)
    ds.reset_stats(model.num_gaussians)
    n = model.num_gaussians
    ds.split(model, None, torch.arange(n) == N_A, torch.Generator().manual_seed(1))
    ds.duplicate(model, None, torch.arange(model.num_gaussians) == N_A + 1)  # B's third Gaussian
    ds.remove(model, None, torch.arange(model.num_gaussians) == N_A + N_B - 1)  # the off-screen one
    snap = Gaussians.from_state_dict(model.state_dict())
    views.append(_view(2))
    carried = cache.get(snap, views, 1)
    st = cache.last
    assert st.action == "carried" and st.views_computed == 1 and st.rows_orphan == 0
    assert (st.rows_kept, st.rows_inherited) == (N_A + N_B - 1, 3)
    rebuilt = HTrainCache(_hessian).get(snap, views, 1)
    assert carried.rgb.shape == rebuilt.rgb.shape == (N_A + N_B + 2, 11 + 12)
    a = slice(0, N_A)  # kept rows of cluster A, same order
    for out in ("rgb", "depth"):
        torch.testing.assert_close(getattr(carried, out)[a], getattr(rebuilt, out)[a], rtol=1e-6, atol=0.0)
    # split samples and the clone: the parents' rows of the two first views plus the new view's own rows
    src = snap.rows_from(old_ids)
    new = torch.arange(snap.num_gaussians)[-3:]
    assert src[new].tolist() == [N_A, N_A, N_A + 2]
    only_new = HTrainCache(_hessian).get(snap, [views[2]], 1)
    torch.testing.assert_close(carried.rgb[new], old_rgb[src[new]] + only_new.rgb[new])
    torch.testing.assert_close(carried.depth[new], old_depth[src[new]] + only_new.depth[new])
    # there the rebuild differs: carried rows are the documented approximation, not a rebuild
    assert not torch.allclose(carried.rgb[new], rebuilt.rgb[new], rtol=1e-3)


def test_prune_plus_split_to_the_same_count_is_not_a_stale_reuse():
    model = _model()
    views = [_view(0)]
    cache = HTrainCache(_hessian)
    old = cache.get(model, views, 1).rgb.clone()
    ids = model.row_ids.clone()
    n = model.num_gaussians
    ds = DensifyStrategy(DensifyConfig(), 1.0)
    ds.reset_stats(n)
    ds.remove(model, None, torch.arange(n) == 0)
    ds.split(model, None, torch.arange(n - 1) == 3, torch.Generator().manual_seed(2))
    assert model.num_gaussians == n  # the old count-keyed cache would have reused every row as it was
    got = cache.get(model, views, 1).rgb
    src = model.rows_from(ids)
    torch.testing.assert_close(got, old[src])
    assert not torch.equal(got, old)


def test_rebuilds_on_sh_degree_another_model_orphans_and_removed_views():
    model = _model()
    views = [_view(0), _view(1)]
    cache = HTrainCache(_hessian)
    cache.get(model, views, 1)
    again = cache.get(model, views, 1)
    assert cache.last.action == "reused" and cache.last.views_computed == 0
    assert again.num_views == 2
    h0 = cache.get(model, views, 0)
    assert cache.last.action == "rebuilt" and "SH degree" in cache.last.reason and h0.rgb.shape[1] == 11 + 3
    cache.get(_model(), views, 0)
    assert cache.last.reason == "another model"
    cache.get(model, views, 0)
    cache.get(model, views[:1], 0)
    assert cache.last.reason == "views removed" and cache.last.views_computed == 1
    model.append(torch.tensor([[-0.5, 0.0, 2.5]]), torch.full((1, 3), 0.03))  # lifted: no ancestor
    cache.get(model, views[:1], 0)
    assert cache.last.action == "rebuilt" and "without an ancestor" in cache.last.reason
    zero = HTrainCache(_hessian, orphans="zero")
    zero.get(model, views[:1], 0)
    model.append(torch.tensor([[0.5, 0.0, 2.5]]), torch.full((1, 3), 0.03))
    h = zero.get(model, views[:1], 0)
    assert zero.last.action == "carried" and zero.last.rows_orphan == 1 and float(h.rgb[-1].abs().max()) == 0.0
    with pytest.raises(DataError, match="no training views"):
        HTrainCache(_hessian).get(model, [], 0)
    with pytest.raises(DataError, match="unique"):
        HTrainCache(_hessian).get(model, [views[0], views[0]], 0)
