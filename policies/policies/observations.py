"""Observations for the MAPPO actor and critic: one builder for training, evaluation and
the robot node, all from a TeamView.

Appendix D's baseline observation holds agent positions, target positions, agent
capabilities, target requirements, ego attributes and target visited status; the
affordance-augmented one adds the ego's affordance vector (Algorithm 1). We lay them out
as entities so that one attention network takes any number of robots and targets:

- ego     [B, N, 5]:          x, y, vx, vy (last displacement / dt), b_i
- targets [B, N, M, 6 (+1)]:  dx, dy, distance (from the ego), a_j, b_i, visited
                              (+ alpha_ij, the ego's affordance, in the affordance layout)
- mates   [B, N, N-1, 4]:     dx, dy, distance, b_m of every teammate, in team order

Positions are relative to the ego except the ego's own. The ego capability is repeated
on each target so the entity encoder can compare b_i with a_j; nothing else is derived.
The critic (training only) sees the global state: the same entities plus the episode's
elapsed fraction (ego) and, per target, the distance of the nearest *other* robot able to
complete it and the fraction of robots able to.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sim_node.dynamics import DT
from sim_node.world import TeamView

from .affordance import DELTA, RHO
from .base import take_rows, team_affordance

LAYOUTS = ("baseline", "affordance")
EGO_FEATURES = 5
MATE_FEATURES = 4
CRITIC_EGO_EXTRA = 1
CRITIC_TARGET_EXTRA = 2


def target_features(layout: str) -> int:
    return 6 + (layout == "affordance")


@dataclass
class Observation:
    ego: torch.Tensor  # [B, N, Fe]
    targets: torch.Tensor  # [B, N, M, Ft]
    mates: torch.Tensor  # [B, N, N-1, Fm]

    def flat(self) -> Observation:
        """Robots as batch rows: [B*N, ...], for the networks."""
        b, n = self.ego.shape[:2]
        return Observation(
            self.ego.reshape(b * n, -1),
            self.targets.reshape(b * n, *self.targets.shape[2:]),
            self.mates.reshape(b * n, *self.mates.shape[2:]),
        )

    def index(self, rows) -> Observation:
        return Observation(self.ego[rows], self.targets[rows], self.mates[rows])


def _others(n: int) -> torch.Tensor:
    """[N, N-1]: for each ego, its teammates' indices in team order."""
    k = torch.arange(n - 1).unsqueeze(0)
    return k + (k >= torch.arange(n).unsqueeze(1)).long()  # skip the ego (no masking: compiles)


def observe(view: TeamView, layout: str, rho: float = RHO, delta: float = DELTA, egos: torch.Tensor | None = None) -> Observation:
    """The actor's observation of every robot of the view ([B, N, ...]), or with `egos` [B]
    of robot egos[b] of environment b only ([B, 1, ...], the same numbers as its row: what
    a robot node needs, and a container for its robots' views stacked)."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown observation layout {layout!r}; known: {', '.join(LAYOUTS)}")
    n_all = view.positions.shape[1]
    if egos is not None:
        rows, mate_rows = egos.view(-1, 1), _others(n_all)[egos]  # [B, 1], [B, N-1]

        def pick(t):  # [B, N, ...] -> [B, 1, ...]
            return take_rows(t, rows)

        def pick_mates(t):  # [B, N, ...] -> [B, 1, N-1, ...]
            return take_rows(t, mate_rows).unsqueeze(1)
    else:
        others = _others(n_all)  # [N, N-1]

        def pick(t):
            return t

        def pick_mates(t):
            return t[:, others]
    pos, cap = pick(view.positions), pick(view.capabilities)
    b, n, _ = pos.shape
    m = view.target_positions.shape[1]
    vel = (pos - pick(view.prev_positions)) / DT
    me = torch.cat([pos, vel, cap.unsqueeze(-1)], dim=-1)

    rel = view.target_positions.unsqueeze(1) - pos.unsqueeze(2)  # [B, N, M, 2]
    # (a robot's own rows only: the world's distances are row by row, the same numbers)
    dist = (view.distances() if egos is None else view.dynamics.distances(pos, view.target_positions)).unsqueeze(-1)
    req = view.requirements.view(b, 1, m, 1).expand(b, n, m, 1)
    capm = cap.view(b, n, 1, 1).expand(b, n, m, 1)
    vis = view.visited.view(b, 1, m, 1).expand(b, n, m, 1).to(pos.dtype)
    parts = [rel, dist, req, capm, vis]
    if layout == "affordance":
        aff = team_affordance(view, rho, delta, egos=egos)
        parts.append((aff if egos is None else aff.unsqueeze(1)).unsqueeze(-1))
    targets = torch.cat(parts, dim=-1)

    mrel = pick_mates(view.positions) - pos.unsqueeze(2)  # [B, N, N-1, 2]
    mates = torch.cat([mrel, mrel.norm(dim=-1, keepdim=True), pick_mates(view.capabilities).unsqueeze(-1)], dim=-1)
    return Observation(me, targets, mates)


def critic_target_extra(derived: bool) -> int:
    return CRITIC_TARGET_EXTRA if derived else 0


def critic_state(view: TeamView, obs: Observation, elapsed: torch.Tensor, derived: bool = True) -> Observation:
    """The critic's global state: the actor's entities plus global extras.

    elapsed [B]: fraction of max_steps played (the value depends on the time left).
    derived False leaves out the two derived target features (the ablation)."""
    b, n = view.capabilities.shape
    ego = torch.cat([obs.ego, elapsed.view(b, 1, 1).expand(b, n, 1).to(obs.ego.dtype)], dim=-1)
    if not derived:
        return Observation(ego, obs.targets, obs.mates)
    able = view.capabilities.unsqueeze(-1) >= view.requirements.unsqueeze(1)  # [B, N, M]
    dist = view.distances()
    dist = torch.where(able, dist, torch.full_like(dist, 4.0))
    others = _others(n)
    nearest_other = dist[:, others].min(dim=2).values if n > 1 else torch.full_like(dist, 4.0)  # [B, N, M]
    frac_able = able.float().mean(1, keepdim=True).expand_as(dist)
    targets = torch.cat([obs.targets, nearest_other.unsqueeze(-1), frac_able.unsqueeze(-1)], dim=-1)
    return Observation(ego, targets, obs.mates)
