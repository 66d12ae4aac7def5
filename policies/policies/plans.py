"""Planners that assign each robot an ordered list of targets (SGA, CBBA, exact), then
follow it: each robot's goal is the first unvisited target of its list, reached along a
shortest path (the world's steer). Shared here: the instance a planner sees, the two path
scores of CBBA/SGA, and the policy that executes plans and re-plans.

Instance: the planning robots (all robots, or the rows a TeamPolicy gives this policy),
the unvisited targets, robot-to-target and target-to-target distances of the world (path
lengths in moves on a grid, Euclidean in the continuous world) and eligibility (robot
i can complete j, rewards.completable: b_i >= a_j and no lower-index target of j's
position that i affords; and j reachable).

Re-deciding: a plan is made on the first tick, and again whenever the world departs from
it: a target is visited by a robot other than the one the plan gave it to (a teammate
outside the planners, or a robot passing over it on its way), or the team changes
(CBBA over a range-limited graph, or after a consensus that hit its round cap: at
every visit, since its agents' winner lists may then disagree). A
target visited on the way by the robot that planned it later is just skipped.
"""

from __future__ import annotations

import time
from abc import abstractmethod
from dataclasses import dataclass, field

import numpy as np
import torch

from sim_node.rewards import completable
from sim_node.world import TeamView

from .base import take_rows
from .heuristics import GoalPolicy

NONE = -1


@dataclass
class Instance:
    robots: np.ndarray  # [n] row of each planning robot in the view
    tasks: np.ndarray  # [m] target index of each task
    d_rt: np.ndarray  # [n, m] robot start -> task
    d_tt: np.ndarray  # [m, m] task -> task
    eligible: np.ndarray  # [n, m] bool
    positions: np.ndarray  # [n, 2] robot positions (communication graphs)

    @property
    def n(self) -> int:
        return len(self.robots)

    @property
    def m(self) -> int:
        return len(self.tasks)


def instance_of(view: TeamView, env: int, rows: list[int] | None = None) -> Instance:
    """The planning problem of environment `env`: unvisited targets, robots `rows`."""
    n_all = view.positions.shape[1]
    robots = np.arange(n_all) if rows is None else np.asarray(sorted(rows))
    tasks = np.nonzero(~view.visited[env].numpy())[0]
    pos = view.positions[env : env + 1, robots]
    tpos = view.target_positions[env : env + 1, tasks]
    d_rt = view.dynamics.distances(pos, tpos)[0].double().numpy()
    d_tt = view.dynamics.distances(tpos, tpos)[0].double().numpy()
    able = completable(view.capabilities[env : env + 1], view.requirements[env : env + 1], view.target_positions[env : env + 1])
    eligible = able[0][np.ix_(robots, tasks)].numpy() & np.isfinite(d_rt)
    return Instance(robots, tasks, d_rt, d_tt, eligible, pos[0].double().numpy())


# --------------------------------------------------------------------------- path scores


@dataclass(frozen=True)
class PathScore:
    """Score of a robot's path and the best insertion of a task into it.

    kind "tdr": time-discounted reward, S(p) = sum over tasks of lam ** (arrival time);
    kind "time": marginal path time, the bid for j is C - (increase in the path's duration
    when j is inserted at its best position), C a constant above any increase, so that
    every eligible bid is positive and the highest bid is the cheapest insertion.
    Both evaluate every insertion position (the score depends on where j goes)."""

    kind: str = "tdr"
    lam: float = 0.95

    def constant(self, inst: Instance) -> float:
        finite = np.concatenate([inst.d_rt[np.isfinite(inst.d_rt)], inst.d_tt[np.isfinite(inst.d_tt)], [0.0]])
        return 2.0 * float(finite.max()) + 1.0

    def insertions(self, inst: Instance, i: int, path: list[int], candidates: np.ndarray):
        """Best marginal score and insertion index for each candidate task (local index).

        Returns (gain [len(candidates)], position [len(candidates)])."""
        c = np.asarray(candidates, dtype=np.int64)
        if len(c) == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        p = np.asarray(path, dtype=np.int64)
        k = len(p)
        # prev -> j and j -> next for each insertion position n in 0..k: [len(c), k + 1]
        d_prev = np.empty((len(c), k + 1))
        d_prev[:, 0] = inst.d_rt[i, c]
        if k:
            d_prev[:, 1:] = inst.d_tt[np.ix_(p, c)].T
        d_next = np.zeros((len(c), k + 1))
        if k:
            d_next[:, :k] = inst.d_tt[np.ix_(c, p)]
        legs = np.concatenate([[inst.d_rt[i, p[0]]], inst.d_tt[p[:-1], p[1:]]]) if k else np.zeros(0)
        arrive = np.cumsum(legs)  # [k]
        t_prev = np.concatenate([[0.0], arrive])  # time at the node before position n
        leg_out = np.concatenate([legs, [0.0]])  # the leg the insertion replaces (0 at the end)
        detour = d_prev + d_next - leg_out[None, :]
        detour[:, k] = d_prev[:, k]  # appended: no following leg
        if self.kind == "time":
            gain = self.constant(inst) - detour
        elif self.kind == "tdr":
            lam = self.lam
            discounted = lam**arrive
            after = np.concatenate([np.cumsum(discounted[::-1])[::-1], [0.0]])  # sum over tasks from n on
            gain = lam ** (t_prev[None, :] + d_prev) + after[None, :] * (lam**detour - 1.0)
        else:
            raise ValueError(f"unknown score {self.kind!r}")
        gain = np.where(np.isfinite(detour), gain, -np.inf)
        best = gain.argmax(axis=1)  # first position on ties
        return gain[np.arange(len(c)), best], best

    def path_value(self, inst: Instance, i: int, path: list[int]) -> float:
        if not path:
            return 0.0
        p = np.asarray(path)
        legs = np.concatenate([[inst.d_rt[i, p[0]]], inst.d_tt[p[:-1], p[1:]]])
        arrive = np.cumsum(legs)
        if self.kind == "time":
            return float(len(p) * self.constant(inst) - arrive[-1])
        return float((self.lam**arrive).sum())


