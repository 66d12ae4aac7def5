"""The batched world: state as [batch, entity, dim] tensors, one step in a few vectorised
lines, for every kind of world (its Dynamics decides motion and distances: continuous
MPE dynamics, or grid moves; sim_node.world_kinds). The simulator node runs this same code
with batch size 1; training, evaluation and benchmarks run it batched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .dynamics import ACTIONS, ContinuousDynamics, Dynamics
from .rewards import RewardConfig, visit_and_reward
from .world_kinds import kind_of


@dataclass
class TeamView:
    """What a robot knows at one tick, batched: the input of every policy.

    prev_positions hold each robot's position one tick earlier (equal to positions at the
    start of an episode). A robot node builds the same view from its topics.
    """

    positions: torch.Tensor  # [B, N, 2]
    prev_positions: torch.Tensor  # [B, N, 2]
    capabilities: torch.Tensor  # [B, N]
    target_positions: torch.Tensor  # [B, M, 2]
    requirements: torch.Tensor  # [B, M]
    visited: torch.Tensor  # [B, M] bool
    dynamics: Dynamics = ContinuousDynamics

    def distances(self) -> torch.Tensor:
        """Robot-to-target distances [B, N, M] in the world's metric, computed once per view
        (a view is a snapshot: observations, Algorithm 1 and the heuristics all ask)."""
        cached = self.__dict__.get("_distances")
        if cached is None:
            cached = self.__dict__["_distances"] = self.dynamics.distances(self.positions, self.target_positions)
        return cached

    def rows(self, index: torch.Tensor) -> TeamView:
        """The view of environments `index` only (their distances too, when computed)."""
        part = TeamView(
            self.positions[index], self.prev_positions[index], self.capabilities[index],
            self.target_positions[index], self.requirements[index], self.visited[index], self.dynamics,
        )  # fmt: skip
        cached = self.__dict__.get("_distances")
        if cached is not None:
            part.__dict__["_distances"] = cached[index]
        return part


@dataclass
class StepResult:
    rewards: torch.Tensor  # [B, N], zero for environments that were already done
    winner: torch.Tensor  # [B, M], robot completing each target this step or -1
    done: torch.Tensor  # [B] bool, after this step


@dataclass
class World:
    """A batch of episodes of one world (one Dynamics for the whole batch)."""

    positions: torch.Tensor
    capabilities: torch.Tensor
    target_positions: torch.Tensor
    requirements: torch.Tensor
    max_steps: torch.Tensor | int  # [B] or one limit for all
    rewards: RewardConfig = field(default_factory=RewardConfig)
    dynamics: Dynamics = ContinuousDynamics

    def __post_init__(self):
        b, n, _ = self.positions.shape
        m = self.target_positions.shape[1]
        self.velocities = torch.zeros_like(self.positions)
        self.prev_positions = self.positions.clone()
        self.visited = torch.zeros(b, m, dtype=torch.bool)
        self.visited_by = torch.full((b, m), -1, dtype=torch.long)
        self.visit_tick = torch.full((b, m), -1, dtype=torch.long)
        self.credit = torch.zeros(b, n, dtype=torch.long)
        self.travel = torch.zeros(b, n)  # distance moved per robot (grid: number of moves)
        self.t = torch.zeros(b, dtype=torch.long)  # ticks played, per environment
        self.done = torch.zeros(b, dtype=torch.bool)
        # A target within reach of a start position is visited at tick 0 (no reward).
        self._visit(torch.ones(b, dtype=torch.bool))

    @classmethod
    def from_scenarios(cls, scenarios: list, rewards: RewardConfig | None = None) -> World:
        """The batched world of these scenarios (one kind, team size and target count)."""
        shapes = {(len(s.robots), len(s.targets)) for s in scenarios}
        if len(shapes) != 1:
            raise ValueError(f"a batch needs one team and target count, got {sorted(shapes)}")
        f32 = torch.float32
        return cls(
            positions=torch.tensor([[[r.x, r.y] for r in s.robots] for s in scenarios], dtype=f32),
            capabilities=torch.tensor([[r.capability for r in s.robots] for s in scenarios], dtype=f32),
            target_positions=torch.tensor([[[t.x, t.y] for t in s.targets] for s in scenarios], dtype=f32),
            requirements=torch.tensor([[t.requirement for t in s.targets] for s in scenarios], dtype=f32),
            max_steps=torch.tensor([s.max_steps for s in scenarios]),
            rewards=rewards or RewardConfig(),
            dynamics=kind_of(scenarios).dynamics(scenarios),
        )

    @classmethod
    def from_view(cls, view: TeamView, max_steps, rewards: RewardConfig | None = None) -> World:
        """A world whose tick 0 is what a view shows (replaying recorded inputs)."""
        return cls(
            positions=view.positions.clone(),
            capabilities=view.capabilities.clone(),
            target_positions=view.target_positions.clone(),
            requirements=view.requirements.clone(),
            max_steps=max_steps,
            rewards=rewards or RewardConfig(),
            dynamics=view.dynamics,
        )

    @property
    def batch(self) -> int:
        return self.positions.shape[0]

    def view(self) -> TeamView:
        return TeamView(
            self.positions,
            self.prev_positions,
            self.capabilities,
            self.target_positions,
            self.requirements,
            self.visited,
            self.dynamics,
        )

    def _visit(self, active: torch.Tensor) -> torch.Tensor:
        dist = self.dynamics.distances(self.positions, self.target_positions)
        rewards, winner, visited, credit = visit_and_reward(
            dist, self.capabilities, self.requirements, self.visited, self.credit, self.rewards
        )
        act = active.unsqueeze(-1)
        winner = torch.where(act, winner, -1)
        new = winner >= 0
        self.visited = torch.where(act, visited, self.visited)
        self.credit = torch.where(act, credit, self.credit)
        self.visited_by = torch.where(new, winner, self.visited_by)
        self.visit_tick = torch.where(new, self.t.unsqueeze(-1), self.visit_tick)
        self.done = self.done | (active & self.visited.all(-1))
        return torch.where(act, rewards, 0.0), winner

    def step(self, commands: torch.Tensor) -> StepResult:
        """Advance every unfinished environment by one tick.

        commands: [B, N, 2] floats in [-1, 1] (cmd_vel) or [B, N] action indices.
        """
        if commands.dtype in (torch.int64, torch.int32):
            commands = ACTIONS[commands]
        active = ~self.done
        act = active.view(-1, 1, 1)
        pos, vel = self.dynamics.integrate(self.positions, self.velocities, commands)
        self.travel = self.travel + torch.where(active.view(-1, 1), (pos - self.positions).norm(dim=-1), 0.0)
        self.prev_positions = torch.where(act, self.positions, self.prev_positions)
        self.positions = torch.where(act, pos, self.positions)
        self.velocities = torch.where(act, vel, self.velocities)
        self.t = self.t + active.long()
        rewards, winner = self._visit(active)
        self.done = self.done | (self.t >= self.max_steps)
        return StepResult(rewards, winner, self.done.clone())


def make_world(scenarios: list, rewards: RewardConfig | None = None) -> World:
    """The batched world of these scenarios."""
    return World.from_scenarios(scenarios, rewards)
