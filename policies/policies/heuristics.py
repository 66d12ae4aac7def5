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
from .base import Policy, team_affordance
from .options import AFFORDANCE_OPTIONS


class GoalPolicy(Policy):
    """A policy defined by its choice of goal target; steering comes from the world."""

    @abstractmethod
    def goals(self, view: TeamView) -> torch.Tensor:
        """Target index per robot [B, N], -1 where the robot has nothing to do."""

    def goal_of(self, view: TeamView, ego: int) -> torch.Tensor:
        """Robot `ego`'s goal [B, 1]; override to choose it without the whole team's."""
        return self.goals(view)[:, ego : ego + 1]

    def act(self, view: TeamView) -> torch.Tensor:
        return self._steer(view, self.goals(view), slice(None))

    def act_one(self, view: TeamView, ego: int) -> int:
        return int(self._steer(view, self.goal_of(view, ego), slice(ego, ego + 1))[0, 0])

    @staticmethod
    def _steer(view: TeamView, goal: torch.Tensor, rows: slice) -> torch.Tensor:
        has_goal = goal >= 0
        idx = goal.clamp(min=0).unsqueeze(-1).expand(-1, -1, 2)
        goal_pos = view.target_positions.gather(1, idx)
        return view.dynamics.steer(view.positions[:, rows], view.prev_positions[:, rows], goal_pos, has_goal)


class Greedy(GoalPolicy):
    name = "greedy"

    def goals(self, view: TeamView, rows: slice = slice(None)) -> torch.Tensor:
        valid = (view.capabilities[:, rows].unsqueeze(-1) >= view.requirements.unsqueeze(1)) & ~view.visited.unsqueeze(1)
        dist = torch.where(valid, view.distances()[:, rows], torch.inf)
        best = dist.argmin(dim=-1)
        return torch.where(valid.any(-1), best, -1)

    def goal_of(self, view: TeamView, ego: int) -> torch.Tensor:
        return self.goals(view, slice(ego, ego + 1))


class AffordanceHeuristic(GoalPolicy):
    name = "affordance"
    options = AFFORDANCE_OPTIONS

    def __init__(self, rho: float = RHO, delta: float = DELTA, euclidean: bool = False):
        self.rho, self.delta, self.euclidean = float(rho), float(delta), bool(euclidean)

    def goals(self, view: TeamView, ego: int | None = None) -> torch.Tensor:
        aff = team_affordance(view, self.rho, self.delta, self.euclidean, ego)
        best = aff.argmax(dim=-1)  # first index on ties
        best_value = aff.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        return torch.where(best_value > 0, best, -1)

    def goal_of(self, view: TeamView, ego: int) -> torch.Tensor:
        return self.goals(view, ego)
