"""The Policy interface every decision rule implements (heuristics, MAPPO actor, CBBA).

A policy maps a TeamView (batched [B, N, ...] tensors of what the robots know) to one
discrete action per robot, [B, N] long. The in-process rollout calls it once per tick for
the whole team; a robot node builds a batch-1 view from its topics and keeps its own row.
Policies hold no ROS and may keep state between ticks (reset() starts an episode).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import torch

from sim_node.world import TeamView

from .affordance import DELTA, RHO, affordance


class Policy(ABC):
    name: ClassVar[str]

    def reset(self) -> None:
        """Forget per-episode state; called before the first tick of an episode."""

    @abstractmethod
    def act(self, view: TeamView) -> torch.Tensor:
        """One action index (see sim_node.world.ACTIONS) per robot: [B, N] long."""


def team_affordance(view: TeamView, rho: float = RHO, delta: float = DELTA, euclidean: bool = False) -> torch.Tensor:
    """Algorithm 1 for every robot of the view, computed once per view and (rho, delta).

    Distances are the world's (path lengths on a grid; `euclidean` forces straight-line
    ones, the paper's literal reading). rho is in continuous-arena units; a grid world
    scales it by its rho_scale (cells per arena unit)."""
    cache = view.__dict__.setdefault("_affordance_cache", {})
    key = (float(rho), float(delta), bool(euclidean))
    if key not in cache:
        rho = rho * getattr(view.dynamics, "rho_scale", 1.0)
        cache[key] = affordance(
            view.positions,
            view.capabilities,
            view.target_positions,
            view.requirements,
            view.visited,
            rho=rho,
            delta=delta,
            distances=None if euclidean else view.distances(),
        )
    return cache[key]
