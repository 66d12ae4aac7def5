"""Algorithm 2 (sim_node.rewards.visit_and_reward): the visit rule and each reward term,
on hand-built distance matrices (delta = 0.1)."""

from __future__ import annotations

import pytest
import torch

from sim_node.rewards import RewardConfig, visit_and_reward

F64 = torch.float64


DEFAULT = RewardConfig()


def run(dist, cap, req, visited=None, credit=None, config=DEFAULT):
    """Batch-1 call on python lists: dist [N][M]; returns (rewards, winner, visited, credit)
    as python lists of the single environment."""
    n, m = len(cap), len(req)
    visited = [False] * m if visited is None else visited
    credit = [0] * n if credit is None else credit
    r, w, v, c = visit_and_reward(
        torch.tensor([dist], dtype=F64),
        torch.tensor([cap], dtype=F64),
        torch.tensor([req], dtype=F64),
        torch.tensor([visited]),
        torch.tensor([credit]),
        config,
    )
    return r[0].tolist(), w[0].tolist(), v[0].tolist(), c[0].tolist()


def test_defaults_match_the_paper_and_flags_are_off():
    c = RewardConfig()
    assert (c.step, c.completion, c.revisit, c.delta) == (-0.05, 10.0, -0.1, 0.1)
    assert c.step_bonus is False and c.global_bonus is False
    assert (c.team_coef, c.bonus) == (0.2, 5.0)
    g = RewardConfig.global_rewards()
    assert g.step_bonus and g.global_bonus


def test_no_visit_gives_step_penalty_only():
    # Nobody is within 0.1 of anything: every robot -0.05, nothing changes.
    r, w, v, c = run([[0.5, 0.3], [0.2, 0.9]], [0.5, 0.5], [0.4, 0.4], credit=[1, 0])
    assert r == [-0.05, -0.05]
    assert w == [-1, -1]
    assert v == [False, False]
    assert c == [1, 0]


def test_distance_equal_to_delta_is_not_a_visit():
    # Line 9 is strict: d = 0.1 is not < 0.1.
    r, w, v, _ = run([[0.1]], [0.5], [0.4])
    assert r == [-0.05] and w == [-1] and v == [False]


def test_completion_replaces_step_penalty():
    # Robot 0 is 0.05 from unvisited, affordable t0: reward exactly 10 (not 10 - 0.05).
    r, w, v, c = run([[0.05, 0.8], [0.6, 0.7]], [0.5, 0.5], [0.4, 0.4])
    assert r[0] == 10.0
    assert r[1] == -0.05
    assert w == [0, -1]
    assert v == [True, False]
    assert c == [1, 0]


def test_revisit_replaces_step_penalty():
    # Robot 0 within delta of a visited affordable target: exactly -0.1, nothing changes.
    r, w, v, c = run([[0.05, 0.8]], [0.5], [0.4, 0.4], visited=[True, False], credit=[1])
    assert r == [-0.1]
    assert w == [-1, -1]
    assert v == [True, False]
    assert c == [1]


def test_only_closest_affordable_target_is_considered():
    # Robot 0: t0 (visited, affordable) at 0.02, t1 (unvisited, affordable) at 0.05.
    # j* = t0 (closest affordable) -> revisit -0.1; t1 is NOT completed though within delta.
    r, w, v, c = run([[0.02, 0.05]], [0.5], [0.4, 0.4], visited=[True, False])
    assert r == [-0.1]
    assert w == [-1, -1]
    assert v == [True, False]
    assert c == [0]


def test_unaffordable_targets_are_ignored_for_closest():
    # Robot 0 (b = 0.5): t0 needs 0.6 and is at 0.01 (ignored), t1 affordable at 0.05.
    # j* = t1 -> completes it; t0 stays unvisited.
    r, w, v, c = run([[0.01, 0.05]], [0.5], [0.6, 0.4])
    assert r == [10.0]
    assert w == [-1, 0]
    assert v == [False, True]
    assert c == [1]


