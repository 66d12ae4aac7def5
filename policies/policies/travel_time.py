"""Travel times in ticks for planners, where a world's distances are not its times.

On a grid a move takes a tick, so path lengths are times. In the continuous worlds a robot
accelerates, brakes and turns (the steer of the world's dynamics, one step of lookahead),
and it completes a target on coming within the visit radius: a route of two short legs
that turn back costs more ticks than its length says. Here a leg's time is the ticks the
world's own steer takes to bring a point robot within the radius of its goal, simulated
for every leg at once (a few hundred point robots for a few dozen ticks):
- from each robot's current position and velocity to each target;
- from each target, at rest, to each other target (a robot slows down at a target: its
  steer aims at the target's centre; at rest, the turn to the next leg costs nothing
  more, and a leg that goes straight on is over-counted by the ticks of acceleration).
"""

from __future__ import annotations

import torch

from sim_node.dynamics import ACTIONS, DT
from sim_node.rewards import VISIT_RADIUS

CAP_TICKS = 400  # a leg not done by then counts as unreachable


def ticks_to_reach(dynamics, positions: torch.Tensor, velocities: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """[K] ticks for point robots at positions [K, 2] with velocities [K, 2] to come within
    the visit radius of goals [K, 2], steering by the world's dynamics (inf if never)."""
    k = positions.shape[0]
    pos = positions.clone().view(k, 1, 2)
    vel = velocities.clone().view(k, 1, 2)
    goal = goals.view(k, 1, 2)
    done = torch.full((k,), torch.inf)
    reached = (pos - goal).norm(dim=-1)[:, 0] < VISIT_RADIUS
    done[reached] = 0.0
    yes = torch.ones(k, 1, dtype=torch.bool)
    for t in range(1, CAP_TICKS + 1):
        if bool(reached.all()):
            break
        action = dynamics.steer(pos, pos - vel * DT, goal, yes)
        pos, vel = dynamics.integrate(pos, vel, ACTIONS[action])
        now = (pos - goal).norm(dim=-1)[:, 0] < VISIT_RADIUS
        new = now & ~reached
        done[new] = float(t)
        reached |= now
    return done


def leg_times(dynamics, starts: torch.Tensor, start_velocities: torch.Tensor, targets: torch.Tensor):
    """(ticks from each start to each target [n, m], ticks between targets [m, m])."""
    m = targets.shape[0]
    t_start = ticks_to_reach_all(dynamics, starts, start_velocities, targets)
    a = targets.unsqueeze(1).expand(m, m, 2).reshape(-1, 2)
    b = targets.unsqueeze(0).expand(m, m, 2).reshape(-1, 2)
    t_between = ticks_to_reach(dynamics, a, torch.zeros_like(a), b).view(m, m)
    t_between.fill_diagonal_(0.0)
    return t_start, t_between


def ticks_to_reach_all(dynamics, starts: torch.Tensor, velocities: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """[n, m] ticks from each start (with its velocity) to each target."""
    n, m = starts.shape[0], targets.shape[0]
    p = starts.unsqueeze(1).expand(n, m, 2).reshape(-1, 2)
    v = velocities.unsqueeze(1).expand(n, m, 2).reshape(-1, 2)
    g = targets.unsqueeze(0).expand(n, m, 2).reshape(-1, 2)
    return ticks_to_reach(dynamics, p, v, g).view(n, m)
