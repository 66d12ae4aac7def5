"""The Policy interface every decision rule implements (heuristics, MAPPO actor, planners,
and users' own classes: `policy: my_pkg.my_module:MyPolicy`).

A policy maps a TeamView (batched [B, N, ...] tensors of what the robots know) to one
discrete action per robot. It has one way in, `act(view, egos=None)`:
- egos None: every robot of every environment, [B, N] long (the in-process rollout,
  training, evaluation);
- egos [B] long: robot egos[b] of environment b only, [B] long. A robot node asks this of
  its batch-1 view, and a container of robot nodes of the views of its robots stacked
  along the batch dimension: batching is more rows, not another method.
Policies hold no ROS and may keep state between ticks (reset() starts an episode). A
policy that keeps nothing per robot or environment says `stateless = True`: one object
may then act for several robots' stacked views, or for some environments of a batch.

A policy declares its settings in `options` (policies.options.Option) and takes them as
keyword arguments of the same names; the registry builds it from validated values. A
policy that talks (CBBA) adds policies.exchange.Talking's three members.
"""

from __future__ import annotations

import functools
import inspect
import traceback
from abc import ABC, abstractmethod
from pathlib import Path
from typing import ClassVar

import torch

from sim_node.dynamics import euclidean as euclidean_of
from sim_node.errors import AffordError, PolicyError
from sim_node.world import TeamView

from .affordance import DELTA, RHO, affordance, affordance_rows
from .options import Option


class Policy(ABC):
    name: ClassVar[str]
    options: ClassVar[tuple[Option, ...]] = ()
    worlds: ClassVar[tuple[str, ...] | None] = None  # the world kinds it can play (None: every one)
    stateless: ClassVar[bool] = False  # keeps nothing per robot or environment between calls

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        adapt_rows(cls, "act")
        guard(cls, "act")

    def reset(self) -> None:
        """Forget per-episode state; called before the first tick of an episode."""

    @abstractmethod
    def act(self, view: TeamView, egos: torch.Tensor | None = None) -> torch.Tensor:
        """One action index (see sim_node.dynamics.ACTIONS) per robot: [B, N] long; with
        `egos` [B], robot egos[b]'s of environment b: [B] long."""


def adapt_rows(cls: type, method: str) -> None:
    """A class whose `method` takes the view alone (the interface before `egos`, as users'
    classes may still be written) gets one that also answers for `egos`: its rows."""
    own = cls.__dict__.get(method)
    if own is None or getattr(own, "__isabstractmethod__", False) or "egos" in inspect.signature(own).parameters:
        return

    @functools.wraps(own)
    def with_egos(self, view, egos=None):
        out = own(self, view)
        return out if egos is None else take_rows(out, egos.view(-1, 1))[:, 0]

    setattr(cls, method, with_egos)


def guard(cls: type, method: str) -> None:
    """A user's class (defined outside the project's `policies` package): what its `method`
    raises becomes a PolicyError, one line naming the policy, the exception and where it
    was raised in the user's module, which a robot node reports before it falls back and
    the command line prints as its error line."""
    own = cls.__dict__.get(method)
    if own is None or getattr(own, "__isabstractmethod__", False) or cls.__module__.split(".")[0] == "policies":
        return

    @functools.wraps(own)
    def guarded(self, *args, **kwargs):
        try:
            return own(self, *args, **kwargs)
        except AffordError:
            raise
        except Exception as exc:  # noqa: BLE001 (a user's policy may raise anything)
            raise PolicyError(f"{cls.__module__}:{cls.__qualname__}", _raised(exc, inspect.getsourcefile(cls))) from exc

    setattr(cls, method, guarded)


def _raised(exc: Exception, source: str | None) -> str:
    """`Type: first line of the message (file.py:line, in function)`, where `file` is the
    deepest frame in `source` (the user's module), else the deepest of all."""
    frames = traceback.extract_tb(exc.__traceback__)
    mine = [f for f in frames if source and f.filename == source] or frames
    lines = str(exc).strip().splitlines()
    text = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
    if mine:
        text += f" ({Path(mine[-1].filename).name}:{mine[-1].lineno}, in {mine[-1].name})"
    return text


def take_rows(t: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """t [B, N, ...] at rows [B, K] of each environment: [B, K, ...]."""
    return t.gather(1, rows.view(*rows.shape, *([1] * (t.dim() - 2))).expand(*rows.shape, *t.shape[2:]))


def team_affordance(
    view: TeamView, rho: float = RHO, delta: float = DELTA, euclidean: bool = False, egos: torch.Tensor | None = None
) -> torch.Tensor:
    """Algorithm 1 for every robot of the view, [B, N, M]; with `egos` [B], robot egos[b]'s
    vector of environment b: [B, M] (the same numbers as its row of the whole team's).

    Distances are the world's (path lengths on a grid; `euclidean` forces straight-line
    ones, the paper's literal reading). rho is in continuous-arena units; a world scales
    it by its dynamics' rho_scale (a grid: cells per arena unit)."""
    rho = rho * view.dynamics.rho_scale
    distances = None if euclidean else view.distances()
    if egos is None:
        return affordance(
            view.positions, view.capabilities, view.target_positions, view.requirements, view.visited, rho, delta, distances
        )  # fmt: skip
    team = _one_team(view, egos)
    if team is None:  # each environment's own teammates
        rows = egos.view(-1, 1)
        return affordance(
            view.positions, view.capabilities, view.target_positions, view.requirements, view.visited, rho, delta,
            distances, egos=rows,
        )[:, 0]  # fmt: skip
    # Stacked views of one team (a container's robots, in lockstep): the teammates' tensors
    # once, each ego with its own pose, capability and visited flags.
    positions, capabilities = team
    envs = torch.arange(len(egos))
    targets, requirements = view.target_positions[:1], view.requirements[:1]
    distance = euclidean_of if euclidean else view.dynamics.distances
    return affordance_rows(
        own_distances=distance(view.positions[envs, egos].unsqueeze(0), targets),
        own_capabilities=view.capabilities[envs, egos].unsqueeze(0),
        own_visited=view.visited.unsqueeze(0),
        capabilities=capabilities, requirements=requirements, distances=distance(positions, targets),
        itself=(egos.view(-1, 1) == torch.arange(positions.shape[1])).view(1, -1, positions.shape[1], 1),
        rho=rho, delta=delta,
    )[0]  # fmt: skip


def _one_team(view: TeamView, egos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(positions [1, N, 2], capabilities [1, N]) of the team every environment of a
    stacked view holds (the same targets, and the same teammates but for each one's own
    row: a robot answering from its predicted pose has its own), or None."""
    b = view.positions.shape[0]
    if b < 2 or len(set(egos.tolist())) < b:
        return None
    if not all(bool((t == t[:1]).all()) for t in (view.target_positions, view.requirements)):
        return None
    envs = torch.arange(b)
    team = []
    for t in (view.positions, view.capabilities):
        common = t[0].clone()
        common[egos[0]] = t[1, egos[0]]  # ego 0's row as a teammate hears it
        same = (t == common) if t.dim() == 2 else (t == common).all(-1)  # [B, N]
        same[envs, egos] = True
        if not bool(same.all()):
            return None
        team.append(common.unsqueeze(0))
    return team[0], team[1]
