"""Routes of a team and the moves of a local search over them, for lns.py.

A solution gives each planning robot an ordered list of tasks (local indices of a
plans.Instance). Its cost is the pair (makespan + weight * mean arrival time, sum of
arrival times), compared in that order: the makespan first (the time the last task is
done), the arrival times as the tie-break that also makes a plan finish most tasks early
(what a step budget counts), and `weight` > 0 trades the two. Every move is evaluated in
O(1) or O(route length) from each route's arrival times, and every evaluation counts one
unit of work, so that a search ends after the same moves on every machine.

Moves (each kept only when it lowers the cost, the best of a sweep first):
- relocate: a task to another position of its own or another robot's route;
- swap: two tasks of different routes exchange their places;
- 2-opt: a segment of one route reversed;
- cross: two routes exchange their tails.
Repair is regret insertion: the unassigned task whose best robot beats its second best by
the most goes first, at its cheapest position.
"""

from __future__ import annotations

import numpy as np

from .plans import Instance

EPS = 1e-9


class Work:
    """A budget of move evaluations (units of work), counted down."""

    def __init__(self, budget: int):
        self.budget = int(budget)
        self.used = 0

    def spend(self, units: int) -> None:
        self.used += int(units)

    @property
    def left(self) -> bool:
        return self.used < self.budget


