"""StickyAffordance: the paper's affordance heuristic with a memory. Each robot heads for
its target of highest affordance, as the heuristic does, but keeps the goal it has until
that goal is taken or another target's affordance exceeds the goal's by a factor
`margin`, which stops robots from switching back and forth between two targets of
nearly the same affordance.

Run it as any policy, by its module and class name:

    policy: my_policies.sticky:StickyAffordance      # a team YAML (this folder on the path)
    afford solve SCENARIO --planner my_policies.sticky:StickyAffordance --option margin=2
    afford policy robot_0 my_policies.sticky:StickyAffordance
"""

from __future__ import annotations

import torch

from policies import GoalPolicy, Option, team_affordance
from policies.options import DELTA_OPTION, RHO_OPTION


def _at_least_one(value: float) -> str | None:
    return None if value >= 1.0 else "must be >= 1 (1: switch to any better target)"


class StickyAffordance(GoalPolicy):
    name = "sticky_affordance"
    # Settings, declared once: team YAML keys, ROS parameters, --option flags and checks.
    options = (
        RHO_OPTION,
        DELTA_OPTION,
        Option("margin", float, 1.5, "switch goals only for a target this many times more afforded", live=True,
               check=_at_least_one),
    )

    def __init__(self, rho: float = RHO_OPTION.default, delta: float = DELTA_OPTION.default, margin: float = 1.5):
        self.rho, self.delta, self.margin = rho, delta, margin
        self.reset()

    def reset(self) -> None:
        self._goal: torch.Tensor | None = None  # [B, N] goal per robot, -1: none

    def goals(self, view, egos: torch.Tensor | None = None) -> torch.Tensor:
        """Each robot's goal [B, N]; with egos [B] (a robot node asks for its own row), robot
        egos[b]'s of environment b, [B]. It remembers every robot's goal, so it decides for
        the whole team and hands back the rows asked for."""
        aff = team_affordance(view, self.rho, self.delta)  # [B, N, M]; 0 where visited or unaffordable
        best = aff.argmax(dim=-1)
        best_value = aff.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        if self._goal is None or self._goal.shape != best.shape:  # a new episode or another team size
            self._goal = torch.full_like(best, -1)
        current = self._goal.clamp(min=0)
        current_value = aff.gather(-1, current.unsqueeze(-1)).squeeze(-1)
        keep = (self._goal >= 0) & (current_value > 0) & (best_value <= self.margin * current_value)
        self._goal = torch.where(keep, self._goal, torch.where(best_value > 0, best, -1))
        return self._goal if egos is None else self._goal.gather(1, egos.view(-1, 1))[:, 0]