def test_robot_on_unaffordable_target_gets_step_penalty():
    # Robot 0 (b = 0.5) on t0 (a = 0.6), its only affordable target t1 is far: -0.05.
    # Robot 1 (b = 0.2) affords nothing and sits on t1: -0.05, nothing visited.
    r, w, v, c = run([[0.0, 0.7], [0.9, 0.0]], [0.5, 0.2], [0.6, 0.4])
    assert r == [-0.05, -0.05]
    assert w == [-1, -1]
    assert v == [False, False]
    assert c == [0, 0]


def test_two_robots_on_same_target_lower_index_completes():
    # Both within delta of unvisited t0; robot 1 is even closer, but robots are processed
    # in index order: robot 0 completes (10), robot 1 finds it visited (-0.1).
    r, w, v, c = run([[0.08, 0.9], [0.01, 0.9]], [0.5, 0.5], [0.4, 0.4])
    assert r == [10.0, -0.1]
    assert w == [0, -1]
    assert v == [True, False]
    assert c == [1, 0]


def test_three_robots_two_targets_same_step():
    # Robots 0 and 2 on t1, robot 1 on t0: robot 1 completes t0, robot 0 completes t1,
    # robot 2 pays the revisit penalty.
    r, w, v, c = run([[0.9, 0.05], [0.03, 0.9], [0.9, 0.02]], [0.5, 0.5, 0.5], [0.4, 0.4], credit=[2, 0, 1])
    assert r == [10.0, 10.0, -0.1]
    assert w == [1, 0]
    assert v == [True, True]
    assert c == [3, 1, 1]  # credit counts completions, on top of the given counts


def test_inputs_are_not_modified():
    dist = torch.tensor([[[0.05]]], dtype=F64)
    visited = torch.tensor([[False]])
    credit = torch.tensor([[0]])
    visit_and_reward(dist, torch.tensor([[0.5]], dtype=F64), torch.tensor([[0.4]], dtype=F64), visited, credit)
    assert visited.tolist() == [[False]] and credit.tolist() == [[0]]


def test_batch_environments_are_independent():
    # Env 0: robot 0 completes t0. Env 1: same robot is far -> step penalty.
    r, w, v, c = visit_and_reward(
        torch.tensor([[[0.05, 0.5]], [[0.5, 0.5]]], dtype=F64),
        torch.tensor([[0.5], [0.5]], dtype=F64),
        torch.tensor([[0.4, 0.4], [0.4, 0.4]], dtype=F64),
        torch.zeros(2, 2, dtype=torch.bool),
        torch.zeros(2, 1, dtype=torch.long),
    )
    assert r.tolist() == [[10.0], [-0.05]]
    assert w.tolist() == [[0, -1], [-1, -1]]
    assert v.tolist() == [[True, False], [False, False]]
    assert c.tolist() == [[1], [0]]


# --------------------------------------------------------------------------- step bonus


def test_step_bonus_uses_visited_fraction_after_the_step():
    # 4 targets, t3 already visited, robot 0 completes t0 now -> 2/4 visited after visits.
    # r_team = 0.2 * 0.5 = 0.1: robot 0: 10 + 0.1 = 10.1; robot 1: -0.05 + 0.1 = 0.05.
    cfg = RewardConfig(step_bonus=True)
    r, _, v, _ = run(
        [[0.05, 0.9, 0.9, 0.9], [0.9, 0.9, 0.9, 0.9]],
        [0.5, 0.5],
        [0.4] * 4,
        visited=[False, False, False, True],
        config=cfg,
    )
    assert v == [True, False, False, True]
    assert r == pytest.approx([10.1, 0.05], abs=1e-12)