def less(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Cost a (primary, latency) below cost b: the primary first, latency on ties."""
    scale = b[0] if b[0] > 1.0 else 1.0
    if a[0] < b[0] - EPS * scale:
        return True
    return a[0] <= b[0] + EPS * scale and a[1] < b[1] - EPS * (b[1] if b[1] > 1.0 else 1.0)


class Problem:
    """An instance in Python lists (fast to index in the moves' inner loops)."""

    def __init__(self, inst: Instance, weight: float = 0.0, first_penalty: np.ndarray | None = None):
        self.inst = inst
        self.n, self.m = inst.n, inst.m
        self.d_rt = np.where(inst.eligible, inst.d_rt, np.inf).tolist()
        self.d_tt = inst.d_tt.tolist()
        self.eligible = inst.eligible.tolist()
        self.weight = float(weight) / max(1, self.m)
        # first_penalty[i][j]: added to robot i's route cost when j is its first task
        # (keeping robots on the target they head for, where a plan is remade)
        self.first = None if first_penalty is None else first_penalty.tolist()

    def start(self, i: int, j: int) -> float:
        d = self.d_rt[i][j]
        return d + self.first[i][j] if self.first is not None else d

    def route_cost(self, i: int, route: list[int]) -> tuple[float, float]:
        """(duration, sum of arrival times) of robot i's route."""
        if not route:
            return 0.0, 0.0
        t = self.start(i, route[0])
        lat = t
        d = self.d_tt
        for a, b in zip(route, route[1:]):
            t += d[a][b]
            lat += t
        return t, lat


class Solution:
    def __init__(self, problem: Problem, routes: list[list[int]]):
        self.p = problem
        self.routes = [list(r) for r in routes]
        self.dur = [0.0] * problem.n
        self.lat = [0.0] * problem.n
        self._top = self._lat_sum = None
        for i in range(problem.n):
            self.refresh(i)

    def copy(self) -> Solution:
        other = Solution.__new__(Solution)
        other.p, other.routes = self.p, [list(r) for r in self.routes]
        other.dur, other.lat = list(self.dur), list(self.lat)
        other._top, other._lat_sum = self._top, self._lat_sum
        return other

    def refresh(self, i: int) -> None:
        self.dur[i], self.lat[i] = self.p.route_cost(i, self.routes[i])
        self._top = None

    @property
    def makespan(self) -> float:
        return max(self.dur, default=0.0)

    def _summary(self):
        if getattr(self, "_top", None) is None:
            order = sorted(range(len(self.dur)), key=lambda i: -self.dur[i])[:3]
            self._top = [(self.dur[i], i) for i in order] + [(0.0, -1)] * 3
            self._lat_sum = sum(self.lat)
        return self._top, self._lat_sum

    def cost(self) -> tuple[float, float]:
        """(makespan + weight * mean arrival, sum of arrival times)."""
        top, lat = self._summary()
        return (top[0][0] + self.p.weight * lat, lat)

    def cost_with(self, i: int, d: float, la: float, k: int = -1, dk: float = 0.0, lk: float = 0.0):
        """The cost if route i had duration d and latency la (and route k dk and lk):
        O(1) from the three longest routes."""
        top, lat = self._summary()
        ms = 0.0
        for d0, r in top:
            if r != i and (k < 0 or r != k):
                ms = d0
                break
        if d > ms:
            ms = d
        lat += la - self.lat[i]
        if k >= 0:
            if dk > ms:
                ms = dk
            lat += lk - self.lat[k]
        return (ms + self.p.weight * lat, lat)

    def arrivals(self, i: int) -> list[float]:
        return arrivals_of(self.p, i, self.routes[i])

    def unassigned(self) -> list[int]:
        served = {j for r in self.routes for j in r}
        return [j for j in range(self.p.m) if j not in served]


# --------------------------------------------------------------------------- insertion


def insertion(sol: Solution, i: int, j: int, arr: list[float] | None = None) -> tuple[float, float, int]:
    """Cheapest insertion of task j into robot i's route: (new duration, new latency,
    position), by the route's cost pair; (inf, inf, -1) when i cannot complete j."""
    return insertion_into(sol.p, i, sol.routes[i], sol.dur[i], sol.lat[i], sol.arrivals(i) if arr is None else arr, j)


def arrivals_of(p: Problem, i: int, r: list[int]) -> list[float]:
    out = []
    if r:
        t = p.start(i, r[0])
        out.append(t)
        d = p.d_tt
        for a, b in zip(r, r[1:]):
            t += d[a][b]
            out.append(t)
    return out


def insertion_into(p: Problem, i: int, r: list[int], dur: float, lat: float, arr: list[float], j: int):
    """insertion() into route r of robot i whose duration, latency and arrivals are given."""
    if not p.eligible[i][j]:
        return np.inf, np.inf, -1
    k = len(r)
    d = p.d_tt
    best = (np.inf, np.inf, -1)
    for q in range(k + 1):
        if q == 0:
            reach = p.start(i, j)
            if k:
                shift = reach + d[j][r[0]] - p.start(i, r[0])  # every old arrival moves by this
                new_dur, new_lat = dur + shift, lat + reach + k * shift
            else:
                new_dur, new_lat = reach, reach
        else:
            prev = r[q - 1]
            reach = arr[q - 1] + d[prev][j]
            if q < k:
                shift = d[prev][j] + d[j][r[q]] - d[prev][r[q]]
                new_dur = dur + shift
                new_lat = lat + reach + (k - q) * shift
            else:
                new_dur = reach
                new_lat = lat + reach
        if new_dur < best[0] - EPS or (new_dur <= best[0] + EPS and new_lat < best[1] - EPS):
            best = (new_dur, new_lat, q)
    return best


def repair(sol: Solution, tasks: list[int], work: Work) -> bool:
    """Regret insertion of `tasks` (unassigned) into `sol`; False if one fits nowhere."""
    pending = list(tasks)
    n = sol.p.n
    cache: dict[tuple[int, int], tuple[float, float, int]] = {}
    arrivals = {i: sol.arrivals(i) for i in range(n)}
    while pending:
        pick = None
        work.spend(len(pending) * n)
        for j in pending:
            best = second = None  # (cost key, robot, position), the two cheapest robots
            for i in range(n):
                key = (i, j)
                if key not in cache:
                    cache[key] = insertion(sol, i, j, arrivals[i])
                    work.spend(len(sol.routes[i]) + 1)
                nd, nl, q = cache[key]
                if q < 0:
                    continue
                c = sol.cost_with(i, nd, nl)
                option = ((c[0], c[1], i), i, q)
                if best is None or option[0] < best[0]:
                    best, second = option, best
                elif second is None or option[0] < second[0]:
                    second = option
            if best is None:
                return False
            regret = (second[0][0] - best[0][0]) if second is not None else np.inf
            # the largest regret first; ties: the cheapest best insertion, then the lower task
            rank = (-regret, best[0][0], best[0][1], j)
            if pick is None or rank < pick[0]:
                pick = (rank, j, best[1], best[2])
        _, j, i, q = pick
        sol.routes[i].insert(q, j)
        sol.refresh(i)
        arrivals[i] = sol.arrivals(i)
        for key in [k for k in cache if k[0] == i]:
            del cache[key]
        pending.remove(j)
    return True


# --------------------------------------------------------------------------- local search


def _relocate(sol: Solution, work: Work, focus: set[int] | None = None) -> bool:
    p = sol.p
    base = sol.cost()
    best = None
    n = p.n
    arrivals = [sol.arrivals(i) for i in range(n)]
    for a in range(n):
        ra = sol.routes[a]
        for pos, j in enumerate(ra):
            without = ra[:pos] + ra[pos + 1 :]
            da, la = p.route_cost(a, without)
            work.spend(len(ra))
            for b in range(n):
                if not p.eligible[b][j] or (focus is not None and a not in focus and b not in focus):
                    continue
                if b == a:
                    nd, nl, q = insertion_into(p, a, without, da, la, arrivals_of(p, a, without), j)
                    work.spend(2 * len(without) + 1)
                    if q == pos:
                        continue
                    cost = sol.cost_with(a, nd, nl)
                    move = (a, pos, b, q)
                else:
                    nd, nl, q = insertion(sol, b, j, arrivals[b])
                    work.spend(len(sol.routes[b]) + 1)
                    cost = sol.cost_with(a, da, la, b, nd, nl)
                    move = (a, pos, b, q)
                if less(cost, base) and (best is None or less(cost, best[0])):
                    best = (cost, move)
        if not work.left:
            break
    if best is None:
        return False
    a, pos, b, q = best[1]
    j = sol.routes[a].pop(pos)
    sol.routes[b].insert(q, j)
    sol.refresh(a)
    sol.refresh(b)
    if focus is not None:
        focus.update((a, b))
    return True


def _best_pair_move(sol: Solution, work: Work, focus: set[int] | None, pairs) -> bool:
    """Apply the best improving rewrite of two routes: pairs(a, b, ra, rb) yields the
    candidate routes (na, nb) of robots a < b."""
    p = sol.p
    base = sol.cost()
    best = None
    for a in range(p.n):
        for b in range(a + 1, p.n):
            if focus is not None and a not in focus and b not in focus:
                continue
            for na, nb in pairs(a, b, sol.routes[a], sol.routes[b]):
                ca, cb = p.route_cost(a, na), p.route_cost(b, nb)
                work.spend(len(na) + len(nb))
                cost = sol.cost_with(a, ca[0], ca[1], b, cb[0], cb[1])
                if less(cost, base) and (best is None or less(cost, best[0])):
                    best = (cost, a, na, b, nb)
        if not work.left:
            break
    if best is None:
        return False
    _, a, na, b, nb = best
    sol.routes[a], sol.routes[b] = na, nb
    sol.refresh(a)
    sol.refresh(b)
    if focus is not None:
        focus.update((a, b))
    return True


def _swap(sol: Solution, work: Work, focus: set[int] | None = None) -> bool:
    """Two routes exchange one target each, in place."""
    el = sol.p.eligible

    def pairs(a, b, ra, rb):
        for x, j in enumerate(ra):
            if el[b][j]:
                for y, k in enumerate(rb):
                    if el[a][k]:
                        yield ra[:x] + [k] + ra[x + 1 :], rb[:y] + [j] + rb[y + 1 :]

    return _best_pair_move(sol, work, focus, pairs)


def _two_opt(sol: Solution, work: Work, focus: set[int] | None = None) -> bool:
    p = sol.p
    base = sol.cost()
    best = None
    for a in range(p.n) if focus is None else sorted(focus):
        r = sol.routes[a]
        for x in range(len(r) - 1):
            for y in range(x + 1, len(r)):
                nr = r[:x] + r[x : y + 1][::-1] + r[y + 1 :]
                c = p.route_cost(a, nr)
                work.spend(len(r))
                cost = sol.cost_with(a, c[0], c[1])
                if less(cost, base) and (best is None or less(cost, best[0])):
                    best = (cost, a, nr)
    if best is None:
        return False
    _, a, nr = best
    sol.routes[a] = nr
    sol.refresh(a)
    return True


def _cross(sol: Solution, work: Work, focus: set[int] | None = None) -> bool:
    """Two routes exchange their tails (2-opt*): a[:x] + b[y:] and b[:y] + a[x:]."""
    el = sol.p.eligible

    def pairs(a, b, ra, rb):
        # tails a[x:] that b can take, b[y:] that a can take
        ok_a = [all(el[b][j] for j in ra[x:]) for x in range(len(ra) + 1)]
        ok_b = [all(el[a][j] for j in rb[y:]) for y in range(len(rb) + 1)]
        for x in (x for x in range(len(ra) + 1) if ok_a[x]):
            for y in (y for y in range(len(rb) + 1) if ok_b[y]):
                if (x, y) != (len(ra), len(rb)) and (x, y) != (0, 0):
                    yield ra[:x] + rb[y:], rb[:y] + ra[x:]

    return _best_pair_move(sol, work, focus, pairs)


MOVES = (_relocate, _swap, _two_opt, _cross)


def local_search(sol: Solution, work: Work, focus: set[int] | None = None) -> Solution:
    """Apply the best improving move of each neighbourhood in turn until none improves
    (or the work runs out); with `focus`, only moves that touch those routes (the ones a
    repair changed; a route a move changes joins them)."""
    improved = True
    while improved and work.left:
        improved = False
        for move in MOVES:
            while work.left and move(sol, work, focus):
                improved = True
    return sol
