"""The Policy interface every decision rule implements (heuristics, MAPPO actor, planners,
and users' own classes: `policy: my_pkg.my_module:MyPolicy`).

A policy maps a TeamView (batched [B, N, ...] tensors of what the robots know) to one
discrete action per robot, [B, N] long. The in-process rollout calls it once per tick for
the whole team; a robot node builds a batch-1 view from its topics and keeps its own row.
Policies hold no ROS and may keep state between ticks (reset() starts an episode).

A policy declares its settings in `options` (policies.options.Option) and takes them as
keyword arguments of the same names; the registry builds it from validated values.

A policy that talks (CBBA) names its topic in `exchange_topic` and returns an Exchange
from start_exchange() at the ticks where it must agree with its teammates; a robot node
carries the exchange over ROS (afford_nodes.exchange_link), the same way for any policy.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Hashable
from typing import ClassVar

import torch

from sim_node.dynamics import euclidean as euclidean_of
from sim_node.world import TeamView

from .affordance import DELTA, RHO, affordance
from .options import Option


class Exchange(ABC):
    """A conversation in rounds among the robots whose policies talk, begun at one tick.
    Each round every participant sends one payload (a JSON object) and waits for everyone
    else's of the same round."""

    participants: list[str]  # robot names in team order, this robot among them
    round: int = 0  # the round whose payloads are being exchanged (1, 2, ...)

    @abstractmethod
    def outgoing(self) -> dict:
        """Begin the next round; this robot's payload for it."""

    @abstractmethod
    def incoming(self, payloads: dict[str, dict]) -> bool:
        """Every other participant's payload of the current round, by robot name (each one
        passed the policy's check_payload). True when the exchange is over."""

    @abstractmethod
    def finish(self, heard_everyone: bool) -> None:
        """Hand the outcome to the policy; heard_everyone is False when teammates fell
        silent and the exchange ends with what this robot has."""

    def take_notes(self) -> list[str]:
        """Lines for the robot's log that came up since the last call (odd payloads)."""
        return []


class Policy(ABC):
    name: ClassVar[str]
    options: ClassVar[tuple[Option, ...]] = ()
    exchange_topic: ClassVar[str | None] = None  # a policy that talks: its topic
    worlds: ClassVar[tuple[str, ...] | None] = None  # the world kinds it can play (None: every one)

    def reset(self) -> None:
        """Forget per-episode state; called before the first tick of an episode."""

    @abstractmethod
    def act(self, view: TeamView) -> torch.Tensor:
        """One action index (see sim_node.dynamics.ACTIONS) per robot: [B, N] long."""

    def act_one(self, view: TeamView, ego: int) -> int:
        """The action of robot `ego` (its row) in a batch-1 view: what a robot node asks.
        The same as act(view)[0, ego]; the built-in policies override it to compute one
        robot's decision only (O(N) instead of O(N^2) per robot: teams of 50 and more)."""
        return int(self.act(view)[0, ego])

    def batch_key(self) -> Hashable | None:
        """Policies whose keys are equal (and not None) keep no state between ticks and act
        alike on equal views: one of them may decide for all their robots at once
        (act_rows), as a container of robot nodes does with the decisions that fall due in
        the same callback. None (the default, and any policy with state): never batched."""
        return None

    def acts_per_environment(self) -> bool:
        """True when act() on some environments of a batch decides each as it would in the
        whole batch (nothing kept per environment): evaluation then stops asking about the
        finished ones (sim_node.episode.play's compact). Stateless policies are."""
        return self.batch_key() is not None

    def act_rows(self, view: TeamView, egos: torch.Tensor) -> torch.Tensor:
        """The action of robot egos[b] in environment b, [B] long: for every b the same as
        act_one of environment b's batch-1 view (batched robot nodes' decisions)."""
        return take_rows(self.act(view), egos.view(-1, 1))[:, 0]

    @staticmethod
    def check_payload(sender: str, payload: dict) -> None:
        """For a policy that talks: raise ValueError (naming what is wrong) when a payload
        received on exchange_topic is malformed; it is dropped on arrival then."""

    def start_exchange(self, view: TeamView, ego: int, names: list[str], talking: list[str]) -> Exchange | None:
        """For a policy that talks: the exchange robot `ego` (its row; names: the view's
        robots in order; talking: those whose nodes publish on exchange_topic) must run
        before it acts at this tick, or None to act at once."""
        return None


