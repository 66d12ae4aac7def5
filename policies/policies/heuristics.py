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
from .options import DELTA_OPTION, EUCLIDEAN_OPTION, RHO_OPTION


class GoalPolicy(Policy):
    """A policy defined by its choice of goal target; steering comes from the world."""

    @abstractmethod
    def goals(self, view: TeamView) -> torch.Tensor:
        """Target index per robot [B, N], -1 where the robot has nothing to do."""

    def act(self, view: TeamView) -> torch.Tensor:
        goal = self.goals(view)
        has_goal = goal >= 0
        idx = goal.clamp(min=0).unsqueeze(-1).expand(-1, -1, 2)
        goal_pos = view.target_positions.gather(1, idx)
        return view.dynamics.steer(view.positions, view.prev_positions, goal_pos, has_goal)


class Greedy(GoalPolicy):
    name = "greedy"

    def goals(self, view: TeamView) -> torch.Tensor:
        valid = (view.capabilities.unsqueeze(-1) >= view.requirements.unsqueeze(1)) & ~view.visited.unsqueeze(1)
        dist = torch.where(valid, view.distances(), torch.inf)
        best = dist.argmin(dim=-1)
        return torch.where(valid.any(-1), best, -1)


class AffordanceHeuristic(GoalPolicy):
    name = "affordance"
    options = (RHO_OPTION, DELTA_OPTION, EUCLIDEAN_OPTION)

    def __init__(self, rho: float = RHO, delta: float = DELTA, euclidean: bool = False):
        self.rho, self.delta, self.euclidean = float(rho), float(delta), bool(euclidean)

    def goals(self, view: TeamView) -> torch.Tensor:
        aff = team_affordance(view, self.rho, self.delta, self.euclidean)
        best = aff.argmax(dim=-1)  # first index on ties
        best_value = aff.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        return torch.where(best_value > 0, best, -1)
