"""A robot's view of its team at one tick, built from what it heard: the teammate model
(teammates.py), its own pose and capability, the targets, the world's dynamics. One pure
function, used by the robot node, counterfactual replay and the rescoring of bags alike.
"""

from __future__ import annotations

import torch

from sim_node.dynamics import ContinuousDynamics, Dynamics
from sim_node.messages import Targets
from sim_node.world import TeamView

from .teammates import Teammate, natural_key

Pose = tuple[int, float, float]  # (tick, x, y)


def team_view(
    ego: str,
    capability: float,
    pose: Pose,
    prev_pose: Pose | None,
    mates: list[Teammate],
    targets: Targets,
    dynamics: Dynamics = ContinuousDynamics,
) -> tuple[TeamView, int, list[str]]:
    """(view, the ego's row, the robot names of the rows). Teammates count with what the
    ego believes of their capability (teammates.Teammate.believed). Rows are in natural name order
    (robot_2 before robot_10), the order of the in-process rollout, so both compute the
    same numbers. Teammates' velocities are unknown (prev = current); the ego's previous
    position counts when it is of the tick before."""
    rows = [(m.name, m.x, m.y, m.believed) for m in mates] + [(ego, pose[1], pose[2], capability)]
    rows.sort(key=lambda r: natural_key(r[0]))
    names = [r[0] for r in rows]
    row = names.index(ego)
    f32 = torch.float32
    positions = torch.tensor([[[r[1], r[2]] for r in rows]], dtype=f32)
    prev = positions.clone()
    if prev_pose is not None and prev_pose[0] == pose[0] - 1:
        prev[0, row, 0], prev[0, row, 1] = prev_pose[1], prev_pose[2]
    view = TeamView(
        positions=positions,
        prev_positions=prev,
        capabilities=torch.tensor([[r[3] for r in rows]], dtype=f32),
        target_positions=torch.from_numpy(targets.positions).to(f32).unsqueeze(0),
        requirements=torch.from_numpy(targets.requirements).to(f32).unsqueeze(0),
        visited=torch.from_numpy(targets.visited).unsqueeze(0),
        dynamics=dynamics,
    )
    return view, row, names
