"""The decisions of a process's brains that fall due together, taken in batches. No ROS.

A robot decides from a batch-1 view: a few dozen small tensor operations, each of which
costs more in overhead than in arithmetic at 50 robots. When many brains of a container
fall due in the same callback (in lockstep the last pose of a tick completes most views
at once: team_hub.py), they are taken together:
- their own-motion evidence weighed in one batch (dead_reckoning.weigh), and the motion
  of those answering from a predicted pose predicted in one (reckon_together);
- the brains that share one policy object (a stateless policy: shared_policies.py) and
  whose views have the same shape have their views stacked along the batch dimension
  (view.team_views) and the policy acts once, for all of them: the same numbers as each
  brain's batch-1 decision, at a fraction of the cost. A brain alone is a batch of one.
A policy that raises makes each of its brains fall back (Brain.policy_failed) and decide
again with the policy it falls back to.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import torch

from .brain import Brain, Pending
from .dead_reckoning import reckon_together, weigh
from .view import team_views


class Answer(NamedTuple):
    brain: Brain
    tick: int  # the tick it answers
    action: int
    affordance: Callable[[], torch.Tensor]  # its published vector [M], computed when asked


def prepare(brains: list[Brain], over: Callable[[int], bool] = lambda tick: False) -> tuple[list[Pending], int]:
    """The pending decisions of brains that are ready (ready() gave them a tick), but not of
    those whose answer would act at a tick that is `over` (newest_tick.py): (pending, how
    many were left out). A brain listed twice decides once."""
    brains = list({id(b): b for b in brains}.values())
    taken = [b for b in brains if not over(b.acts_at)]
    weigh([b.motion for b in taken])
    asked = [(b, q) for b in taken if (q := b.reckoning()) is not None]  # behind: they predict together
    reckoned = dict(zip((id(b) for b, _ in asked), reckon_together([(b.motion, *q) for b, q in asked])))
    return [b.prepare(reckoned.get(id(b))) for b in taken], len(brains) - len(taken)


def decide(pending: list[Pending]) -> list[Answer]:
    groups: dict[tuple, list[Pending]] = {}
    for p in pending:
        h = p.heard
        shape = (len(h.mates), len(h.targets.requirements), id(h.dynamics))
        groups.setdefault((id(p.brain.policy), p.brain.settings["rho"], p.brain.settings["delta"], shape), []).append(p)
    answers = []
    for group in groups.values():
        view, rows, _ = team_views([p.heard for p in group])
        egos = torch.tensor(rows)
        policy = group[0].brain.policy
        try:
            actions = policy.act(view, egos).tolist()
        except Exception as exc:  # noqa: BLE001 (a user's policy may raise anything)
            for p in group:
                p.brain.policy_failed(exc, p.tick)
            answers += decide(group)  # again, each with the policy it fell back to
            continue
        affordances = functools.cache(lambda view=view, egos=egos, brain=group[0].brain: brain.affordance(view, egos))
        answers += [
            Answer(p.brain, p.tick, action, lambda k=k, affordances=affordances: affordances()[k])
            for k, (p, action) in enumerate(zip(group, actions))
        ]
    return answers
