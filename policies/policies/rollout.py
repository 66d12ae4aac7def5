"""rollout: the affordance heuristic improved by simulating the world forward, without a
word between robots (multiagent rollout, after Bertsekas).

Each tick, robot by robot in team order, a robot's target is the one, among the K it
affords most and the heuristic's own choice, after which the world simulated from now
(this robot heading for that target until someone visits it, the robots before it for
theirs, everyone then and the rest following the heuristic) completes every target
soonest (ties: the earlier mean visit). The simulation is the world itself (the same
dynamics, visit rule and steering), started from the view's positions and velocities.
Every robot computes the whole team's choices from what it sees and follows its own, so
robots that see the same thing choose alike (the choices are a function of the view);
none remembers anything between ticks.

Unlike a planner's plan, which an actor cannot see, it is a deterministic function of
what every robot observes, so an actor that observes the same can learn it (a teacher).
"""

from __future__ import annotations

import torch

from sim_node.dynamics import DT
from sim_node.world import TeamView, World

from .base import team_affordance
from .heuristics import AffordanceHeuristic, GoalPolicy
from .options import ROLLOUT_OPTIONS


class RolloutPolicy(GoalPolicy):
    name = "rollout"
    options = ROLLOUT_OPTIONS
    stateless = True
    worlds = ("continuous", "mpe")  # a grid world's simulation would need its map in the view

    def __init__(self, candidates: int = 4, horizon: int = 120):
        self.candidates, self.horizon = int(candidates), int(horizon)
        self.base = AffordanceHeuristic()

    def finish_times(self, view: TeamView, commit: torch.Tensor) -> torch.Tensor:
        """Ticks from now until every target is visited (2 x horizon if not within the
        horizon), plus 1/100 of the mean visit tick, for each environment of `view` with
        robots committed to targets `commit` [B, N] (-1: the heuristic's choice)."""
        world = World(
            view.positions.clone(), view.capabilities, view.target_positions, view.requirements,
            max_steps=self.horizon, dynamics=view.dynamics,
        )  # fmt: skip
        world.velocities = (view.positions - view.prev_positions) / DT
        world.prev_positions = view.prev_positions.clone()
        world.visited = view.visited.clone()
        world.done = world.visited.all(-1)
        visits = torch.zeros(world.batch)
        while not bool(world.done.all()):
            now = world.view()
            goal = self.base.goals(now)
            held = (commit >= 0) & ~now.visited.gather(1, commit.clamp(min=0))
            goal = torch.where(held, commit, goal)
            before = world.visited.sum(-1)
            world.step(self._steer(now, goal))
            visits += (world.visited.sum(-1) - before).float() * world.t.float()
        finish = torch.where(world.visited.all(-1), world.t.float(), 2.0 * self.horizon)
        return finish + 0.01 * visits / view.requirements.shape[1]

    @staticmethod
    def _steer(view: TeamView, goal: torch.Tensor) -> torch.Tensor:
        at = view.target_positions.gather(1, goal.clamp(min=0).unsqueeze(-1).expand(-1, -1, 2))
        return view.dynamics.steer(view.positions, view.prev_positions, at, goal >= 0)

    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        b, n = view.capabilities.shape
        base = self.base.goals(view)
        aff = team_affordance(view, self.base.rho, self.base.delta)  # [B, N, M]
        k = min(self.candidates, aff.shape[-1])
        chosen = base.clone()
        commit = torch.full((b, n), -1, dtype=torch.long)
        for i in range(n):
            top = aff[:, i].topk(k, dim=-1) if k else None
            cand = base[:, i : i + 1] if top is None else torch.cat([base[:, i : i + 1], top.indices], 1)
            able = cand >= 0
            if top is not None:
                able[:, 1:] &= top.values > 0
            c = cand.shape[1]
            if c == 1 or not bool(able[:, 1:].any()):
                commit[:, i] = base[:, i]
                continue
            tried = TeamView(
                *(t.repeat_interleave(c, 0) for t in (
                    view.positions, view.prev_positions, view.capabilities,
                    view.target_positions, view.requirements, view.visited,
                )),
                view.dynamics,
            )  # fmt: skip
            trial = commit.repeat_interleave(c, 0)
            trial[:, i] = cand.reshape(-1)
            score = torch.where(able, self.finish_times(tried, trial).view(b, c), torch.inf)
            pick = cand.gather(1, score.argmin(-1, keepdim=True))[:, 0]
            commit[:, i] = torch.where(able.any(-1), pick, base[:, i])
            chosen[:, i] = commit[:, i]
        return chosen if egos is None else chosen.gather(1, egos.view(-1, 1))[:, 0]
