"""lns: a communication-free planner near the optimum. Every robot running it solves the
whole team's problem from what it sees (the targets, every teammate's pose and
capability) and executes its own part; teammates that see the same things compute the
same plan (lns_search is deterministic, its budget counted in work), so they agree
without a message.

It plans again when the world departs from the plan: at a visit, when the team changes,
and when a teammate's move is not the one the plan gave it. A plan is a function of the
view and of the last moves seen (never of an earlier plan), so robots whose views
differed agree again as soon as their views do; a robot that has been heading for a
target keeps it unless another plan is better by more than a step (the heading
penalty), which keeps plans stable and lets the plan take in what a teammate is doing.

What each teammate does is checked against what was expected of it, every tick:
- a planned robot seen standing still once where the plan moved it is believed to have
  moved (its pose came late; the next one tells), and a move that no action explains (a
  late pose catching up) says nothing;
- a robot is believed to run this planner until EVIDENCE moves in a row miss the plan;
  then it is predicted as greedy or the affordance heuristic (path or straight-line
  distances: deterministic from the same view) if those moves fit one, else left out of
  the plan until the next visit (unknown);
- a predicted robot is simulated forward in the world (World.from_view, its policy's own
  act) while the planned robots follow the plan; the targets it completes there are left
  to it, and the plan is made again for the rest (ROUNDS rounds).
In the continuous worlds legs cost ticks (travel_time), not lengths.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from sim_node.dynamics import ACTIONS, DT
from sim_node.world import TeamView, World

from .base import take_rows
from .heuristics import AffordanceHeuristic, GoalPolicy, Greedy
from .lns_search import search
from .options import LNS_OPTIONS
from .plans import Instance, PlanStats, instance_of
from .travel_time import leg_times, ticks_to_reach_all

PLAN = "plan"
MODELS = ("greedy", "affordance", "affordance_euclidean")  # predicted, in this order of belief
ROUNDS = 3  # plan, simulate the others, plan again
HEADING_PENALTY = 1.0  # steps a plan pays to turn a robot away from the target it heads for
EVIDENCE = 6  # moves in a row that miss the plan and fit a policy before a robot is predicted by it


def _model(name: str):
    if name == "greedy":
        return Greedy()
    return AffordanceHeuristic(euclidean=name == "affordance_euclidean")


class _Env:
    """What one environment's planner remembers: the last two views' positions, the
    hypotheses about each robot, the plan and the actions it expects."""

    def __init__(self, n: int):
        self.n = n
        self.beliefs: list[list[str]] = [[PLAN, *MODELS] for _ in range(n)]
        self.still = [0] * n  # ticks each robot has been seen standing still
        self.misses = [0] * n  # moves in a row that missed the plan
        self.fits: list[dict[str, int]] = [{} for _ in range(n)]  # of those, in a row that fit each model
        self.view: TeamView | None = None  # the previous tick's view (this environment only)
        self.before: torch.Tensor | None = None  # positions one tick before that view
        self.expected: dict[int, int] = {}  # row -> action the plan gave it at that view
        self.routes: dict[int, list[int]] = {}
        self.visited: np.ndarray | None = None
        self.between: np.ndarray | None = None  # ticks between targets (continuous worlds)


class LNSPolicy(GoalPolicy):
    name = "lns"
    options = LNS_OPTIONS

    members: list[int] | None = None  # an in-process team's rows of this policy (TeamPolicy)

    def __init__(self, effort: int = 40000, latency_weight: float = 0.5, predict: bool = True):
        """predict=False plans as if every teammate ran lns (for measuring what the
        prediction of other policies is worth)."""
        self.effort = int(effort)
        self.latency_weight = float(latency_weight)
        self.predict = bool(predict)
        self.reset()

    def reset(self) -> None:
        self._envs: dict[int, _Env] = {}
        self.stats = PlanStats()

    # ------------------------------------------------------------------ per tick

    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        """Every robot's goal [B, N]; with egos [B] (a robot node's own row) that robot's,
        [B]: a robot asked about runs this planner whatever its moves look like."""
        b, n = view.capabilities.shape
        goal = torch.full((b, n), -1, dtype=torch.long)
        for env in range(b):
            pinned = set(self.members or ()) | ({int(egos[env])} if egos is not None else set())
            one = view.rows(torch.tensor([env]))
            state = self._envs.get(env)
            replan = state is None or state.n != n
            if replan:
                state = self._envs[env] = _Env(n)
            else:
                replan, one = self._observe(state, one, pinned)
            visited = one.visited[0].numpy()
            if state.visited is not None and (visited & ~state.visited).any():
                replan = True
                for r, beliefs in enumerate(state.beliefs):  # robots left out come back at a visit
                    if not beliefs:
                        beliefs.append(PLAN)
                        state.misses[r], state.fits[r] = 0, {}
            if replan:
                self._plan(state, one, pinned)
            for r, route in state.routes.items():
                goal[env, r] = next((j for j in route if not visited[j]), -1)
            state.expected = self._expected_actions(state, one, goal[env])
            state.before = None if state.view is None else state.view.positions[0]
            state.view, state.visited = one, visited.copy()
        return goal if egos is None else take_rows(goal, egos.view(-1, 1))[:, 0]

    def _velocity_view(self, state: _Env, view: TeamView) -> TeamView:
        """The view with every robot's own previous position (what each robot steers
        with; a robot node's view has only its own)."""
        prev = view.positions if state.view is None else state.view.positions
        return TeamView(
            view.positions, prev, view.capabilities, view.target_positions, view.requirements, view.visited, view.dynamics
        )

    def _expected_actions(self, state: _Env, view: TeamView, goal: torch.Tensor) -> dict[int, int]:
        rows = [r for r in range(state.n) if state.beliefs[r] and state.beliefs[r][0] == PLAN]
        if not rows:
            return {}
        v = self._velocity_view(state, view)
        goals = goal.view(1, -1).clamp(min=0)
        target = view.target_positions.gather(1, goals.unsqueeze(-1).expand(-1, -1, 2))
        actions = view.dynamics.steer(v.positions, v.prev_positions, target, goal.view(1, -1) >= 0)[0]
        return {r: int(actions[r]) for r in rows}

    def _observe(self, state: _Env, view: TeamView, pinned: set[int]) -> tuple[bool, TeamView]:
        """Check every robot's last move against each belief about it: (whether one that
        was planned for or predicted did otherwise, the view to plan from). A planned
        robot seen standing still where the plan moved it is believed to have moved (its
        pose came late; the next one tells)."""
        if state.view is None:
            return False, view
        last = state.view
        moved, late = self._actions_taken(state, last, view)
        moves = {r: state.expected[r] for r in late if r not in pinned and state.expected.get(r, 0) > 0}
        if moves:
            view = self._moved(state, view, moves)
        prev_view = TeamView(
            last.positions, last.positions if state.before is None else state.before.unsqueeze(0), last.capabilities,
            last.target_positions, last.requirements, last.visited, last.dynamics,
        )  # fmt: skip
        predicted: dict[str, torch.Tensor] = {}

        def fits(h: str, r: int) -> bool:
            if h not in predicted:
                predicted[h] = _model(h).act(prev_view)[0]
            return int(predicted[h][r]) == moved[r]

        departed = False
        for r in range(state.n):
            beliefs = state.beliefs[r]
            if not beliefs or r in pinned or moved[r] < 0:  # robots asked about run this planner
                continue
            if beliefs[0] != PLAN:  # predicted by a model: dropped at its first miss
                keep = [h for h in beliefs if fits(h, r)]
                departed |= not keep or keep[0] != beliefs[0]
                state.beliefs[r] = keep
                continue
            if state.expected.get(r, moved[r]) == moved[r]:
                state.misses[r], state.fits[r] = 0, {}
                continue
            # Not as planned: plan again (with where it heads); another policy only once
            # EVIDENCE moves in a row miss the plan and fit that policy (a planner whose
            # view differed for a tick is still a planner).
            departed = True
            state.misses[r] += 1
            for h in beliefs[1:]:
                state.fits[r][h] = state.fits[r].get(h, 0) + 1 if fits(h, r) else 0
            if state.misses[r] >= EVIDENCE:
                state.beliefs[r] = [h for h in beliefs[1:] if state.fits[r].get(h, 0) >= EVIDENCE]
        return departed, view

    @staticmethod
    def _moved(state: _Env, view: TeamView, moves: dict[int, int]) -> TeamView:
        """The view with robots `moves` (row -> action) one step on from their last
        positions by that action (integrated alone, as _actions_taken)."""
        last = state.view.positions[0]
        before = last if state.before is None else state.before
        rows = torch.tensor(sorted(moves))
        vel = torch.zeros(len(rows), 1, 2) if view.dynamics.name == "grid" else ((last[rows] - before[rows]) / DT).view(-1, 1, 2)
        acts = ACTIONS[torch.tensor([moves[int(r)] for r in rows])].view(-1, 1, 2)
        nxt, _ = view.dynamics.integrate(last[rows].view(-1, 1, 2), vel, acts)
        pos = view.positions.clone()
        pos[0, rows] = nxt[:, 0]
        return TeamView(pos, view.prev_positions, view.capabilities, view.target_positions, view.requirements, view.visited, view.dynamics)

    @staticmethod
    def _actions_taken(state: _Env, last: TeamView, view: TeamView) -> tuple[list[int], list[int]]:
        """The action each robot took from `last` to `view`: the one whose move (from its
        position and velocity then, integrated alone) lands where it is now; -1 where
        the views say nothing sure (see below). Also the robots seen standing still once."""
        pos = last.positions  # [1, N, 2]
        before = pos if state.before is None else state.before.unsqueeze(0)
        dyn = view.dynamics
        vel = torch.zeros_like(pos) if dyn.name == "grid" else (pos - before) / DT
        n, a = pos.shape[1], len(ACTIONS)
        nxt, _ = dyn.integrate(
            pos.unsqueeze(2).expand(-1, -1, a, -1).reshape(n * a, 1, 2),
            vel.unsqueeze(2).expand(-1, -1, a, -1).reshape(n * a, 1, 2),
            ACTIONS.view(1, 1, a, 2).expand(1, n, -1, -1).reshape(n * a, 1, 2),
        )
        gap = (nxt.view(n, a, 2) - view.positions[0].unsqueeze(1)).norm(dim=-1)  # [N, A]
        best, taken = gap.min(dim=-1)
        taken = taken.tolist()
        tol = 0.5 if dyn.name == "grid" else 0.01
        # No evidence: a move no action explains (a pose heard late, then one that
        # catches up), and standing still once (the same pose heard again while the new
        # one is late, or a refused move); standing still twice counts.
        late = []
        for r in range(n):
            still = taken[r] == 0 and bool((view.positions[0, r] == pos[0, r]).all())
            state.still[r] = state.still[r] + 1 if still else 0
            if float(best[r]) > tol or (still and state.still[r] < 2):
                taken[r] = -1
                if still:
                    late.append(r)
        return taken, late

    # ------------------------------------------------------------------ planning

    def _plan(self, state: _Env, view: TeamView, pinned: set[int]) -> None:
        start = time.perf_counter()
        for r in pinned:
            state.beliefs[r] = [PLAN, *MODELS]
        planners = [r for r in range(state.n) if state.beliefs[r] and state.beliefs[r][0] == PLAN]
        others = {r: state.beliefs[r][0] for r in range(state.n) if state.beliefs[r] and state.beliefs[r][0] != PLAN}
        penalty = self._heading_penalty(state, view, planners)
        left_to_others: set[int] = set()
        routes: dict[int, list[int]] = {}
        for _ in range(ROUNDS if (others and self.predict) else 1):
            routes = self._routes(state, view, planners, left_to_others, penalty)
            if not (others and self.predict):
                break
            taken = _simulate(view, state, routes, others)
            if taken == left_to_others:
                break
            left_to_others = taken
        state.routes = routes
        self.stats.plans += 1
        self.stats.plan_time_s += time.perf_counter() - start

    def _routes(self, state: _Env, view: TeamView, planners: list[int], skip: set[int], penalty) -> dict[int, list[int]]:
        if not planners or bool(view.visited.all()):
            return {r: [] for r in planners}
        inst = instance_of(view, 0, planners)
        if view.dynamics.name != "grid":
            inst = _timed(state, inst, view)
        keep = np.array([int(t) not in skip for t in inst.tasks], dtype=bool)
        if not keep.all():
            inst = _drop_tasks(inst, keep)
        first = None if penalty is None else penalty[np.ix_(inst.robots, inst.tasks)]
        result = search(inst, self.effort, self.latency_weight, first_penalty=first)
        self.stats.extra["work"] = self.stats.extra.get("work", 0) + result.work
        return {int(inst.robots[k]): [int(inst.tasks[t]) for t in r] for k, r in enumerate(result.routes)}

    def _heading_penalty(self, state: _Env, view: TeamView, planners: list[int]) -> np.ndarray | None:
        """[N, M]: HEADING_PENALTY for a first target that a robot was not heading for
        (its last move did not bring it one step closer), 0 where it was, where it did
        not move or where it has just completed a target. Grid worlds only (a continuous
        robot turns at the cost of its speed)."""
        if state.view is None or view.dynamics.name != "grid":
            return None
        before = state.view.positions
        d_then = view.dynamics.distances(before, view.target_positions)[0]
        d_now = view.distances()[0]
        moved = (view.positions[0] != before[0]).any(-1)  # [N]
        new = view.visited[0] & ~state.view.visited[0]
        arrived = (d_now[:, new] == 0).any(-1) if bool(new.any()) else torch.zeros_like(moved)  # its target is done
        heading = (d_then - d_now) >= 1.0 - 1e-6  # [N, M]
        pen = torch.where((moved & ~arrived).unsqueeze(-1) & ~heading, HEADING_PENALTY, 0.0)
        if not bool((pen > 0).any()):
            return None
        return pen.double().numpy()


