"""The exact minimum-makespan plan: which robot visits which targets, in which order.

A mixed-integer program solved by HiGHS (scipy.optimize.milp), robot-indexed (a
three-index vehicle-routing form). Nodes are the robots' start cells s_i and the tasks;
paths are open (a robot stops at its last target). Variables, only where b_i >= a_j and
the task is reachable:

  a[i, j]     robot i goes from its start to task j first
  x[i, j, k]  robot i goes from task j to task k (i eligible for both)
  u[j]        the position of task j along its robot's path (1..M), against subtours
  T           the makespan

  sum_i a[i, j] + sum_{i,k} x[i, k, j] = 1        one way into each task
  sum_k x[i, j, k] <= a[i, j] + sum_k x[i, k, j]  robot i leaves j only if it came there
  sum_j a[i, j] <= 1                              one first task per robot
  u[k] >= u[j] + 1 - M (1 - sum_i x[i, j, k])      no cycles (Miller-Tucker-Zemlin)
  T >= sum_j d(s_i, j) a[i, j] + sum_{j,k} d(j, k) x[i, j, k]   every robot's path length
  Lower-bound cut (valid for every plan): T >= max_j min_i d(s_i, j) over eligible i.
  An incumbent from SGA (marginal path time) bounds T <= UB.

The makespan constraint is exact per robot (no big-M on times), which keeps the LP bound
tight: 6 robots x 12 targets solve to optimality in seconds (median 7 s on a loaded
2-core machine), where a two-index big-M formulation (arrival times, arc robot
propagation) took the full 30 s limit (docs/grid.md). It returns the optimum when HiGHS proves it within the time limit, else
the incumbent with HiGHS's dual bound and the gap (or SGA's plan and the cut bound if
HiGHS has no incumbent yet). Executed in the grid world the plan takes exactly its
makespan: a robot follows shortest paths leg by leg, and a target that another robot
passes over first only shortens someone's path, which an optimal plan cannot allow.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix

from .options import EXACT_OPTIONS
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

    ai, aj = np.nonzero(el)  # start arcs
    na = len(ai)
    finite = np.isfinite(inst.d_tt)
    parts = []
    for i in range(n):  # robots, not cells
        js = np.nonzero(el[i])[0]
        j, k = np.meshgrid(js, js, indexing="ij")
        keep = (j != k) & finite[j, k]
        parts.append((np.full(int(keep.sum()), i), j[keep], k[keep]))
    xi, xj, xk = (np.concatenate([p[q] for p in parts]).astype(np.int64) for q in range(3))
    nx = len(xi)
    oa, ox, ou, oT = 0, na, na + nx, na + nx + m
    nv = oT + 1

    b = _Builder(nv)
    ones = np.ones
    # one way into each task
    b.add(
        [np.concatenate([oa + np.nonzero(aj == j)[0], ox + np.nonzero(xk == j)[0]]) for j in range(m)],
        [ones(int((aj == j).sum() + (xk == j).sum())) for j in range(m)],
        1,
        1,
    )
    # robot i leaves task j at most as often as it arrives there
    out_of = {(int(i), int(j)): [] for i, j in zip(ai, aj)}
    into = {(int(i), int(j)): [] for i, j in zip(ai, aj)}
    for q, (i, j, k) in enumerate(zip(xi.tolist(), xj.tolist(), xk.tolist())):
        out_of[(i, j)].append(ox + q)
        into[(i, k)].append(ox + q)
    keys = list(zip(ai.tolist(), aj.tolist()))
    b.add(
        [np.array(out_of[key] + [oa + p] + into[key]) for p, key in enumerate(keys)],
        [np.concatenate([ones(len(out_of[key])), [-1.0], -ones(len(into[key]))]) for key in keys],
        -np.inf,
        0,
    )
    # one first task per robot
    b.add([oa + np.nonzero(ai == i)[0] for i in range(n)], [ones(int((ai == i).sum())) for i in range(n)], 0, 1)
    # Miller-Tucker-Zemlin: u[k] - u[j] - M sum_i x[i, j, k] >= 1 - M
    pairs: dict[tuple[int, int], list[int]] = {}
    for q, (j, k) in enumerate(zip(xj.tolist(), xk.tolist())):
        pairs.setdefault((j, k), []).append(ox + q)
    b.add(
        [np.array([ou + k, ou + j] + qs) for (j, k), qs in pairs.items()],
        [np.concatenate([[1.0, -1.0], -float(m) * ones(len(qs))]) for qs in pairs.values()],
        1 - m,
        np.inf,
    )
    # T >= each robot's path length
    b.add(
        [np.concatenate([[oT], oa + np.nonzero(ai == i)[0], ox + np.nonzero(xi == i)[0]]) for i in range(n)],
        [
            np.concatenate([[1.0], -inst.d_rt[i, aj[ai == i]], -inst.d_tt[xj[xi == i], xk[xi == i]]])
            for i in range(n)
        ],
        0,
        np.inf,
    )

    lower, upper = np.zeros(nv), np.ones(nv)
    lower[ou : ou + m], upper[ou : ou + m] = 1.0, float(m)
    lower[oT], upper[oT] = lb, ub
    integrality = np.zeros(nv)
    integrality[:ou] = 1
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
        used = np.nonzero(res.x[ox : ox + nx] > 0.5)[0]
        paths = [[] for _ in range(n)]
        for p in np.nonzero(res.x[oa : oa + na] > 0.5)[0]:
            i = int(ai[p])
            nxt = {int(xj[q]): int(xk[q]) for q in used if xi[q] == i}
            seq = [int(aj[p])]
            while seq[-1] in nxt:
                seq.append(nxt[seq[-1]])
            paths[i] = seq
        value = makespan_of(inst, paths)
        if value > ub:  # cannot happen with T <= ub; keep the better plan regardless
            paths, value = incumbent, ub
        status = res.message
    optimal = res.status == 0 and res.x is not None
    bound = value if optimal else min(bound, value)
    gap = 0.0 if optimal or value == 0 else (value - bound) / value
    return ExactResult(paths, value, bound, optimal, gap, str(status), time.perf_counter() - start)


class ExactPolicy(PlanPolicy):
    name = "exact"
    options = EXACT_OPTIONS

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
