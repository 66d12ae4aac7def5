"""The batched continuous world: state as [batch, entity, dim] tensors, one step in a few
vectorised lines. The simulator node runs this same code with batch size 1.

Dynamics are MPE's (simple_spread): velocity damped by 0.25 each step, force = 5 * command,
unit mass, dt = 0.1, semi-implicit Euler. Two deliberate differences from MPE, both so the
arena of the design is a real arena: positions are clamped to [-1, 1]^2 (the velocity
component into the wall is zeroed), and robots are points without contact forces (the
paper's rewards have no collision term, and its targets are visited, not pushed).

A command is a vector in [-1, 1]^2 (what /<r>/cmd_vel carries); the five discrete actions
are the commands in ACTIONS: stay, +x, -x, +y, -y.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch

from .rewards import RewardConfig, visit_and_reward
from .scenario import ARENA, Scenario

DT = 0.1
DAMPING = 0.25
SENSITIVITY = 5.0
TICK_NS = 100_000_000  # sim time advances DT per tick; stamps carry tick * TICK_NS
ACTIONS = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
ACTION_NAMES = ("stay", "+x", "-x", "+y", "-y")


class ContinuousDynamics:
    """Motion model shared by the world step and by policies that plan one step ahead."""

    name = "continuous"

    @staticmethod
    def integrate(pos: torch.Tensor, vel: torch.Tensor, command: torch.Tensor):
        vel = vel * (1.0 - DAMPING) + (SENSITIVITY * command.clamp(-1.0, 1.0)) * DT
        pos = pos + vel * DT
        clamped = pos.clamp(-ARENA, ARENA)
        vel = torch.where(clamped != pos, torch.zeros_like(vel), vel)
        return clamped, vel

    @staticmethod
    def distances(positions: torch.Tensor, target_positions: torch.Tensor) -> torch.Tensor:
        """Euclidean robot-to-target distances [B, N, M]."""
        return (positions.unsqueeze(2) - target_positions.unsqueeze(1)).norm(dim=-1)

    @classmethod
    def steer(cls, positions, prev_positions, goals, has_goal) -> torch.Tensor:
        """The discrete action whose next position is closest to each robot's goal.

        The velocity is estimated from the last displacement (exact for this integrator
        away from the walls), so a robot brakes instead of overshooting. Robots without a
        goal stay. positions, prev_positions, goals [B, N, 2]; has_goal [B, N] bool.
        """
        vel = (positions - prev_positions) / DT
        actions = ACTIONS.to(positions.device)  # [A, 2]
        nxt, _ = cls.integrate(
            positions.unsqueeze(2), vel.unsqueeze(2), actions.view(1, 1, -1, 2).expand(*positions.shape[:2], -1, -1)
        )
        best = (nxt - goals.unsqueeze(2)).norm(dim=-1).argmin(dim=-1)
        return torch.where(has_goal, best, torch.zeros_like(best))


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
    dynamics: type = ContinuousDynamics

    def distances(self) -> torch.Tensor:
        """Robot-to-target distances [B, N, M] in the world's metric, computed once per view
        (a view is a snapshot: observations, Algorithm 1 and the heuristics all ask)."""
        cached = self.__dict__.get("_distances")
        if cached is None:
            cached = self.__dict__["_distances"] = self.dynamics.distances(self.positions, self.target_positions)
        return cached


@dataclass
class StepResult:
    rewards: torch.Tensor  # [B, N], zero for environments that were already done
    winner: torch.Tensor  # [B, M], robot completing each target this step or -1
    done: torch.Tensor  # [B] bool, after this step


@dataclass
class ContinuousWorld:
    """A batch of episodes of the continuous world."""

    positions: torch.Tensor
    capabilities: torch.Tensor
    target_positions: torch.Tensor
    requirements: torch.Tensor
    max_steps: torch.Tensor | int  # [B] or one limit for all
    rewards: RewardConfig = field(default_factory=RewardConfig)
    dynamics = ContinuousDynamics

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
    def from_scenarios(cls, scenarios: list[Scenario], rewards: RewardConfig | None = None):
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


def make_world(scenarios: list[Scenario], rewards: RewardConfig | None = None) -> ContinuousWorld:
    """The batched world of these scenarios: ContinuousWorld, or grid.GridWorld for grid ones."""
    worlds = {s.world for s in scenarios}
    if len(worlds) != 1:
        raise ValueError(f"a batch needs one kind of world, got {sorted(worlds)}")
    if worlds == {"grid"}:
        from .grid import GridWorld

        return GridWorld.from_scenarios(scenarios, rewards)
    return ContinuousWorld.from_scenarios(scenarios, rewards)