def test_step_bonus_is_zero_with_nothing_visited_and_off_by_default():
    # Nothing visited: 0.2 * 0 -> only the step penalty.
    r, *_ = run([[0.9, 0.9]], [0.5], [0.4, 0.4], config=RewardConfig(step_bonus=True))
    assert r == [-0.05]
    # Off by default: same 1/4-visited situation with the default config gets no bonus.
    r, *_ = run([[0.9] * 4], [0.5], [0.4] * 4, visited=[True, False, False, False])
    assert r == [-0.05]
    one_of_four = [True, False, False, False]
    r, *_ = run([[0.9] * 4], [0.5], [0.4] * 4, visited=one_of_four, config=RewardConfig(step_bonus=True))
    assert r == pytest.approx([-0.05 + 0.2 * 0.25], abs=1e-12)


def test_step_bonus_not_added_on_terminating_step():
    # 2 targets, t1 visited, robot 0 completes t0: all visited -> terminated, no bonus.
    r, *_ = run([[0.05, 0.9], [0.9, 0.9]], [0.5, 0.5], [0.4, 0.4], visited=[False, True],
                config=RewardConfig(step_bonus=True))
    assert r == [10.0, -0.05]


# --------------------------------------------------------------------------- global bonus


def test_global_bonus_on_the_step_all_are_visited():
    # t1 was completed earlier by robot 1 (C = [0, 1]); robot 0 completes t0 -> C = [1, 1].
    # All visited: robot 0 gets 10 + 5 * 1/2 = 12.5, robot 1 gets -0.05 + 5 * 1/2 = 2.45.
    r, _, v, c = run([[0.05, 0.9], [0.9, 0.9]], [0.5, 0.5], [0.4, 0.4], visited=[False, True], credit=[0, 1],
                     config=RewardConfig(global_bonus=True))
    assert v == [True, True] and c == [1, 1]
    assert r == pytest.approx([12.5, 2.45], abs=1e-12)


def test_global_bonus_share_follows_credit():
    # 3 targets; robot 1 completed two before (C = [0, 2, 0]), robot 0 completes the last.
    # robot 0: 10 + 5/3; robot 1: -0.05 + 10/3; robot 2 (no credit): -0.05 + 0.
    r, *_ = run([[0.05, 0.9, 0.9], [0.9, 0.9, 0.9], [0.9, 0.9, 0.9]], [0.5] * 3, [0.4] * 3,
                visited=[False, True, True], credit=[0, 2, 0], config=RewardConfig(global_bonus=True))
    assert r == pytest.approx([10 + 5 / 3, -0.05 + 10 / 3, -0.05], abs=1e-12)


def test_global_bonus_not_paid_before_all_visited_and_off_by_default():
    # 3 targets, robot 0 completes t0, t2 still open: no bonus -> exactly 10.
    r, *_ = run([[0.05, 0.9, 0.9]], [0.5], [0.4] * 3, visited=[False, True, False], credit=[1],
                config=RewardConfig(global_bonus=True))
    assert r == [10.0]
    # Default config on a terminating step: no bonus either.
    r, *_ = run([[0.05, 0.9], [0.9, 0.9]], [0.5, 0.5], [0.4, 0.4], visited=[False, True], credit=[0, 1])
    assert r == [10.0, -0.05]


def test_global_rewards_variant_terminating_and_non_terminating():
    cfg = RewardConfig.global_rewards()
    # Non-terminating: 1 of 2 visited after the step -> step bonus 0.2 * 0.5 = 0.1, no global.
    r, *_ = run([[0.05, 0.9], [0.9, 0.9]], [0.5, 0.5], [0.4, 0.4], config=cfg)
    assert r == pytest.approx([10.1, 0.05], abs=1e-12)
    # Terminating: no step bonus, global bonus 5 * C/|T| with C = [1, 1] -> [12.5, 2.45].
    r, *_ = run([[0.05, 0.9], [0.9, 0.9]], [0.5, 0.5], [0.4, 0.4], visited=[False, True], credit=[0, 1],
                config=cfg)
    assert r == pytest.approx([12.5, 2.45], abs=1e-12)