def path_duration(inst: Instance, i: int, path: list[int]) -> float:
    if not path:
        return 0.0
    p = np.asarray(path)
    return float(inst.d_rt[i, p[0]] + inst.d_tt[p[:-1], p[1:]].sum())


# --------------------------------------------------------------------------- execution


@dataclass
class PlanStats:
    plans: int = 0
    plan_time_s: float = 0.0
    messages: int = 0
    rounds: int = 0
    extra: dict = field(default_factory=dict)
    per_env: dict = field(default_factory=dict)  # environment -> {"messages", "rounds"} (a batch's own)

    def talk(self, env: int, messages: int, rounds: int) -> None:
        self.messages += messages
        self.rounds += rounds
        mine = self.per_env.setdefault(env, {"messages": 0, "rounds": 0})
        mine["messages"] += messages
        mine["rounds"] += rounds


class PlanPolicy(GoalPolicy):
    """Follows per-robot target lists; subclasses make the lists (plan())."""

    # True: re-plan at every visit, not only when the world departs from the plan (CBBA
    # over a range-limited graph, or a consensus that hit its round cap: the agents' winner
    # lists may disagree, and a visit is the one trigger that every agent sees alike)
    replan_every_visit = False
    converged = True  # the last plan's consensus converged (CBBA sets it)

    def __init__(self):
        self.members: list[int] | None = None  # rows this policy plans for (None: all)
        self.reset()

    def reset(self) -> None:
        self._plans: dict[int, dict] = {}
        self.stats = PlanStats()

    @abstractmethod
    def plan(self, inst: Instance) -> list[list[int]]:
        """Ordered task lists (local task indices into inst.tasks), one per inst robot."""

    def _needs_plan(self, env: int, view: TeamView, n_all: int) -> bool:
        """First tick, another team size, or a target visited while its planned robot is
        not on its cell (someone else took it)."""
        state = self._plans.get(env)
        if state is None or state["n"] != n_all:
            return True
        visited = view.visited[env].numpy()
        new = np.nonzero(visited & ~state["visited"])[0]
        state["visited"] = visited.copy()
        if len(new) and state.get("every_visit"):
            return True
        for j in new:
            owner = state["owner"].get(int(j), NONE)
            if owner == NONE or not bool((view.positions[env, owner] == view.target_positions[env, j]).all()):
                return True
        return False

    def needs_plan(self, view: TeamView, env: int = 0) -> bool:
        """Whether the next act() re-plans environment `env` (without changing anything)."""
        state = self._plans.get(env)
        saved = None if state is None else state["visited"]
        try:
            return self._needs_plan(env, view, view.capabilities.shape[1])
        finally:
            if state is not None:
                state["visited"] = saved

    def adopt(
        self, view: TeamView, env: int, routes: dict[int, list[int]], owner: dict[int, int], every_visit: bool = False
    ) -> None:
        """Take a plan made elsewhere (a robot node's CBBA consensus): robot row -> target
        indices, the planned robot of every assigned target, and whether to re-plan at
        every visit."""
        self._plans[env] = {
            "n": view.capabilities.shape[1],
            "routes": routes,
            "owner": owner,
            "visited": view.visited[env].numpy().copy(),
            "every_visit": every_visit,
        }
        self.stats.plans += 1

    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        b, n_all = view.capabilities.shape
        goal = torch.full((b, n_all), -1, dtype=torch.long)
        for env in range(b):
            if self._needs_plan(env, view, n_all):
                inst = instance_of(view, env, self.members)
                self.planning_env = env
                start = time.perf_counter()
                lists = self.plan(inst) if inst.m else [[] for _ in range(inst.n)]
                self.stats.plan_time_s += time.perf_counter() - start
                self.stats.plans += 1
                routes = {int(inst.robots[k]): [int(inst.tasks[t]) for t in lst] for k, lst in enumerate(lists)}
                self._plans[env] = {
                    "n": n_all,
                    "routes": routes,
                    "owner": {j: r for r, lst in routes.items() for j in lst},
                    "visited": view.visited[env].numpy().copy(),
                    "every_visit": self.replan_every_visit or not getattr(self, "converged", True),
                }
            visited = view.visited[env]
            for r, lst in self._plans[env]["routes"].items():
                goal[env, r] = next((j for j in lst if not bool(visited[j])), -1)
        return goal if egos is None else take_rows(goal, egos.view(-1, 1))[:, 0]

    def routes(self, env: int = 0) -> dict[int, list[int]]:
        """The current plan of environment `env`: robot row -> target indices in order."""
        return self._plans[env]["routes"]
