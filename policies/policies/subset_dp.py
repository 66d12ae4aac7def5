"""Exact minimum-makespan routes by dynamic programming over task subsets, for the small
instances and sub-problems where that is cheaper than a MILP and, unlike a solver with a
time limit, always ends in the same answer for the same inputs (work, not wall time).

1. Held-Karp per robot: best[i, S] is the length of robot i's shortest open path from its
   start through exactly the tasks of S (inf where i cannot complete one of them),
   from dp[i, S, j], the shortest such path ending at j, computed a popcount layer at a
   time: n 2^m m^2 additions.
2. Partition over robots: F_k(S) = min over T subset of S of max(F_{k-1}(S \\ T), best[k, T]),
   the least makespan of robots 0..k covering S: n 3^m evaluations (every pair S, T
   subset of S, listed once per task count and kept).

The optimum is F_{n-1}(all tasks); the partition and each robot's order are read back from
the tables. Among partitions of equal makespan the one found first is kept (the local
search of lns.py then orders ties by arrival times).
"""

from __future__ import annotations

import functools

import numpy as np

MAX_TASKS = 12  # 3^12 = 531,441 pairs, 4 MB of indices


def work(n: int, m: int) -> int:
    """The table entries an exact solve of n robots and m tasks computes."""
    return n * (2**m * m * m + 3**m)


@functools.cache
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (S, T) with T a subset of S over m bits, sorted by S: (S, T, first pair of each S)."""
    full = np.arange(2**m, dtype=np.int64)
    s_list, t_list = [], []
    # T runs over the subsets of S: T = (T - 1) & S from S down to 0, vectorised over S.
    t = full.copy()
    alive = np.ones(len(full), dtype=bool)
    while alive.any():
        s_list.append(full[alive])
        t_list.append(t[alive])
        done = t == 0
        t = np.where(done, 0, (t - 1) & full)
        alive &= ~done
    s = np.concatenate(s_list)
    t = np.concatenate(t_list)
    order = np.argsort(s, kind="stable")
    s, t = s[order], t[order]
    starts = np.searchsorted(s, full)
    return s, t, starts


def path_tables(d_start: np.ndarray, d_tt: np.ndarray, eligible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(best [n, 2^m], dp [n, 2^m, m]): Held-Karp over subsets, paths open at the end."""
    n, m = d_start.shape
    size = 2**m
    inf = np.inf
    start = np.where(eligible, d_start, inf)  # [n, m]
    into = np.where(eligible[:, None, :], d_tt[None, :, :], inf)  # [n, k, j]: leg k -> j, j eligible
    dp = np.full((n, size, m), inf)
    bits = 1 << np.arange(m)
    dp[:, bits, np.arange(m)] = start
    popcount = np.array([bin(s).count("1") for s in range(size)])
    for layer in range(2, m + 1):
        masks = np.nonzero(popcount == layer)[0]  # [L]
        has = (masks[:, None] & bits[None, :]) != 0  # [L, j]
        prev = masks[:, None] ^ bits[None, :]  # [L, j] the set before j was added
        # cand[i, L, j, k] = dp[i, prev[L, j], k] + into[i, k, j]
        before = dp[:, prev, :]  # [n, L, j, k]
        cand = before + np.transpose(into, (0, 2, 1))[:, None, :, :]
        value = cand.min(axis=-1)
        dp[:, masks, :] = np.where(has[None], value, inf)
    best = dp.min(axis=-1)
    best[:, 0] = 0.0
    return best, dp


def _order(dp_i: np.ndarray, d_tt: np.ndarray, subset: int, m: int) -> list[int]:
    """The visit order of one robot's best path through `subset`, read back from dp."""
    order: list[int] = []
    s = subset
    j = int(np.argmin(dp_i[s]))
    while True:
        order.append(j)
        rest = s ^ (1 << j)
        if rest == 0:
            break
        want = dp_i[s, j]
        ks = [k for k in range(m) if rest >> k & 1]
        # the predecessor whose path plus the leg gives dp (the first one, on ties)
        j = next(k for k in ks if abs(dp_i[rest, k] + d_tt[k, j] - want) <= 1e-9 * max(1.0, want))
        s = rest
    return order[::-1]


def solve(d_start: np.ndarray, d_tt: np.ndarray, eligible: np.ndarray) -> tuple[float, list[list[int]]]:
    """(optimal makespan, each robot's task order) of n robots and m <= MAX_TASKS tasks
    (local indices); inf and empty routes when some task cannot be served."""
    n, m = d_start.shape
    if m == 0:
        return 0.0, [[] for _ in range(n)]
    if m > MAX_TASKS:
        raise ValueError(f"subset_dp.solve: {m} tasks, at most {MAX_TASKS}")
    best, dp = path_tables(d_start, d_tt, eligible)
    s_idx, t_idx, starts = _pairs(m)
    size = 2**m
    layers = [best[0]]  # robot 0 alone covers S with its best path
    for k in range(1, n):
        values = np.maximum(layers[-1][s_idx ^ t_idx], best[k][t_idx])
        layers.append(np.minimum.reduceat(values, starts))
    full = size - 1
    value = float(layers[-1][full])
    if not np.isfinite(value):
        return value, [[] for _ in range(n)]
    routes: list[list[int]] = [[] for _ in range(n)]
    s = full
    for k in range(n - 1, 0, -1):
        t = t_idx[starts[s] : (starts[s + 1] if s + 1 < size else len(t_idx))]
        vals = np.maximum(layers[k - 1][s ^ t], best[k][t])
        target = layers[k][s]
        pick = int(t[np.nonzero(vals <= target + 1e-9 * max(1.0, target))[0][0]])
        if pick:
            routes[k] = _order(dp[k], d_tt, pick, m)
        s ^= pick
    if s:
        routes[0] = _order(dp[0], d_tt, s, m)
    return value, routes
