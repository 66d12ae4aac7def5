"""A fixed-size policy given a team of another size: each robot shows its policy a window
of the world of the size it was made for.

The window of robot i holds i itself, its nearest teammates and its nearest unvisited
targets (visited ones after them), in their team and target order, as many as the
policy takes. Where the world has fewer, the window is filled with phantoms that change
nothing a robot could do: teammates at the ego's own place with capability 0 (below every
requirement, so Algorithm 1 passes them over) and targets at the ego's place that are
visited already. The policy then decides for robot i from its window alone (its action
is a direction of motion, the same in the window as in the world).

This is how the paper network, whose flat observation has one width, is played at the
other sizes of the generalization study (docs/generalization.md); at its own size the
window is the whole world and its actions are those of the policy itself.
"""

from __future__ import annotations

import torch

from sim_node.world import TeamView

from .base import Policy


def windows(view: TeamView, robots: int, targets: int) -> TeamView:
    """Every robot's window [B*N, robots, ...] (ego first, then its teammates), batch row
    b * N + i for robot i of environment b."""
    b, n = view.capabilities.shape
    m = view.requirements.shape[1]
    dev = view.positions.device
    ego = torch.arange(n, device=dev)
    # teammates by distance from the ego (the ego itself last: it is placed first below)
    gap = (view.positions.unsqueeze(2) - view.positions.unsqueeze(1)).norm(dim=-1)  # [B, N, N]
    gap = gap.masked_fill(torch.eye(n, dtype=torch.bool, device=dev), torch.inf)
    keep_mates = min(robots - 1, n - 1)
    mates = gap.topk(keep_mates, dim=-1, largest=False).indices.sort(-1).values  # [B, N, k], team order
    rows = torch.cat([ego.view(1, n, 1).expand(b, n, 1), mates], -1)  # [B, N, k + 1]
    # targets: unvisited by distance, then visited ones
    dist = view.distances()
    key = dist + view.visited.unsqueeze(1).to(dist.dtype) * 1e6
    keep_targets = min(targets, m)
    picked = key.topk(keep_targets, dim=-1, largest=False).indices.sort(-1).values  # [B, N, t]

    def robots_of(t: torch.Tensor) -> torch.Tensor:  # [B, N, ...] -> [B*N, k + 1, ...]
        idx = rows.view(b, n * rows.shape[-1], *([1] * (t.dim() - 2))).expand(b, n * rows.shape[-1], *t.shape[2:])
        return t.gather(1, idx).view(b * n, rows.shape[-1], *t.shape[2:])

    def targets_of(t: torch.Tensor) -> torch.Tensor:  # [B, M, ...] -> [B*N, t, ...]
        idx = picked.view(b, n * keep_targets, *([1] * (t.dim() - 2))).expand(b, n * keep_targets, *t.shape[2:])
        return t.gather(1, idx).view(b * n, keep_targets, *t.shape[2:])

    pos, prev, cap = robots_of(view.positions), robots_of(view.prev_positions), robots_of(view.capabilities)
    tpos, req, vis = targets_of(view.target_positions), targets_of(view.requirements), targets_of(view.visited)
    here, before = pos[:, :1], prev[:, :1]
    if robots > pos.shape[1]:  # phantom teammates at the ego's place, able to do nothing
        extra = robots - pos.shape[1]
        pos = torch.cat([pos, here.expand(-1, extra, -1)], 1)
        prev = torch.cat([prev, before.expand(-1, extra, -1)], 1)
        cap = torch.cat([cap, cap.new_zeros(b * n, extra)], 1)
    if targets > tpos.shape[1]:  # phantom targets at the ego's place, visited already
        extra = targets - tpos.shape[1]
        tpos = torch.cat([tpos, here.expand(-1, extra, -1)], 1)
        req = torch.cat([req, req.new_ones(b * n, extra)], 1)
        vis = torch.cat([vis, vis.new_ones(b * n, extra)], 1)
    return TeamView(pos, prev, cap, tpos, req, vis, view.dynamics)


class Windowed(Policy):
    """`inner` (made for `robots` x `targets`) playing a team of any size (module docstring)."""

    name = "windowed"

    def __init__(self, inner: Policy, robots: int, targets: int):
        self.inner, self.robots, self.targets = inner, int(robots), int(targets)
        self.worlds = inner.worlds
        self.stateless = inner.stateless

    def reset(self) -> None:
        self.inner.reset()

    def act(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        b, n = view.capabilities.shape
        sub = windows(view, self.robots, self.targets)
        actions = self.inner.act(sub, torch.zeros(b * n, dtype=torch.long)).view(b, n)
        return actions if egos is None else actions.gather(1, egos.view(-1, 1))[:, 0]
