"""A robot's view of its team at one tick, built from what it heard: the teammate model
(teammates.py), its own pose and capability, the targets, the world's dynamics. One pure
function, used by the robot node, counterfactual replay and the rescoring of bags alike;
team_views builds several robots' at once (a container deciding them together).
"""

from __future__ import annotations

import bisect
from typing import NamedTuple

import numpy as np
import torch

from sim_node.dynamics import ContinuousDynamics, Dynamics
from sim_node.messages import Targets
from sim_node.world import TeamView

from .teammates import Members, Teammate, natural_key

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
    target count, one dynamics): (view, each one's row, each one's row names). (A
    container's 25 robots of a 100-robot team build 2,500 rows a tick: filled into arrays
    from flat lists, the mates taken in the team order members() gives them, sorted only
    when they come in another.)"""
    first = robots[0].mates
    if isinstance(first, Members) and all(isinstance(h.mates, Members) and h.mates.shared is first.shared for h in robots):
        xy, capabilities, egos, names_of = _rows_of_one_table(robots, first.shared)
    else:
        xy, capabilities, egos, names_of = _rows_each(robots)
    positions = xy.astype(np.float32)
    previous = positions.copy()
    for k, h in enumerate(robots):
        if h.prev_pose is not None and h.prev_pose[0] == h.pose[0] - 1:
            previous[k, egos[k]] = h.prev_pose[1:]

    def stacked(field: str):
        return torch.from_numpy(np.stack([getattr(h.targets, field) for h in robots]))

    view = TeamView(
        positions=torch.from_numpy(positions),
        prev_positions=torch.from_numpy(previous),
        capabilities=torch.from_numpy(capabilities.astype(np.float32)),
        target_positions=stacked("positions").to(torch.float32),
        requirements=stacked("requirements").to(torch.float32),
        visited=stacked("visited"),
        dynamics=robots[0].dynamics,
    )
    return view, egos, names_of


def _rows_each(robots: list[Heard]):
    """(positions, capabilities, egos, names) of each robot's rows, from its own mates."""
    n = len(robots[0].mates) + 1
    xy = np.empty((len(robots), n, 2))  # Python floats, rounded to float32 once at the end
    capabilities = np.empty((len(robots), n))  # (as torch.tensor(..., dtype=float32) rounds them)
    egos, names_of = [], []
    for k, h in enumerate(robots):
        mates = h.mates
        keys = [m.key for m in mates]
        if any(a > b for a, b in zip(keys, keys[1:])):
            order = sorted(range(len(mates)), key=keys.__getitem__)
            mates, keys = [mates[i] for i in order], [keys[i] for i in order]
        row = bisect.bisect_left(keys, natural_key(h.ego))
        flat = [v for m in mates for v in (m.x, m.y)]
        flat[2 * row : 2 * row] = h.pose[1:]
        xy[k] = np.array(flat).reshape(n, 2)
        believed = [c if c is None or c <= b else b for c, b in ((m.capability, m.bound) for m in mates)]  # Teammate.believed
        believed.insert(row, h.capability)
        capabilities[k] = believed
        names = [m.name for m in mates]
        names.insert(row, h.ego)
        egos.append(row)
        names_of.append(names)
    return xy, capabilities, egos, names_of


def _rows_of_one_table(robots: list[Heard], shared: tuple):
    """_rows_each of robots whose mates are one team table's members without themselves
    (teammates.Members): the table's rows once, each robot's own pose and capability in
    its row (the numbers _rows_each gives: 25 robots' rows of a 100-robot team from one
    list instead of 25)."""
    xy = np.array([v for m in shared for v in (m.x, m.y)]).reshape(len(shared), 2)
    believed = [c if c <= b else b for c, b in ((m.capability, m.bound) for m in shared)]  # Teammate.believed (members have one)
    xy = np.repeat(xy[None], len(robots), axis=0)
    capabilities = np.repeat(np.array(believed)[None], len(robots), axis=0)
    names = [m.name for m in shared]
    egos = []
    for k, h in enumerate(robots):
        row = h.mates.row
        xy[k, row] = h.pose[1:]
        capabilities[k, row] = h.capability
        egos.append(row)
    return xy, capabilities, egos, [list(names) for _ in robots]
