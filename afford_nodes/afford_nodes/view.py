"""A robot's view of its team at one tick, built from what it heard: the teammate model
(teammates.py), its own pose and capability, the targets, the world's dynamics. One pure
function, used by the robot node, counterfactual replay and the rescoring of bags alike;
team_views builds several robots' at once (a container deciding them together).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from sim_node.dynamics import ContinuousDynamics, Dynamics
from sim_node.messages import Targets
from sim_node.world import TeamView

from .teammates import Teammate, natural_key

Pose = tuple[int, float, float]  # (tick, x, y)


class Heard(NamedTuple):
    """What one robot knows at a tick: the inputs of its view."""

    ego: str
    capability: float
    pose: Pose
    prev_pose: Pose | None
    mates: list[Teammate]
    targets: Targets
    dynamics: Dynamics = ContinuousDynamics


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
    view, rows, names = team_views([Heard(ego, capability, pose, prev_pose, mates, targets, dynamics)])
    return view, rows[0], names[0]


def team_views(robots: list[Heard]) -> tuple[TeamView, list[int], list[list[str]]]:
    """team_view of each robot, stacked in their order ([R, N, ...]; the same team size and
    target count, one dynamics): (view, each one's row, each one's row names)."""
    positions, previous, capabilities, egos, names_of = [], [], [], [], []
    for h in robots:
        rows = [(m.name, m.x, m.y, m.believed) for m in h.mates] + [(h.ego, h.pose[1], h.pose[2], h.capability)]
        rows.sort(key=lambda r: natural_key(r[0]))
        names = [r[0] for r in rows]
        row = names.index(h.ego)
        xy = [(r[1], r[2]) for r in rows]
        before = list(xy)
        if h.prev_pose is not None and h.prev_pose[0] == h.pose[0] - 1:
            before[row] = (h.prev_pose[1], h.prev_pose[2])
        positions.append(xy)
        previous.append(before)
        capabilities.append([r[3] for r in rows])
        egos.append(row)
        names_of.append(names)
    f32 = np.float32  # Python floats rounded to float32, as torch.tensor(..., dtype=float32) does

    def stacked(field: str):
        return torch.from_numpy(np.stack([getattr(h.targets, field) for h in robots]))

    view = TeamView(
        positions=torch.from_numpy(np.array(positions, dtype=f32)),
        prev_positions=torch.from_numpy(np.array(previous, dtype=f32)),
        capabilities=torch.from_numpy(np.array(capabilities, dtype=f32)),
        target_positions=stacked("positions").to(torch.float32),
        requirements=stacked("requirements").to(torch.float32),
        visited=stacked("visited"),
        dynamics=robots[0].dynamics,
    )
    return view, egos, names_of
