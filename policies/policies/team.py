"""A team where each robot may run its own policy (the in-process twin of a mixed team)."""

from __future__ import annotations

import torch

from sim_node.world import TeamView

from .base import Policy, take_rows


class TeamPolicy(Policy):
    """Robot i acts by policies[i]; each distinct policy object runs once per tick."""

    name = "team"

    def __init__(self, policies: list[Policy]):
        self.policies = list(policies)
        self._groups: dict[int, tuple[Policy, list[int]]] = {}
        for i, p in enumerate(self.policies):
            self._groups.setdefault(id(p), (p, []))[1].append(i)
        for p, rows in self._groups.values():
            if hasattr(p, "members") and len(self._groups) > 1:
                p.members = list(rows)  # planners (CBBA, SGA, exact) plan for their own robots

    def reset(self) -> None:
        for p, _ in self._groups.values():
            p.reset()

    @property
    def stateless(self) -> bool:
        return all(p.stateless for p in self.policies)

    def act(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        if len(self._groups) == 1:
            return self.policies[0].act(view, egos)
        actions = torch.zeros(view.capabilities.shape, dtype=torch.long)
        for p, rows in self._groups.values():
            actions[:, rows] = p.act(view)[:, rows]
        return actions if egos is None else take_rows(actions, egos.view(-1, 1))[:, 0]
