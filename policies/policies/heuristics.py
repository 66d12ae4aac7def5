"""Heuristics that pick a target, then steer to it with the world's one-step lookahead.

- greedy: the closest affordable (b_i >= a_j) unvisited target;
- affordance: the target of highest affordance (Algorithm 1), the paper's heuristic.
Where targets share a position, a robot never chooses one it cannot complete there (the
visit rule would look at a lower-index one: rewards.completable).
Both re-decide every tick, so they follow the world as targets get visited.
"""

from __future__ import annotations

from abc import abstractmethod

import torch

from sim_node.rewards import completable, shares_positions
from sim_node.world import TeamView

from .affordance import DELTA, RHO
from .base import Policy, adapt_rows, guard, take_rows, team_affordance
from .options import AFFORDANCE_OPTIONS


def view_shares_positions(view: TeamView) -> bool:
    """Whether two targets of the view share a position (once per view)."""
    cached = view.__dict__.get("_shares_positions")
    if cached is None:
        cached = view.__dict__["_shares_positions"] = shares_positions(view.target_positions)
    return cached


def can_complete(view: TeamView, caps: torch.Tensor) -> torch.Tensor:
    """[B, K, M]: which targets robots of capabilities caps [B, K] can complete (the visit
    rule's rewards.completable; b_i >= a_j where no two targets share a position)."""
    if not view_shares_positions(view):
        return caps.unsqueeze(-1) >= view.requirements.unsqueeze(1)
    return completable(caps, view.requirements, view.target_positions)


class GoalPolicy(Policy):
    """A policy defined by its choice of goal target; steering comes from the world."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        adapt_rows(cls, "goals")
        guard(cls, "goals")

    @abstractmethod
    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        """Target index per robot [B, N] (with `egos` [B]: robot egos[b]'s, [B]), -1 where
        the robot has nothing to do."""

    def act(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        goal = self.goals(view, egos)
        if egos is None:
            return view.dynamics.steer(view.positions, view.prev_positions, *self._goal_positions(view, goal))
        rows = egos.view(-1, 1)
        goal_pos, has_goal = self._goal_positions(view, goal.view(-1, 1))
        return view.dynamics.steer(take_rows(view.positions, rows), take_rows(view.prev_positions, rows), goal_pos, has_goal)[:, 0]

    @staticmethod
    def _goal_positions(view: TeamView, goal: torch.Tensor):
        idx = goal.clamp(min=0).unsqueeze(-1).expand(-1, -1, 2)
        return view.target_positions.gather(1, idx), goal >= 0


class Greedy(GoalPolicy):
    name = "greedy"
    stateless = True

    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        caps, dist = view.capabilities, view.distances()
        if egos is not None:
            rows = egos.view(-1, 1)
            caps, dist = take_rows(caps, rows), take_rows(dist, rows)
        valid = can_complete(view, caps) & ~view.visited.unsqueeze(1)
        dist = torch.where(valid, dist, torch.inf)
        best = dist.argmin(dim=-1)
        goal = torch.where(valid.any(-1), best, -1)
        return goal if egos is None else goal[:, 0]


class AffordanceHeuristic(GoalPolicy):
    name = "affordance"
    options = AFFORDANCE_OPTIONS
    stateless = True

    def __init__(self, rho: float = RHO, delta: float = DELTA, euclidean: bool = False):
        self.rho, self.delta, self.euclidean = float(rho), float(delta), bool(euclidean)

    def goals(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        aff = team_affordance(view, self.rho, self.delta, self.euclidean, egos)
        if view_shares_positions(view):  # a target it would never complete is no goal
            if egos is None:
                aff = torch.where(can_complete(view, view.capabilities), aff, 0.0)
            else:
                aff = torch.where(can_complete(view, take_rows(view.capabilities, egos.view(-1, 1)))[:, 0], aff, 0.0)
        best = aff.argmax(dim=-1)  # first index on ties
        best_value = aff.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        return torch.where(best_value > 0, best, -1)
