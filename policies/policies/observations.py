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

The paper's own observation (`observe_paper`, for the `paper` network) is one flat vector
per robot at a fixed team size, in the paper's list order: agent positions (the
teammates', relative to the ego, as MPE's simple_spread gives them), target positions
(relative to the ego), agent capabilities (the teammates'), target requirements, the
ego's attributes (x, y, vx, vy, b_i), target visited status (+ the ego's affordance
vector). No distance and no per-target pairing of b_i with a_j: the network must learn
which requirement goes with which offset. Its critic adds the teammates' velocities and
the elapsed fraction.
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

    @staticmethod
    def cat(items: list[Observation]) -> Observation:
        return Observation(*(torch.cat([getattr(o, f) for o in items]) for f in ("ego", "targets", "mates")))


@dataclass
class FlatObservation:
    """The paper network's input: one vector per robot, [B, N, F] (observe_paper)."""

    x: torch.Tensor

    def flat(self) -> FlatObservation:
        return FlatObservation(self.x.reshape(-1, self.x.shape[-1]))

    def index(self, rows) -> FlatObservation:
        return FlatObservation(self.x[rows])

    @staticmethod
    def cat(items: list[FlatObservation]) -> FlatObservation:
        return FlatObservation(torch.cat([o.x for o in items]))


@dataclass(frozen=True)
class PaperLayout:
    """Where each part sits in observe_paper's vector for a team of `robots` x `targets`."""

    robots: int
    targets: int
    affordance: bool

    @property
    def mates(self) -> int:
        return self.robots - 1

    @property
    def mate_positions(self) -> slice:
        return slice(0, 2 * self.mates)

    @property
    def mate_capabilities(self) -> slice:
        start = 2 * self.mates + 2 * self.targets
        return slice(start, start + self.mates)

    @property
    def ego(self) -> slice:
        start = 3 * self.mates + 3 * self.targets
        return slice(start, start + EGO_FEATURES)

    @property
    def features(self) -> int:
        return 3 * self.mates + (5 if self.affordance else 4) * self.targets + EGO_FEATURES

    @property
    def critic_features(self) -> int:
        return self.features + 2 * self.mates + CRITIC_EGO_EXTRA



def _others(n: int) -> torch.Tensor:
    """[N, N-1]: for each ego, its teammates' indices in team order."""
    k = torch.arange(n - 1).unsqueeze(0)
    return k + (k >= torch.arange(n).unsqueeze(1)).long()  # skip the ego (no masking: compiles)


def _pickers(view: TeamView, egos: torch.Tensor | None):
    """(pick, pick_mates): [B, N, ...] -> the egos' rows [B, K, ...] and their teammates'
    rows in team order [B, K, N-1, ...] (K: N, or 1 with egos [B]: one ego per environment)."""
    others = _others(view.positions.shape[1])  # [N, N-1]
    if egos is None:
        return (lambda t: t), (lambda t: t[:, others])
    rows, mate_rows = egos.view(-1, 1), others[egos]  # [B, 1], [B, N-1]
    return (lambda t: take_rows(t, rows)), (lambda t: take_rows(t, mate_rows).unsqueeze(1))


def observe(view: TeamView, layout: str, rho: float = RHO, delta: float = DELTA, egos: torch.Tensor | None = None) -> Observation:
    """The actor's observation of every robot of the view ([B, N, ...]), or with `egos` [B]
    of robot egos[b] of environment b only ([B, 1, ...], the same numbers as its row: what
    a robot node needs, and a container for its robots' views stacked)."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown observation layout {layout!r}; known: {', '.join(LAYOUTS)}")
    pick, pick_mates = _pickers(view, egos)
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


def observe_paper(
    view: TeamView, layout: str, rho: float = RHO, delta: float = DELTA, egos: torch.Tensor | None = None
) -> FlatObservation:
    """The paper's flat observation (module docstring; PaperLayout says where each part
    sits) of every robot [B, N, F], or with `egos` as in observe()."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown observation layout {layout!r}; known: {', '.join(LAYOUTS)}")
    pick, pick_mates = _pickers(view, egos)
    pos, cap = pick(view.positions), pick(view.capabilities)
    b, n, _ = pos.shape
    m = view.target_positions.shape[1]
    vel = (pos - pick(view.prev_positions)) / DT
    parts = [
        (pick_mates(view.positions) - pos.unsqueeze(2)).flatten(2),  # agent positions [B, n, 2(N-1)]
        (view.target_positions.unsqueeze(1) - pos.unsqueeze(2)).flatten(2),  # target positions [B, n, 2M]
        pick_mates(view.capabilities),  # agent capabilities [B, n, N-1]
        view.requirements.unsqueeze(1).expand(b, n, m),  # target requirements
        torch.cat([pos, vel, cap.unsqueeze(-1)], dim=-1),  # ego attributes
        view.visited.unsqueeze(1).expand(b, n, m).to(pos.dtype),  # visited status
    ]
    if layout == "affordance":
        aff = team_affordance(view, rho, delta, egos=egos)
        parts.append(aff if egos is None else aff.unsqueeze(1))
    return FlatObservation(torch.cat(parts, dim=-1))


def paper_state(view: TeamView, obs: FlatObservation, elapsed: torch.Tensor) -> FlatObservation:
    """The paper network's critic input: the actor's vector plus what the actor does not
    see, the teammates' velocities, and the elapsed fraction of the episode."""
    b, n = view.capabilities.shape
    others = _others(n)
    mate_vel = ((view.positions - view.prev_positions)[:, others] / DT).flatten(2)  # [B, N, 2(N-1)]
    time = elapsed.view(b, 1, 1).expand(b, n, 1).to(obs.x.dtype)
    return FlatObservation(torch.cat([obs.x, mate_vel, time], dim=-1))


def observe_as(
    net: str, view: TeamView, layout: str, rho: float = RHO, delta: float = DELTA, egos: torch.Tensor | None = None
) -> Observation | FlatObservation:
    """The actor's observation for network `net` (mappo_config.NETS)."""
    return (observe_paper if net == "paper" else observe)(view, layout, rho, delta, egos)
