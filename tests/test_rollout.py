"""rollout (policies.rollout): the affordance heuristic improved by simulation, a function of
the view alone."""

from __future__ import annotations

import torch

from policies.registry import make_policy
from sim_node.episode import rollout_batch
from sim_node.scenario import generate_continuous
from sim_node.world import make_world


def scenarios(n, m, count, seed=90_000):
    return [generate_continuous(n, m, seed=seed + k) for k in range(count)]


def test_without_candidates_it_is_the_heuristic():
    group = scenarios(4, 6, 10)
    heuristic = rollout_batch(group, make_policy("affordance").act)
    plain = rollout_batch(group, make_policy("rollout", {"candidates": 0}).act)
    assert plain["steps"].tolist() == heuristic["steps"].tolist()


def test_it_finishes_sooner_than_the_heuristic_it_simulates():
    group = scenarios(4, 4, 16)
    heuristic = rollout_batch(group, make_policy("affordance").act)
    improved = rollout_batch(group, make_policy("rollout").act)
    assert improved["target_rate"] == 1.0
    assert float(improved["steps"].float().mean()) < float(heuristic["steps"].float().mean()) - 0.5


def test_a_robot_alone_chooses_what_the_team_chooses_for_it():
    world = make_world(scenarios(3, 4, 2))
    policy = make_policy("rollout", {"candidates": 2})
    for _ in range(4):
        view = world.view()
        team = policy.act(view)
        for i in range(3):
            assert torch.equal(policy.act(view, torch.full((2,), i)), team[:, i])
        world.step(team)


def test_the_simulation_is_the_world():
    """With every robot committed to the heuristic's choices, the simulated finish is the
    episode the heuristic plays."""
    group = scenarios(3, 4, 5)
    heuristic = make_policy("affordance")
    played = rollout_batch(group, heuristic.act)
    view = make_world(group).view()
    policy = make_policy("rollout")
    finish = policy.finish_times(view, torch.full((5, 3), -1, dtype=torch.long))
    assert finish.floor().tolist() == played["steps"].float().tolist()
