"""Decisions of several robot nodes of one process, taken in one batched computation.

A robot node decides from a batch-1 view: a few dozen small tensor operations, each of
which costs more in overhead than in arithmetic at 50 robots and 100 targets. When the
decisions of many robots of a container fall due in the same callback (team_hub), each
group of robots whose policies are alike (equal Policy.batch_key), that publish the same
affordance (rho, delta) and whose views have the same shape has its views built at once
(view.team_views) and decides in one act_rows call: the same numbers as act_one of each
robot's own view (tests/test_scale.py checks it bit for bit), at a fraction of the cost.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from policies.base import team_affordance

from .view import Heard, team_views


class Decision(NamedTuple):
    robot: object  # the RobotNode, which answers
    tick: int  # the tick it answers
    heard: Heard  # what its view is built from


def decide_together(due: list[Decision]) -> None:
    groups: dict[tuple, list[Decision]] = {}
    for d in due:
        h = d.heard
        shape = (len(h.mates), len(h.targets.requirements), id(h.dynamics))
        groups.setdefault((d.robot.policy.batch_key(), d.robot.published_affordance, shape), []).append(d)
    for (_, published, _), group in groups.items():
        view, rows, _ = team_views([d.heard for d in group])
        egos = torch.tensor(rows)
        affordances = team_affordance(view, *published, ego=egos)[:, 0]
        actions = group[0].robot.policy.act_rows(view, egos).tolist()
        for d, action, aff in zip(group, actions, affordances):
            d.robot.answer(d.tick, action, aff)
