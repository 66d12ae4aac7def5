"""Decisions of several robot nodes of one process, taken in one batched computation.

A robot node decides from a batch-1 view: a few dozen small tensor operations, each of
which costs more in overhead than in arithmetic at 50 robots and 100 targets. When the
decisions of many robots of a container fall due in the same callback (team_hub), the
robots that share one stateless policy object (shared_policies.py), publish the same
affordance (rho, delta) and whose views have the same shape have their views built at once
(view.team_views), stacked along the batch dimension, and the policy acts once for all of
them: the same numbers as each robot's batch-1 decision, at a fraction of the cost.
"""

from __future__ import annotations

import functools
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
        groups.setdefault((id(d.robot.policy), d.robot.published_affordance, shape), []).append(d)
    for (_, published, _), group in groups.items():
        view, rows, _ = team_views([d.heard for d in group])
        egos = torch.tensor(rows)
        actions = group[0].robot.policy.act(view, egos).tolist()
        affordances = functools.cache(lambda view=view, published=published, egos=egos: team_affordance(view, *published, egos=egos))
        for k, (d, action) in enumerate(zip(group, actions)):
            d.robot.answer(d.tick, action, lambda k=k, affordances=affordances: affordances()[k])
