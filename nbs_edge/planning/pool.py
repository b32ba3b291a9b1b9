"""Where candidate views come from: sampled on the sphere around the object, or drawn from a fixed
pool of camera poses (a replayed capture, where the arm can only go where the recording went)."""

from __future__ import annotations

import numpy as np

from nbs_edge.config import NbsConfig
from nbs_edge.planning.candidates import CandidateGenerator, CandidatePose


class CandidateSource:
    """``propose`` feasible candidates; ``mark_taken`` removes a pool pose once a view was taken there."""

    def __init__(self, cfg: NbsConfig, generator: CandidateGenerator, seed: int = 0,
                 pool: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.generator = generator
        self.rng = np.random.default_rng([seed, 0x5E1])
        self.pool = pool if pool is not None and len(pool) else None  # [M, 4, 4] camera poses, or None
        self._used: set[int] = set()

    def propose(self, q_current: np.ndarray | None, n: int | None = None) -> list[CandidatePose]:
        """Up to n feasible candidates: sampled on the sphere, or drawn from the unused pool poses."""
        n = self.cfg.planning.candidates if n is None else n
        if self.pool is None:
            center = np.asarray(self.cfg.scene.object_center, dtype=np.float64)
            return self.generator.generate(center, n, self.rng, q_current=q_current, max_rounds=20)
        free = [i for i in range(len(self.pool)) if i not in self._used]
        pick = self.rng.permutation(free)[: 2 * n].tolist() if free else []
        cands = self.generator.evaluate(self.pool[pick], q_current) if pick else []
        out = []
        for i, c in zip(pick, cands, strict=True):
            if c.feasible:
                c.pool_index = int(i)
                out.append(c)
        return out[:n]

    def mark_taken(self, cand: CandidatePose) -> None:
        if cand.pool_index is not None:
            self._used.add(cand.pool_index)
