"""The exact minimum-makespan plan: which robot visits which targets, in which order.

A mixed-integer program solved by HiGHS (scipy.optimize.milp). Nodes are the robots'
start cells s_i and the tasks j; every task has one incoming arc (from a start or from
another task) and at most one outgoing arc, every start at most one outgoing arc (paths
are open: a robot stops at its last target). Variables:

  x[i, j]  start s_i -> task j (only where b_i >= a_j and j is reachable from s_i)
  w[j, k]  task j -> task k
  y[i, j]  robot i serves task j (only where eligible)
  t[j]     arrival time at task j;  T the makespan

  sum_i x[i, j] + sum_k w[k, j] = 1          one way into each task
  sum_k w[j, k] <= 1,  sum_j x[i, j] <= 1     at most one way out
  sum_i y[i, j] = 1;  x[i, j] <= y[i, j]      a start's arc gives its robot the task
  y[i, k] >= y[i, j] + w[j, k] - 1            an arc j -> k keeps the robot (and back)
  w[j, k] = 0 unless some robot may serve both
  t[j] >= d(s_i, j) x[i, j]
  t[k] >= t[j] + d(j, k) - M (1 - w[j, k])    times rise along arcs (no subtours: d >= 1)
  T >= t[j]
  Lower-bound cuts (valid for every plan): T >= max_j min_i d(s_i, j) over eligible i,
  and N T >= sum of all arc lengths (the N paths' total length is at most N times the
  longest). An incumbent from SGA bounds T <= UB and gives M = UB + max d.

It returns the optimum when HiGHS proves it within the time limit, else the incumbent
with HiGHS's dual bound and the gap (or SGA's plan and the cut bound if HiGHS has no
incumbent yet). Executed in the grid world the plan takes exactly its makespan: a robot
follows shortest paths leg by leg, and a target that another robot passes over first
only shortens someone's path, which an optimal plan cannot allow.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix

from .plans import Instance, PathScore, PlanPolicy, path_duration
from .sga import sga


@dataclass
class ExactResult:
    paths: list[list[int]]
    makespan: float  # of the returned plan
    bound: float  # proven lower bound on the optimum
    optimal: bool
    gap: float  # (makespan - bound) / makespan, 0 when optimal
    status: str
    solve_time_s: float


def makespan_of(inst: Instance, paths: list[list[int]]) -> float:
    return max((path_duration(inst, i, p) for i, p in enumerate(paths)), default=0.0)


def lower_bound(inst: Instance) -> float:
    d = np.where(inst.eligible, inst.d_rt, np.inf)
    return float(d.min(axis=0).max()) if inst.m else 0.0


class _Builder:
    """Rows of a sparse constraint matrix, added block by block."""

    def __init__(self, n_vars: int):
        self.n = n_vars
        self.rows, self.cols, self.vals, self.lo, self.hi = [], [], [], [], []
        self.count = 0

    def add(self, cols_per_row: list[np.ndarray], vals_per_row: list[np.ndarray], lo, hi) -> None:
        for c, v in zip(cols_per_row, vals_per_row):
            self.rows.append(np.full(len(c), self.count))
            self.cols.append(np.asarray(c))
            self.vals.append(np.asarray(v, dtype=float))
            self.count += 1
        k = len(cols_per_row)
        self.lo.append(np.broadcast_to(np.asarray(lo, dtype=float), (k,)))
        self.hi.append(np.broadcast_to(np.asarray(hi, dtype=float), (k,)))

    def constraint(self, lower: np.ndarray, upper: np.ndarray) -> LinearConstraint:
        """The rows; a one-sided row's open side becomes the row's largest (smallest)
        activity under the variable bounds: with infinite row bounds HiGHS (scipy 1.17.1)
        stops with "Solve error" or a wrong optimum on some of these models."""
        a = coo_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.count, self.n),
        ).tocsr()
        pos, neg = a.maximum(0), a.minimum(0)
        most = pos @ upper + neg @ lower + 1.0
        least = pos @ lower + neg @ upper - 1.0
        lo, hi = np.concatenate(self.lo), np.concatenate(self.hi)
        return LinearConstraint(a, np.where(np.isfinite(lo), lo, least), np.where(np.isfinite(hi), hi, most))


def solve_exact(inst: Instance, time_limit: float = 10.0) -> ExactResult:
    start = time.perf_counter()
    n, m = inst.n, inst.m
    if m == 0:
        return ExactResult([[] for _ in range(n)], 0.0, 0.0, True, 0.0, "no tasks", 0.0)
    el = inst.eligible
    incumbent = sga(inst, PathScore("time"))
    ub = makespan_of(inst, incumbent)
    lb = lower_bound(inst)
    if ub <= lb + 1e-9:
        return ExactResult(incumbent, ub, lb, True, 0.0, "incumbent meets the lower bound", time.perf_counter() - start)

    # variable layout
    xi, xj = np.nonzero(el)  # start arcs = served pairs
    nx = len(xi)
    share = (el.astype(int).T @ el.astype(int)) > 0  # [m, m] some robot may serve both
    np.fill_diagonal(share, False)
    share &= np.isfinite(inst.d_tt)
    wj, wk = np.nonzero(share)
    nw = len(wj)
    ny = nx  # y over the same eligible pairs
    ox, ow, oy, ot, oT = 0, nx, nx + nw, nx + nw + ny, nx + nw + ny + m
    nv = oT + 1
    d_max = float(np.max(np.concatenate([inst.d_rt[el], inst.d_tt[share] if nw else [0.0]])))
    big = ub + d_max

    b = _Builder(nv)
    ones = lambda k: np.ones(k)  # noqa: E731
    # one way into each task
    b.add(
        [np.concatenate([ox + np.nonzero(xj == j)[0], ow + np.nonzero(wk == j)[0]]) for j in range(m)],
        [ones(int((xj == j).sum() + (wk == j).sum())) for j in range(m)],
        1,
        1,
    )
    # at most one way out of each task and each start
    b.add([ow + np.nonzero(wj == j)[0] for j in range(m)], [ones(int((wj == j).sum())) for j in range(m)], 0, 1)
    b.add([ox + np.nonzero(xi == i)[0] for i in range(n)], [ones(int((xi == i).sum())) for i in range(n)], 0, 1)
    # each task served by one robot; a start arc gives its robot the task
    b.add([oy + np.nonzero(xj == j)[0] for j in range(m)], [ones(int((xj == j).sum())) for j in range(m)], 1, 1)
    b.add([np.array([ox + p, oy + p]) for p in range(nx)], [np.array([1.0, -1.0])] * nx, -np.inf, 0)
    # arcs keep the robot: y[i,k] - y[i,j] - w[j,k] >= -1 (both directions); a missing
    # y (ineligible pair) is 0, which forbids the arc for that robot's side
    pair = {(int(i), int(j)): p for p, (i, j) in enumerate(zip(xi, xj))}
    cols, vals = [], []
    for a, (j, k) in enumerate(zip(wj, wk)):
        for i in range(n):
            pj, pk = pair.get((i, int(j))), pair.get((i, int(k)))
            if pj is None and pk is None:
                continue
            for src, dst in ((pj, pk), (pk, pj)):
                c, v = [ow + a], [-1.0]
                if dst is not None:
                    c.append(oy + dst), v.append(1.0)
                if src is not None:
                    c.append(oy + src), v.append(-1.0)
                cols.append(np.array(c)), vals.append(np.array(v))
    b.add(cols, vals, -1, np.inf)
    # times: t[j] - d(s_i, j) x[i, j] >= 0
    b.add([np.array([ot + j, ox + p]) for p, j in enumerate(xj)], [np.array([1.0, -inst.d_rt[i, j]]) for i, j in zip(xi, xj)], 0, np.inf)
    # t[k] - t[j] - M w[j, k] >= d(j, k) - M
    b.add(
        [np.array([ot + k, ot + j, ow + a]) for a, (j, k) in enumerate(zip(wj, wk))],
        [np.array([1.0, -1.0, -big])] * nw,
        np.array([inst.d_tt[j, k] - big for j, k in zip(wj, wk)]) if nw else np.zeros(0),
        np.inf,
    )
    # T >= t[j]
    b.add([np.array([oT, ot + j]) for j in range(m)], [np.array([1.0, -1.0])] * m, 0, np.inf)
    # N T >= total arc length
    lengths = np.concatenate([inst.d_rt[xi, xj], inst.d_tt[wj, wk]])
    b.add([np.concatenate([[oT], np.arange(ox, ox + nx + nw)])], [np.concatenate([[float(n)], -lengths])], 0, np.inf)

    lower = np.zeros(nv)
    upper = np.ones(nv)
    lower[oT], upper[oT] = lb, ub
    upper[ot : ot + m] = ub
    integrality = np.zeros(nv)
    integrality[: ot] = 1
    cost = np.zeros(nv)
    cost[oT] = 1.0
    left = max(0.05, time_limit - (time.perf_counter() - start))
    res = milp(
        cost,
        constraints=[b.constraint(lower, upper)],
        integrality=integrality,
        bounds=Bounds(lower, upper),
        options={"time_limit": left, "disp": False},
    )
    dual = getattr(res, "mip_dual_bound", None)
    bound = max(lb, float(dual)) if dual is not None and np.isfinite(dual) else lb
    if res.x is None:
        paths, value = incumbent, ub
        status = f"HiGHS gave no plan ({res.message}); SGA's plan"
    else:
        x = res.x
        nxt = {int(wj[a]): int(wk[a]) for a in np.nonzero(x[ow : ow + nw] > 0.5)[0]}
        paths = [[] for _ in range(n)]
        for p in np.nonzero(x[ox : ox + nx] > 0.5)[0]:
            j = int(xj[p])
            seq = [j]
            while seq[-1] in nxt:
                seq.append(nxt[seq[-1]])
            paths[int(xi[p])] = seq
        value = makespan_of(inst, paths)
        if value > ub:  # HiGHS's incumbent is worse than SGA's (cannot be with T <= ub)
            paths, value = incumbent, ub
        status = res.message
    optimal = res.status == 0 and res.x is not None
    bound = value if optimal else min(bound, value)
    gap = 0.0 if optimal or value == 0 else (value - bound) / value
    return ExactResult(paths, value, bound, optimal, gap, str(status), time.perf_counter() - start)


class ExactPolicy(PlanPolicy):
    name = "exact"

    def __init__(self, time_limit: float = 10.0):
        self.time_limit = float(time_limit)
        super().__init__()

    def reset(self) -> None:
        super().reset()
        self.results: list[ExactResult] = []

    def plan(self, inst: Instance) -> list[list[int]]:
        result = solve_exact(inst, self.time_limit)
        self.results.append(result)
        return result.paths
