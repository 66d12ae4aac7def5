"""Heuristics that pick a target, then steer to it with the world's one-step lookahead.

- greedy: the closest affordable (b_i >= a_j) unvisited target;
- affordance: the target of highest affordance (Algorithm 1), the paper's heuristic.
Both re-decide every tick, so they follow the world as targets get visited.
"""

from __future__ import annotations

from abc import abstractmethod

import torch

from sim_node.world import TeamView

from .affordance import DELTA, RHO
from .base import Policy, take_rows, team_affordance
from .options import AFFORDANCE_OPTIONS


class GoalPolicy(Policy):
    """A policy defined by its choice of goal target; steering comes from the world."""

    @abstractmethod
    def goals(self, view: TeamView) -> torch.Tensor:
        """Target index per robot [B, N], -1 where the robot has nothing to do."""

    def goal_rows(self, view: TeamView, egos: torch.Tensor) -> torch.Tensor:
        """The goal of robot egos[b] in environment b, [B, 1]; override to choose it
        without the whole team's."""
        return take_rows(self.goals(view), egos.view(-1, 1))

    def act(self, view: TeamView) -> torch.Tensor:
        return view.dynamics.steer(view.positions, view.prev_positions, *self._goal_positions(view, self.goals(view)))

    def act_one(self, view: TeamView, ego: int) -> int:
        return int(self.act_rows(view, torch.tensor([ego]))[0])

    def act_rows(self, view: TeamView, egos: torch.Tensor) -> torch.Tensor:
        rows = egos.view(-1, 1)
        goal_pos, has_goal = self._goal_positions(view, self.goal_rows(view, egos))
        return view.dynamics.steer(take_rows(view.positions, rows), take_rows(view.prev_positions, rows), goal_pos, has_goal)[:, 0]

    @staticmethod
    def _goal_positions(view: TeamView, goal: torch.Tensor):
        idx = goal.clamp(min=0).unsqueeze(-1).expand(-1, -1, 2)
        return view.target_positions.gather(1, idx), goal >= 0


class Greedy(GoalPolicy):
    name = "greedy"

    def goals(self, view: TeamView, rows: torch.Tensor | None = None) -> torch.Tensor:
        caps, dist = view.capabilities, view.distances()
        if rows is not None:
            caps, dist = take_rows(caps, rows), take_rows(dist, rows)
        valid = (caps.unsqueeze(-1) >= view.requirements.unsqueeze(1)) & ~view.visited.unsqueeze(1)
        dist = torch.where(valid, dist, torch.inf)
        best = dist.argmin(dim=-1)
        return torch.where(valid.any(-1), best, -1)

    def goal_rows(self, view: TeamView, egos: torch.Tensor) -> torch.Tensor:
        return self.goals(view, egos.view(-1, 1))

    def batch_key(self):
        return (Greedy,)


class AffordanceHeuristic(GoalPolicy):
    name = "affordance"
    options = AFFORDANCE_OPTIONS

    def __init__(self, rho: float = RHO, delta: float = DELTA, euclidean: bool = False):
        self.rho, self.delta, self.euclidean = float(rho), float(delta), bool(euclidean)

    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        aff = team_affordance(view, self.rho, self.delta, self.euclidean, egos)
        best = aff.argmax(dim=-1)  # first index on ties
        best_value = aff.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        return torch.where(best_value > 0, best, -1)

    def goal_rows(self, view: TeamView, egos: torch.Tensor) -> torch.Tensor:
        return self.goals(view, egos.view(-1))

    def batch_key(self):
        return (AffordanceHeuristic, self.rho, self.delta, self.euclidean)