def take_rows(t: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """t [B, N, ...] at rows [B, K] of each environment: [B, K, ...] (each robot node's own
    row of views stacked from several)."""
    return t.gather(1, rows.view(*rows.shape, *([1] * (t.dim() - 2))).expand(*rows.shape, *t.shape[2:]))


def team_affordance(
    view: TeamView, rho: float = RHO, delta: float = DELTA, euclidean: bool = False, ego: int | torch.Tensor | None = None
) -> torch.Tensor:
    """Algorithm 1 for every robot of the view, computed once per view and (rho, delta):
    [B, N, M]; for robot `ego` (its row) only: [B, 1, M]; `ego` a tensor [B]: robot
    ego[b] of environment b, [B, 1, M] (several robot nodes' views, stacked).

    Distances are the world's (path lengths on a grid; `euclidean` forces straight-line
    ones, the paper's literal reading). rho is in continuous-arena units; a world scales
    it by its dynamics' rho_scale (a grid: cells per arena unit)."""
    cache = view.__dict__.setdefault("_affordance_cache", {})
    per_env = isinstance(ego, torch.Tensor)
    key = (float(rho), float(delta), bool(euclidean), tuple(ego.tolist()) if per_env else ego)
    full = cache.get(key[:3] + (None,))
    if ego is not None and full is not None:
        return take_rows(full, ego.view(-1, 1)) if per_env else full[:, ego : ego + 1]
    if key not in cache:
        # Several robot nodes' views of one team (a container's robots, in lockstep): their
        # rows from one environment with several egos, which reads the teammates' tensors
        # once instead of once a view (the same numbers; 9.6 ms against 18.3 at 25 x 100 x 200).
        one = per_env and _one_team(view)
        team = _one_team_but_egos(view, ego) if per_env and not one else None
        if team is not None:
            cache[key] = _egos_of_one_team(view, ego, team, rho, delta, euclidean)
            return cache[key]
        env = slice(0, 1) if one else slice(None)
        distances = None
        if not euclidean:
            distances = view.dynamics.distances(view.positions[env], view.target_positions[env]) if one else view.distances()
        rows = affordance(
            view.positions[env],
            view.capabilities[env],
            view.target_positions[env],
            view.requirements[env],
            view.visited[env],
            rho=rho * view.dynamics.rho_scale,
            delta=delta,
            distances=distances,
            egos=None if ego is None else (ego.view(1, -1) if one else ego.view(-1, 1)) if per_env else torch.tensor([ego]),
        )
        cache[key] = rows.transpose(0, 1) if one else rows  # [1, K, M] -> [K, 1, M]
    return cache[key]


def _one_team_but_egos(view: TeamView, ego: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(positions [1, N, 2], capabilities [1, N]) of the team every environment holds
    except in its own ego's row (robot nodes that answer from a predicted pose, each
    with the targets it will have visited on the way: dead_reckoning.py), or None."""
    b = view.positions.shape[0]
    if b < 2 or len(set(ego.tolist())) < b:
        return None
    if not all(bool((t == t[:1]).all()) for t in (view.target_positions, view.requirements)):
        return None
    envs = torch.arange(b)
    team = []
    for t in (view.positions, view.capabilities):
        common = t[0].clone()
        common[ego[0]] = t[1, ego[0]]  # ego 0's row as a teammate hears it (the egos differ)
        same = (t == common) if t.dim() == 2 else (t == common).all(-1)  # [B, N]
        same[envs, ego] = True
        if not bool(same.all()):
            return None
        team.append(common.unsqueeze(0))
    return team[0], team[1]


def _egos_of_one_team(view: TeamView, ego: torch.Tensor, team, rho: float, delta: float, euclidean: bool) -> torch.Tensor:
    """team_affordance's rows [K, 1, M] for egos that hear one team (_one_team_but_egos):
    the teammates' tensors computed once, each ego with its own pose, capability and
    visited flags (the same numbers as each environment's own)."""
    positions, capabilities = team
    envs = torch.arange(len(ego))
    targets = view.target_positions[:1]
    distance = euclidean_of if euclidean else view.dynamics.distances
    own = (
        distance(view.positions[envs, ego].unsqueeze(0), targets),
        view.capabilities[envs, ego].unsqueeze(0),
        view.visited.unsqueeze(0),
    )  # fmt: skip
    rows = affordance(
        positions, capabilities, targets, view.requirements[:1], view.visited[:1], rho=rho * view.dynamics.rho_scale,
        delta=delta, distances=distance(positions, targets), egos=ego, own=own,
    )  # fmt: skip
    return rows.transpose(0, 1)


def _one_team(view: TeamView) -> bool:
    """Every environment of the view holds the same team, targets and world state."""
    if view.positions.shape[0] < 2:
        return False
    parts = (view.positions, view.capabilities, view.target_positions, view.requirements, view.visited)
    return all(bool((t == t[:1]).all()) for t in parts)