def _timed(state: _Env, inst: Instance, view: TeamView) -> Instance:
    """The instance with travel times in ticks (travel_time) for distances: a continuous
    robot's time depends on its speed and its turns, not on length alone."""
    rows = torch.as_tensor(inst.robots, dtype=torch.long)
    pos = view.positions[0, rows]
    prev = pos if state.view is None else state.view.positions[0, rows]
    targets = view.target_positions[0]
    if state.between is None:  # the targets stay where they are for the episode
        state.between = leg_times(view.dynamics, targets[:0], targets[:0], targets)[1].double().numpy()
    t_start = ticks_to_reach_all(view.dynamics, pos, (pos - prev) / DT, targets[torch.as_tensor(inst.tasks)])
    d_rt = t_start.double().numpy()
    d_tt = state.between[np.ix_(inst.tasks, inst.tasks)]
    return Instance(inst.robots, inst.tasks, d_rt, d_tt, inst.eligible & np.isfinite(d_rt), inst.positions)


def _drop_tasks(inst: Instance, keep: np.ndarray) -> Instance:
    return Instance(inst.robots, inst.tasks[keep], inst.d_rt[:, keep], inst.d_tt[np.ix_(keep, keep)], inst.eligible[:, keep], inst.positions)


def _simulate(view: TeamView, state: _Env, routes: dict[int, list[int]], others: dict[int, str]) -> set[int]:
    """The targets robots of other policies complete when the planned robots follow
    `routes`: the world played forward from the view (each other robot by its predicted
    policy, the rest of the team standing still), until every target is visited or no
    robot moves."""
    world = World.from_view(view, max_steps=10**6)
    if state.view is not None and view.dynamics.name != "grid":
        world.velocities = (view.positions - state.view.positions) / DT
        world.prev_positions = state.view.positions.clone()
    models = {name: _model(name) for name in set(others.values())}
    n = view.capabilities.shape[1]
    m = view.target_positions.shape[1]
    if view.dynamics.name == "grid":  # every target reached along a path no longer than the grid's perimeter
        g = view.dynamics.grid
        horizon = 2 * (g.width + g.height) + 4 * m
    else:  # legs of at most the arena's diagonal, 15 ticks at full speed
        horizon = 30 * (m + 1)
    quiet = 0
    for _ in range(horizon):
        v = world.view()
        actions = torch.zeros((1, n), dtype=torch.long)
        if routes:
            visited = v.visited[0].tolist()
            goals = torch.full((1, n), -1, dtype=torch.long)
            for r, route in routes.items():
                goals[0, r] = next((j for j in route if not visited[j]), -1)
            rows = list(routes)
            actions[0, rows] = v.dynamics.steer(v.positions, v.prev_positions, *GoalPolicy._goal_positions(v, goals))[0, rows]
        for name, model in models.items():
            rows = [r for r, h in others.items() if h == name]
            actions[0, rows] = model.act(v)[0, rows]
        world.step(actions)
        quiet = quiet + 1 if not bool(actions.any()) else 0
        if bool(world.done.all()) or quiet >= 2:
            break
    by = world.visited_by[0].tolist()
    already = view.visited[0].tolist()
    return {j for j, r in enumerate(by) if r in others and not already[j]}
