"""Policies asked about several robots' views stacked along the batch dimension (a
container's decisions: batching is more rows): the same numbers, bit for bit, as each
robot's batch-1 decision, and which robots may share one policy object."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest
import torch
from conftest import REPO, stack_views

from policies.affordance import affordance
from policies.registry import make_policy
from sim_node.dynamics import ContinuousDynamics
from sim_node.world import TeamView

CKPT = str(REPO / "policies" / "checkpoints" / "affordance_mappo.pt")


def random_view(n: int, m: int, seed: int) -> TeamView:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(1, n, 2, generator=g) * 2 - 1
    return TeamView(
        positions=pos,
        prev_positions=pos - 0.05 * torch.rand(1, n, 2, generator=g),
        capabilities=torch.rand(1, n, generator=g),
        target_positions=torch.rand(1, m, 2, generator=g) * 2 - 1,
        requirements=torch.rand(1, m, generator=g) * 0.9 + 0.05,
        visited=torch.rand(1, m, generator=g) < 0.3,
        dynamics=ContinuousDynamics,
    )


@pytest.mark.parametrize("seed", range(5))
def test_one_robots_affordance_is_its_row_of_the_teams(seed):
    v = random_view(9, 14, seed)
    full = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited)
    for ego in range(9):
        one = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited, egos=torch.tensor([ego]))
        assert torch.equal(one[:, 0], full[:, ego])
    some = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited, egos=torch.tensor([7, 2]))
    assert torch.equal(some, full[:, [7, 2]])


@pytest.mark.parametrize("policy", ["greedy", "affordance", "mappo"])
def test_a_robots_action_is_its_row_of_the_teams(policy):
    p = make_policy(policy, {"checkpoint": CKPT} if policy == "mappo" else {})
    for seed in range(6):
        v = random_view(7, 12, 100 + seed)
        team = p.act(v)[0].tolist()
        mine = [int(p.act(random_view(7, 12, 100 + seed), torch.tensor([ego]))[0]) for ego in range(7)]
        assert mine == team


def _assert_stacked_is_each_ones_own(p, views, egos, policy):
    """A container's decision for its robots' views stacked (act with egos, one row each):
    the same actions, published affordances and actor inputs as each robot's batch-1 one."""
    from policies.base import team_affordance
    from policies.observations import observe

    alone = [int(p.act(v, torch.tensor([e]))[0]) for v, e in zip(views, egos)]
    alone_aff = torch.cat([team_affordance(v, egos=torch.tensor([e])) for v, e in zip(views, egos)])
    stacked, rows = stack_views(views), torch.tensor(egos)
    assert p.act(stacked, rows).tolist() == alone
    assert torch.equal(team_affordance(stacked, egos=rows), alone_aff)
    if policy == "mappo":
        one = [observe(v, "affordance", egos=torch.tensor([e])) for v, e in zip(views, egos)]
        both = observe(stacked, "affordance", egos=rows)
        for part in ("ego", "targets", "mates"):
            assert torch.equal(getattr(both, part), torch.cat([getattr(o, part) for o in one]))


@pytest.mark.parametrize("policy", ["greedy", "affordance", "mappo"])
def test_decisions_taken_together_are_each_robots_own_bit_for_bit(policy):
    """Views of different teams, of one team (a container in lockstep: base._one_team,
    the teammates' tensors once), and of one team but each robot's own row and visited
    flags (robots answering from a predicted pose: dead_reckoning.py)."""
    from policies.base import _one_team

    p = make_policy(policy, {"checkpoint": CKPT} if policy == "mappo" else {})
    assert p.stateless
    for seed in range(12):
        egos = [(5 * k + seed) % 9 for k in range(6)]
        _assert_stacked_is_each_ones_own(p, [random_view(9, 14, 1000 * seed + k) for k in range(6)], egos, policy)
        same = [random_view(9, 14, seed) for _ in egos]
        assert _one_team(stack_views(same), torch.tensor(egos)) is not None
        _assert_stacked_is_each_ones_own(p, same, egos, policy)
        own = [_with_own_row(random_view(9, 14, seed), e, 100 * seed + k) for k, e in enumerate(egos)]
        assert _one_team(stack_views(own), torch.tensor(egos)) is not None
        _assert_stacked_is_each_ones_own(p, own, egos, policy)
    assert _one_team(stack_views([random_view(9, 14, 1), random_view(9, 14, 2)]), torch.tensor([0, 1])) is None
    # a teammate's row that differs in another robot's view is not one team
    other = [random_view(9, 14, 1), random_view(9, 14, 1)]
    other[1] = _with_own_row(other[1], 4, 0)
    assert _one_team(stack_views(other), torch.tensor([0, 1])) is None
    assert _one_team(stack_views(other), torch.tensor([0, 4])) is not None


def test_robots_share_a_policy_object_only_where_it_keeps_nothing_per_robot(tmp_path):
    from afford_nodes.shared_policies import SharedPolicies

    shared = SharedPolicies()
    assert shared.get("affordance", {"rho": 1.0}) is shared.get("affordance", {"rho": 1.0})
    assert shared.get("affordance", {"rho": 1.0}) is not shared.get("affordance", {"rho": 2.0})
    assert shared.get("cbba", {}) is not shared.get("cbba", {})  # its plan is its robot's
    ckpt = tmp_path / "actor.pt"
    ckpt.write_bytes(Path(CKPT).read_bytes())
    first = shared.get("mappo", {"checkpoint": str(ckpt)})
    assert shared.get("mappo", {"checkpoint": str(ckpt)}) is first
    os.utime(ckpt, ns=(0, 10**9))  # rewritten since: loaded anew
    assert shared.get("mappo", {"checkpoint": str(ckpt)}) is not first


def _with_own_row(view: TeamView, ego: int, seed: int) -> TeamView:
    """The view as robot `ego` has it when it answers from a predicted pose: its own row
    moved, and a target it will have visited on the way marked."""
    g = torch.Generator().manual_seed(seed)
    positions, visited = view.positions.clone(), view.visited.clone()
    positions[0, ego] += 0.05 * torch.randn(2, generator=g)
    visited[0, int(torch.randint(visited.shape[1], (1,), generator=g))] = True
    return dataclasses.replace(view, positions=positions, visited=visited)
