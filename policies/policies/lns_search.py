"""The anytime search of the lns planner: the whole team's routes from one instance, the
same on every robot that has the same inputs.

1. Instances whose exact solve fits the budget (subset_dp.work / DP_UNITS <= effort) are
   solved exactly by dynamic programming over task subsets; the local search then orders
   equal-makespan plans by arrival times.
2. Otherwise two constructions, regret insertion from empty routes and SGA (marginal path
   time), each improved by the local search of routes.py; the better one starts a large
   neighbourhood search: a few tasks removed (at random, a task and its nearest ones, or
   from the longest route, in turn), put back by regret insertion, the local search again;
   kept when better, or within 1% of the best (record-to-record travel, so that it can
   leave a local optimum). Every fourth round solves a sub-problem exactly instead: the
   longest route's robot (or a random one) with its nearest teammates, their tasks
   re-divided and re-ordered by subset_dp.
The budget is work (route evaluations; a subset_dp table entry counts 1/DP_UNITS), not
time, and the random choices come from a generator seeded with a constant: the same
inputs give the same routes.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import numpy as np

from . import subset_dp
from .plans import Instance, PathScore
from .routes import Problem, Solution, Work, less, local_search, repair
from .sga import sga

DP_UNITS = 150  # subset_dp table entries per unit of work (numpy: 150 of them take a route evaluation's time)
SUB_TASKS = 10
SUB_ROBOTS = 4
SEED = 20240611
ACCEPT = 0.01  # record-to-record travel: a candidate within this share of the best is kept


@dataclass
class SearchResult:
    routes: list[list[int]]
    cost: tuple[float, float]  # routes.Solution.cost
    makespan: float
    work: int  # units spent
    exact: bool  # proven optimal makespan (subset_dp on the whole instance)
    rounds: int  # large-neighbourhood rounds


def _exact(problem: Problem, inst: Instance, first) -> tuple[float, list[list[int]]]:
    d_start = inst.d_rt if first is None else inst.d_rt + first
    return subset_dp.solve(d_start, inst.d_tt, inst.eligible)


def search(
    inst: Instance, effort: int, weight: float = 0.0, first_penalty: np.ndarray | None = None
) -> SearchResult:
    """The best routes found within `effort` units of work (for the tasks some robot of
    the instance can complete; the others are left out)."""
    n, m = inst.n, inst.m
    served = np.nonzero(inst.eligible.any(0))[0]
    if len(served) < m:
        sub = _sub_instance(inst, list(range(n)), served.tolist())
        result = search(sub, effort, weight, None if first_penalty is None else first_penalty[:, served])
        result.routes = [[int(served[j]) for j in r] for r in result.routes]
        return result
    if m == 0:
        return SearchResult([[] for _ in range(n)], (0.0, 0.0), 0.0, 0, True, 0)
    problem = Problem(inst, weight, first_penalty)
    work = Work(effort)
    useful = [i for i in range(n) if inst.eligible[i].any()]
    if m <= subset_dp.MAX_TASKS and subset_dp.work(len(useful), m) <= effort * DP_UNITS:
        sub = _sub_instance(inst, useful, list(range(m)))
        value, sub_routes = _exact(problem, sub, None if first_penalty is None else first_penalty[useful])
        work.spend(subset_dp.work(len(useful), m) // DP_UNITS)
        routes = [[] for _ in range(n)]
        for k, i in enumerate(useful):
            routes[i] = sub_routes[k]
        sol = local_search(Solution(problem, routes), work)
        return SearchResult(sol.routes, sol.cost(), sol.makespan, work.used, np.isfinite(value), 0)

    starts = [Solution(problem, [[] for _ in range(n)])]
    repair(starts[0], list(range(m)), work)
    starts.append(Solution(problem, sga(inst, PathScore("time"))))
    for s in starts:
        if s.unassigned():
            repair(s, s.unassigned(), work)
        local_search(s, work)
    best = min(starts, key=_key)
    current = best.copy()
    rng = random.Random(SEED)
    rounds = 0
    while work.left:
        rounds += 1
        if rounds % 4 == 0:
            cand = _exact_neighbourhood(current, inst, first_penalty, rng, rounds, work)
        else:
            cand = current.copy()
            before = [list(r) for r in cand.routes]
            removed = _destroy(cand, rng, rounds % 4)
            if not repair(cand, removed, work):
                continue
            local_search(cand, work, {i for i in range(n) if cand.routes[i] != before[i]})
        if cand is None:
            continue
        cost = cand.cost()
        if less(cost, best.cost()):
            best = cand.copy()
            current = cand
        elif less(cost, current.cost()) or cost[0] <= best.cost()[0] * (1 + ACCEPT):
            current = cand
    return SearchResult(best.routes, best.cost(), best.makespan, work.used, False, rounds)


def _key(sol: Solution):
    return sol.cost()


def _destroy(sol: Solution, rng: random.Random, kind: int) -> list[int]:
    """Remove a few tasks (2 to a third of them, at least 2): at random (kind 1), a task
    and its nearest (2), or from the longest route and around it (3)."""
    p = sol.p
    m = p.m
    q = min(m, rng.randint(2, max(2, m // 3 + 1)))
    tasks = list(range(m))
    if kind == 1:
        removed = rng.sample(tasks, q)
    elif kind == 2:
        seed = rng.randrange(m)
        removed = sorted(tasks, key=lambda j: (p.d_tt[seed][j], j))[:q]
    else:
        longest = max(range(p.n), key=lambda i: (sol.dur[i], -i))
        route = sol.routes[longest]
        removed = list(route[-q:]) if route else []
        if len(removed) < q and route:
            last = route[-1]
            rest = sorted((j for j in tasks if j not in removed), key=lambda j: (p.d_tt[last][j], j))
            removed += rest[: q - len(removed)]
        elif not removed:
            removed = rng.sample(tasks, q)
    gone = set(removed)
    for i in range(p.n):
        if any(j in gone for j in sol.routes[i]):
            sol.routes[i] = [j for j in sol.routes[i] if j not in gone]
            sol.refresh(i)
    return removed


def _sub_instance(inst: Instance, robots: list[int], tasks: list[int]) -> Instance:
    r, t = np.asarray(robots, dtype=np.int64), np.asarray(tasks, dtype=np.int64)
    return Instance(
        inst.robots[r], inst.tasks[t], inst.d_rt[np.ix_(r, t)], inst.d_tt[np.ix_(t, t)],
        inst.eligible[np.ix_(r, t)], inst.positions[r],
    )  # fmt: skip


def _exact_neighbourhood(sol: Solution, inst: Instance, first, rng: random.Random, rounds: int, work: Work):
    """The routes of an anchor robot and its nearest teammates, re-divided and re-ordered
    exactly (subset_dp), the rest unchanged; None when nothing fits."""
    p = sol.p
    n = p.n
    anchor = rng.randrange(n) if rounds % 8 == 0 else max(range(n), key=lambda i: (sol.dur[i], -i))
    own = sol.routes[anchor]
    if not own:
        return None

    def closeness(b: int) -> float:
        near = min(p.d_rt[b][j] for j in own)
        if sol.routes[b]:
            near = min(near, min(p.d_tt[j][k] for j in own for k in sol.routes[b]))
        return near

    others = sorted((b for b in range(n) if b != anchor), key=lambda b: (closeness(b), b))
    robots, tasks = [anchor], list(own)
    for b in others:
        if len(robots) >= SUB_ROBOTS:
            break
        if len(tasks) + len(sol.routes[b]) > SUB_TASKS:
            continue
        robots.append(b)
        tasks += sol.routes[b]
    if len(tasks) > subset_dp.MAX_TASKS or len(robots) < 2:
        return None
    robots.sort()
    tasks.sort()
    sub = _sub_instance(inst, robots, tasks)
    work.spend(max(1, subset_dp.work(len(robots), len(tasks)) // DP_UNITS))
    value, routes = _exact(p, sub, None if first is None else first[np.ix_(robots, tasks)])
    if not np.isfinite(value):
        return None
    cand = sol.copy()
    for k, i in enumerate(robots):
        cand.routes[i] = [tasks[j] for j in routes[k]]
        cand.refresh(i)
    local_search(cand, work)
    return cand
