"""Decisions of several robot nodes of one process, taken in one batched computation.

A robot node decides from a batch-1 view: a few dozen small tensor operations, each of
which costs more in overhead than in arithmetic at 50 robots and 100 targets. When the
decisions of many robots of a container fall due in the same callback (team_hub), the
views are stacked (TeamView.stack) and each group of robots whose policies are alike
(equal Policy.batch_key), that publish the same affordance (rho, delta) and whose views
have the same shape decides in one act_rows call: the same numbers as act_one of each
view (tests/test_scale.py checks it bit for bit), at a fraction of the cost.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from policies.base import team_affordance
from sim_node.world import TeamView


class Decision(NamedTuple):
    robot: object  # the RobotNode, which answers
    tick: int
    view: TeamView
    ego: int  # its row in the view


def decide_together(due: list[Decision]) -> None:
    groups: dict[tuple, list[Decision]] = {}
    for d in due:
        v = d.view
        key = (d.robot.policy.batch_key(), d.robot.published_affordance, v.positions.shape, v.target_positions.shape, id(v.dynamics))
        groups.setdefault(key, []).append(d)
    for (_, published, *_), group in groups.items():
        view = TeamView.stack([d.view for d in group]) if len(group) > 1 else group[0].view
        egos = torch.tensor([d.ego for d in group])
        affordances = team_affordance(view, *published, ego=egos)[:, 0]
        actions = group[0].robot.policy.act_rows(view, egos).tolist()
        for d, action, aff in zip(group, actions, affordances):
            d.robot.answer(d.tick, action, aff)
