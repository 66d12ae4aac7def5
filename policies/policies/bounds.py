"""How far from perfect: bounds on the best makespan any team could reach in a continuous
scenario, under the world's dynamics (sim_node.dynamics: velocity damped by 0.25 a tick,
force 5 x command, dt 0.1) and visit rule (within the visit radius, b_i >= a_j).

Lower bound. Two facts about a robot that starts at rest:
- after T ticks its displacement lies in the ball of radius D(T) = c (T - a (1 - a^T) /
  (1 - a)) of the action set's norm (a = 1 - damping, c = dt^2 x sensitivity / (1 - a)),
  since displacement = c sum_s u_s (1 - a^(T - s)) for commands u_s;
- from then on it moves at most c = 0.2 a tick, whatever its velocity.
The action set is the paper's five discrete actions (stay, +-x, +-y: the L1 unit ball), or
with `actions="box"` any cmd_vel in [-1, 1]^2 (the Chebyshev ball, a looser bound).
So robot i needs at least R(i, j) ticks to come within the radius of target j (the
smallest T with D(T) >= its distance to the target's disk), and a robot that visits j and
then k needs at least max(1, ceil(|j - k| / c)) ticks between the two visits (their disks
2 radii closer; one visit a tick). Every episode of the world assigns each target to the
robot that visits it and orders each robot's visits, and its makespan is at least the
largest sum of these leg times along a robot's visits: so the minimum over assignments and
orders (the exact MILP of policies.exact, on an Instance with these leg times) is a lower
bound on the makespan of every policy. Where HiGHS does not prove the optimum within its
time limit, its dual bound is used (still a lower bound). The arena's walls only slow a
robot, and the visit rule's "closest affordable target" only delays a visit.

Upper bound. The MILP's routes, executed in the world by RouteFollower (each robot makes
for the first unvisited target of its route with a time-optimal one-step rule: the action
after which the fewest ticks can still bring it into the target's disk), give an episode
whose makespan no optimum exceeds. Any policy's own episode is another such upper bound.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from sim_node.dynamics import ACTIONS, DAMPING, DT, SENSITIVITY
from sim_node.rewards import VISIT_RADIUS

from .base import Policy
from .exact import lower_bound as exact_cut
from .exact import solve_exact
from .plans import Instance, PathScore
from .sga import sga

DECAY = 1.0 - DAMPING  # a: the velocity kept from one tick to the next
STEP = DT * DT * SENSITIVITY / DAMPING  # c: the most a robot moves in a tick (0.2 arena units)
ACTION_SETS = ("discrete", "box")
HORIZON = 4000  # ticks tabulated for D(T): far beyond any continuous episode
FOLLOW_HORIZON = 80  # ticks a RouteFollower looks ahead (one leg)
SLACK = 1e-5  # float32 positions: a distance within this of a reach counts as reached


@dataclass(frozen=True)
class MakespanBound:
    lower: int  # no episode of the scenario completes every target sooner
    exact: bool  # the whole relaxation was solved to optimality (no tighter bound comes from it)
    routes: list[list[int]]  # robot index -> target indices: the relaxation's best plan (else SGA's)
    solve_time_s: float


def reach(T: np.ndarray | int) -> np.ndarray:
    """D(T): the farthest a robot starting at rest gets in T ticks (the action set's norm)."""
    t = np.asarray(T, dtype=float)
    return STEP * (t - DECAY * (1.0 - DECAY**t) / (1.0 - DECAY))


_REACH = reach(np.arange(HORIZON + 1))


def ticks_from_rest(distance: np.ndarray) -> np.ndarray:
    """The fewest ticks in which a robot at rest can move `distance` (the action norm)."""
    d = np.maximum(np.asarray(distance, dtype=float) - SLACK, 0.0)
    return np.searchsorted(_REACH, d, side="left").astype(float)


def ticks_moving(distance: np.ndarray) -> np.ndarray:
    """The fewest ticks between two visits `distance` apart (whatever the velocity), at
    least one: a robot completes one target a tick."""
    d = np.maximum(np.asarray(distance, dtype=float) - SLACK, 0.0)
    return np.maximum(1.0, np.ceil(d / STEP))


def distance_to_disk(offset, radius: float, actions: str = "discrete"):
    """The action norm's distance from the origin to the Euclidean disk of `radius` about
    `offset` [..., 2] (L1 for the discrete actions, Chebyshev for the box): the least
    displacement that ends within the radius. numpy arrays or torch tensors."""
    if actions not in ACTION_SETS:
        raise ValueError(f"actions: expected {' or '.join(ACTION_SETS)}, got {actions!r}")
    xp = torch if isinstance(offset, torch.Tensor) else np
    a = xp.abs(offset if xp is torch else np.asarray(offset, dtype=float))
    x, y = a.max(-1), a.min(-1)  # x >= y >= 0
    if xp is torch:
        x, y = x.values, y.values
    r = float(radius)
    if actions == "discrete":
        # the nearest point of the disk in L1: on the chord at height y while y < r / sqrt 2
        # (then x - sqrt(r^2 - y^2)), else at 45 degrees (x + y - r sqrt 2)
        steep = x - xp.sqrt((r * r - y * y).clip(0.0))
        flat = x + y - r * math.sqrt(2.0)
        return xp.where(y < r / math.sqrt(2.0), steep, flat).clip(0.0)
    # Chebyshev: the square of half-side s about the offset touches the disk
    single = x - r  # the square's side x - s meets the disk while y <= s
    both = ((x + y) - xp.sqrt((2 * r * r - (x - y) ** 2).clip(0.0))) / 2
    return xp.where(y <= single, single, both).clip(0.0)


def bound_instance(robots: np.ndarray, capabilities: np.ndarray, targets: np.ndarray, requirements: np.ndarray,
                   radius: float = VISIT_RADIUS, actions: str = "discrete") -> Instance:  # fmt: skip
    """The relaxation as a planning Instance: leg times in ticks (R(i, j) from each robot's
    start at rest, the moving bound between targets), eligibility b_i >= a_j."""
    robots, targets = np.asarray(robots, float), np.asarray(targets, float)
    d_rt = ticks_from_rest(distance_to_disk(targets[None, :, :] - robots[:, None, :], radius, actions))
    d_tt = ticks_moving(distance_to_disk(targets[None, :, :] - targets[:, None, :], 2 * radius, actions))
    np.fill_diagonal(d_tt, 0.0)
    eligible = np.asarray(capabilities)[:, None] >= np.asarray(requirements)[None, :]
    return Instance(np.arange(len(robots)), np.arange(len(targets)), d_rt, d_tt, eligible, robots)


def scenario_instance(scenario, actions: str = "discrete") -> Instance:
    if scenario.world != "continuous":
        raise ValueError(f"makespan bounds are for the continuous world, not {scenario.world!r}")
    return bound_instance(
        np.array([[r.x, r.y] for r in scenario.robots]), np.array([r.capability for r in scenario.robots]),
        np.array([[t.x, t.y] for t in scenario.targets]), np.array([t.requirement for t in scenario.targets]),
        actions=actions,
    )  # fmt: skip


def restrict(inst: Instance, rows: np.ndarray, cols: np.ndarray) -> Instance:
    """The instance of robots `rows` and targets `cols` alone."""
    return Instance(
        np.arange(len(rows)), np.arange(len(cols)), inst.d_rt[np.ix_(rows, cols)], inst.d_tt[np.ix_(cols, cols)],
        inst.eligible[np.ix_(rows, cols)], inst.positions[rows],
    )  # fmt: skip


def nested_problems(capabilities: np.ndarray, requirements: np.ndarray):
    """(robots, targets) pairs whose minimum makespan bounds the whole one's: the k most
    capable robots and the targets that no other robot can do (a_j above the (k+1)-th
    capability), k = 1..N (the last is the whole problem). Dropping targets never
    lengthens the best plan, and those targets have no other robot to go to."""
    order = np.argsort(-np.asarray(capabilities), kind="stable")
    caps = np.asarray(capabilities)[order]
    for k in range(1, len(order) + 1):
        floor = caps[k] if k < len(order) else -np.inf
        targets = np.nonzero(np.asarray(requirements) > floor)[0]
        if len(targets):
            yield np.sort(order[:k]), targets


def lower_bound(scenario, time_limit: float = 2.0, actions: str = "discrete", most_arcs: int = 20_000) -> MakespanBound:
    """The makespan lower bound of one continuous scenario (module docstring): the largest
    of the targets' own first-leg bound and the nested problems' MILP bounds, solved in
    order of size until one is not solved to optimality within `time_limit` or has more
    than `most_arcs` robot-target-target arcs (larger ones would not be either)."""
    start = time.perf_counter()
    inst = scenario_instance(scenario, actions)
    best = exact_cut(inst)
    caps = np.array([r.capability for r in scenario.robots])
    reqs = np.array([t.requirement for t in scenario.targets])
    routes, exact = None, False
    for rows, cols in nested_problems(caps, reqs):
        part = restrict(inst, rows, cols)
        if int(part.eligible.sum()) * len(cols) > most_arcs:
            break
        result = solve_exact(part, time_limit)
        best = max(best, result.bound)
        if len(rows) == inst.n and len(cols) == inst.m:
            routes, exact = result.paths, result.optimal
        if not result.optimal:
            break
    if routes is None:  # the whole problem was not tried: SGA's plan of the relaxation
        routes = sga(inst, PathScore("time"))
    # leg times are whole ticks, so a fractional dual bound rounds up
    lower = int(math.ceil(best - 1e-6))
    return MakespanBound(lower, exact, [list(map(int, r)) for r in routes], time.perf_counter() - start)


class RouteFollower(Policy):
    """Each robot makes for the first unvisited target of its route (routes[b][i]: target
    indices of robot i in environment b) by the action after which the fewest ticks can
    still bring it within that target's disk; among those, the one after which the fewest
    can bring it to the next target of its route (it arrives heading on), then the nearer
    position to the target."""

    name = "routes"

    def __init__(self, routes: list[list[list[int]]], radius: float = VISIT_RADIUS):
        self.routes = routes
        self.radius = 0.9 * radius  # aim inside the disk: float32 positions, the visit rule's strict "<"
        drift = DT * DECAY * (1.0 - DECAY ** np.arange(1, FOLLOW_HORIZON)) / (1.0 - DECAY)  # a velocity's coasting
        self._drift = torch.tensor(np.concatenate([[0.0], drift]), dtype=torch.float32)
        self._reach = torch.tensor(_REACH[:FOLLOW_HORIZON], dtype=torch.float32)

    def goals(self, visited: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The first and second unvisited targets of each robot's route [B, N] (-1: none)."""
        b, n = visited.shape[0], len(self.routes[0])
        goal = torch.full((b, n, 2), -1, dtype=torch.long)
        seen = visited.tolist()
        for env in range(b):
            for i, route in enumerate(self.routes[env]):
                left = [j for j in route if not seen[env][j]][:2]
                goal[env, i, : len(left)] = torch.tensor(left, dtype=torch.long)
        return goal[..., 0], goal[..., 1]

    def _ticks(self, pos, vel, target) -> torch.Tensor:
        """Fewest ticks from states [B, N, A, 2] into the disks about target [B, N, 2]."""
        rest = target.unsqueeze(2) - pos
        coast = rest.unsqueeze(-2) - vel.unsqueeze(-2) * self._drift.view(1, 1, 1, -1, 1)  # [B, N, A, T, 2]
        reachable = distance_to_disk(coast, self.radius) <= self._reach.view(1, 1, 1, -1)
        return torch.where(reachable.any(-1), reachable.float().argmax(-1), len(self._reach))

    def act(self, view, egos=None) -> torch.Tensor:
        first, second = self.goals(view.visited)
        at = lambda g: view.target_positions.gather(1, g.clamp(min=0).unsqueeze(-1).expand(-1, -1, 2))  # noqa: E731
        vel = (view.positions - view.prev_positions) / DT
        actions = ACTIONS.view(1, 1, -1, 2).expand(*first.shape, -1, -1)
        nxt, nvel = view.dynamics.integrate(view.positions.unsqueeze(2), vel.unsqueeze(2), actions)
        now = self._ticks(nxt, nvel, at(first)).float()
        then = torch.where((second >= 0).unsqueeze(-1), self._ticks(nxt, nvel, at(second)).float(), 0.0)
        near = (at(first).unsqueeze(2) - nxt).norm(dim=-1)
        best = (now * 1e4 + then * 10.0 + near).argmin(-1)
        action = torch.where(first >= 0, best, torch.zeros_like(best))
        return action if egos is None else action.gather(1, egos.view(-1, 1))[:, 0]


def upper_bound(scenarios: list, routes: list[list[list[int]]]) -> torch.Tensor:
    """Makespans [B] of the routes executed in the world (RouteFollower), one batch of
    same-sized scenarios; an episode that does not finish has its step limit."""
    from sim_node.episode import play
    from sim_node.world import make_world

    world = make_world(scenarios)
    play(world, RouteFollower(routes).act)
    span = world.visit_tick.max(-1).values
    return torch.where(world.visited.all(-1), span, world.t)


def lower_bounds(scenarios: list, time_limit: float = 2.0, workers: int = 1, progress=None, done=None) -> list[MakespanBound]:
    """lower_bound of each scenario, in `workers` processes (spawned: the caller may hold
    threads that a fork would copy mid-lock); `progress(1)` after each, `done(k, bound)`
    as each is found (scenario index k)."""
    out: list = [None] * len(scenarios)

    def found(k: int, bound: MakespanBound) -> None:
        out[k] = bound
        if done:
            done(k, bound)
        if progress:
            progress(1)

    if workers <= 1 or len(scenarios) < 40:  # a worker's start costs what 40 small bounds do
        for k, s in enumerate(scenarios):
            found(k, lower_bound(s, time_limit))
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(lower_bound, s, time_limit): k for k, s in enumerate(scenarios)}
        for f in as_completed(futures):
            found(futures[f], f.result())
    return out


def ratios(steps, lower) -> dict:
    """A policy's steps against the lower bounds of the same episodes: the mean and the
    worst ratio (an episode whose bound is 0 counts 1 when it takes no step either)."""
    steps, lower = np.asarray(steps, float), np.asarray(lower, float)
    r = np.where(lower > 0, steps / np.maximum(lower, 1.0), np.where(steps > 0, np.inf, 1.0))
    return {"bound_ratio_mean": float(r.mean()), "bound_ratio_worst": float(r.max()), "bound_mean": float(lower.mean())}
