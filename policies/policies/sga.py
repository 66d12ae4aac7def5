"""Sequential greedy assignment (SGA), the centralized counterpart of CBBA.

Repeatedly, over every planning robot i and unassigned eligible task j, take the pair of
highest marginal score c_ij(p_i) (the best insertion of j into i's path, plans.PathScore),
assign j to i at that position, and continue until every task is assigned or no robot can
take one (ties: lowest robot, then lowest task). With a bundle limit L a robot stops
taking tasks once it holds L. When the scores have diminishing marginal gain, CBBA's
consensus reaches this same assignment (Choi, Brunet and How 2009, Section IV).
"""

from __future__ import annotations

import numpy as np

from .options import SGA_OPTIONS
from .plans import Instance, PathScore, PlanPolicy


def sga(inst: Instance, score: PathScore, bundle_limit: int | None = None, warp: bool = False) -> list[list[int]]:
    n, m = inst.n, inst.m
    limit = m if bundle_limit is None else bundle_limit
    paths: list[list[int]] = [[] for _ in range(n)]
    gain = np.full((n, m), -np.inf)
    where = np.zeros((n, m), dtype=np.int64)
    free = np.ones(m, dtype=bool)
    last = np.full(n, np.inf)  # each robot's last bid (bid warping caps new bids by it)

    def refresh(i: int) -> None:
        gain[i] = -np.inf
        if len(paths[i]) >= limit:
            return
        cand = np.nonzero(free & inst.eligible[i])[0]
        g, pos = score.insertions(inst, i, paths[i], cand)
        gain[i, cand], where[i, cand] = (np.minimum(g, last[i]) if warp else g), pos

    for i in range(n):
        refresh(i)
    while free.any():
        masked = np.where(free[None, :], gain, -np.inf)
        flat = int(masked.argmax())  # row-major: lowest robot, then lowest task on ties
        i, j = divmod(flat, m)
        if not np.isfinite(masked[i, j]) or masked[i, j] <= 0:
            break
        paths[i].insert(int(where[i, j]), j)
        last[i] = masked[i, j]
        free[j] = False
        refresh(i)
    return paths


class SGAPolicy(PlanPolicy):
    name = "sga"
    options = SGA_OPTIONS

    def __init__(self, score: str = "tdr", lam: float = 0.95, bundle_limit: int = 0, warp: bool = False):
        self.score = PathScore(score, lam)
        self.bundle_limit = bundle_limit or None
        self.warp = warp
        super().__init__()

    def plan(self, inst: Instance) -> list[list[int]]:
        return sga(inst, self.score, self.bundle_limit, self.warp)
