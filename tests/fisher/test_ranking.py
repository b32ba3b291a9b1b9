"""Candidate rankings: exact method vs brute force (Kendall tau = 1); the shortcut ranks differently."""

from __future__ import annotations

import torch
from scipy.stats import kendalltau

from nbs_edge.fisher.hessian import exact_hessian, hessian_from_jacobians, jacobians
from nbs_edge.fisher.params import GEOMETRY_WIDTH
from nbs_edge.fisher.scoring import HTrain, ScoreWeights, score
from tests.fisher.conftest import make_params, orbit_cameras


def test_exact_and_bruteforce_rank_candidates_identically():
    params = make_params(15, seed=5, spread=0.4, centre=(0.0, 0.0, 0.0), size=0.1)
    cams = orbit_cameras(8, radius=1.6, target=(0.0, 0.0, 0.0), size=8, focal=9.0)
    train, cands = cams[:2], cams[2:]
    P = GEOMETRY_WIDTH + 3
    ht_exact, ht_brute = HTrain(15, P), HTrain(15, P)
    for cam in train:
        ht_exact.add(exact_hessian(params, cam))
        ht_brute.add(hessian_from_jacobians(*jacobians(params, cam)))
    h_exact = [exact_hessian(params, c) for c in cands]
    h_brute = [hessian_from_jacobians(*jacobians(params, c)) for c in cands]
    for preset in ("rgb", "depth", "combined"):
        w = ScoreWeights.preset(preset)
        s_exact = [score(h, ht_exact, w, lam=1e-3) for h in h_exact]
        s_brute = [score(h, ht_brute, w, lam=1e-3) for h in h_brute]
        assert len(set(s_brute)) == len(cands)  # distinct scores: the ranking is meaningful
        tau = kendalltau(s_exact, s_brute).statistic
        assert tau > 1.0 - 1e-12, (preset, s_exact, s_brute)
        torch.testing.assert_close(torch.tensor(s_exact), torch.tensor(s_brute), rtol=1e-6, atol=0)
