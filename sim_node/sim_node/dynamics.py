"""How robots move and how far they are from targets: the Dynamics protocol that every
world kind implements, and the continuous world's (MPE's simple_spread) dynamics.

A Dynamics object (or class) answers four things, for the world step and for every
policy that plans ahead:

- integrate(pos, vel, command) -> (pos, vel): one tick of motion, batched [B, N, 2];
- distances(positions, targets) -> [B, N, M]: the world's metric (Euclidean here, path
  lengths on a grid);
- steer(positions, prev_positions, goals, has_goal) -> [B, N]: the discrete action that
  brings each robot closest to its goal;
- rho_scale: how many of the world's distance units make one continuous-arena unit
  (Algorithm 1's rho is given in arena units).

Continuous dynamics are MPE's: velocity damped by 0.25 each step, force = 5 * command,
unit mass, dt = 0.1, semi-implicit Euler. Two deliberate differences from MPE, both so
the arena of the design is a real arena: positions are clamped to [-1, 1]^2 (the velocity
component into the wall is zeroed), and robots are points without contact forces (the
paper's rewards have no collision term, and its targets are visited, not pushed).

The `mpe` world kind (MpeDynamics) drops both differences, for a reproduction faithful to
MPE's simple_spread: an open arena, and agents of radius 0.15 pushed apart by MPE's
soft contact force (contact_force 100, contact_margin 0.001, from the positions before the
step, as MPE's apply_environment_force).

A command is a vector in [-1, 1]^2 (what /<r>/cmd_vel carries); the five discrete actions
are the commands in ACTIONS: stay, +x, -x, +y, -y.
"""

from __future__ import annotations

from typing import Protocol

import torch

ARENA = 1.0  # the continuous arena is [-ARENA, ARENA]^2
DT = 0.1
DAMPING = 0.25
SENSITIVITY = 5.0
TICK_NS = 100_000_000  # sim time advances DT per tick; stamps carry tick * TICK_NS
ACTIONS = torch.tensor([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
ACTION_NAMES = ("stay", "+x", "-x", "+y", "-y")


class Dynamics(Protocol):
    name: str
    rho_scale: float

    def integrate(self, pos: torch.Tensor, vel: torch.Tensor, command: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...

    def distances(self, positions: torch.Tensor, target_positions: torch.Tensor) -> torch.Tensor: ...

    def steer(self, positions, prev_positions, goals, has_goal) -> torch.Tensor: ...


def action_of(vx: float, vy: float) -> int:
    """The discrete action closest to a command (what a recorded cmd_vel chose)."""
    return int((ACTIONS - torch.tensor([vx, vy])).norm(dim=-1).argmin())


def euclidean(positions: torch.Tensor, target_positions: torch.Tensor) -> torch.Tensor:
    """Straight-line distances [B, N, M] of positions [B, N, 2] to targets [B, M, 2]. One
    hypot of the two coordinate differences: the same numbers as the norm of the
    difference vectors to within an ulp, and several times faster (a norm over a last
    dimension of 2 runs a reduction per element). Compiled, the square root of the sum of
    squares instead: inductor fuses it into its loops, while hypot there is a scalar call
    per element (the same numbers within an ulp)."""
    dx = positions[..., 0].unsqueeze(-1) - target_positions[..., 0].unsqueeze(-2)
    dy = positions[..., 1].unsqueeze(-1) - target_positions[..., 1].unsqueeze(-2)
    if torch.compiler.is_compiling():
        return (dx * dx + dy * dy).sqrt()
    return torch.hypot(dx, dy)


class ContinuousDynamics:
    """Motion model shared by the world step and by policies that plan one step ahead."""

    name = "continuous"
    rho_scale = 1.0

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
        return euclidean(positions, target_positions)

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


AGENT_SIZE = 0.15  # simple_spread's agent radius
CONTACT_FORCE = 100.0  # MPE's World.contact_force
CONTACT_MARGIN = 1e-3  # MPE's World.contact_margin


def contact_forces(pos: torch.Tensor) -> torch.Tensor:
    """MPE's agent-agent collision force on each robot, [B, N, 2] from positions [B, N, 2]:
    contact_force * direction * softplus penetration (k * log(1 + exp(-(d - d_min) / k)))."""
    delta = pos.unsqueeze(2) - pos.unsqueeze(1)  # [B, N, N, 2], a minus b
    dist = delta.norm(dim=-1, keepdim=True)
    k = CONTACT_MARGIN
    penetration = torch.nn.functional.softplus(-(dist - 2 * AGENT_SIZE) / k) * k
    n = pos.shape[1]
    other = ~torch.eye(n, dtype=torch.bool, device=pos.device).view(1, n, n, 1)
    # Coincident robots (d = 0) get no direction (MPE divides by zero there).
    force = torch.where(other & (dist > 0), CONTACT_FORCE * delta / dist.clamp(min=1e-9) * penetration, 0.0)
    return force.sum(2)


class MpeDynamics(ContinuousDynamics):
    """MPE's simple_spread physics: no walls, and agents collide (contact_forces).

    One-step predictions of policies (steer, dead reckoning) integrate each robot alone:
    a candidate action's future does not know the others' actions, so contacts are left
    out there; the world step (positions [B, N, 2]) always applies them."""

    name = "mpe"
    rho_scale = 1.0

    @staticmethod
    def integrate(pos: torch.Tensor, vel: torch.Tensor, command: torch.Tensor):
        force = SENSITIVITY * command.clamp(-1.0, 1.0)
        if pos.dim() == 3 and pos.shape[1] > 1:
            force = force + contact_forces(pos)
        vel = vel * (1.0 - DAMPING) + force * DT  # unit mass
        return pos + vel * DT, vel
