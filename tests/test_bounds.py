"""Makespan bounds (policies.bounds): the reach formula against the world's own motion, the
lower bound against every action sequence of small cases and against every policy's
episodes, the plan executed in the world as an upper bound."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from policies.bounds import (
    RouteFollower,
    distance_to_disk,
    lower_bound,
    nested_problems,
    reach,
    scenario_instance,
    ticks_from_rest,
    upper_bound,
)
from policies.registry import make_policy
from sim_node.dynamics import ACTIONS, ContinuousDynamics
from sim_node.episode import rollout_batch
from sim_node.rewards import VISIT_RADIUS
from sim_node.scenario import RobotSpec, Scenario, TargetSpec, generate_continuous
from sim_node.world import make_world


def one_robot(start, targets, capability=1.0) -> Scenario:
    return Scenario(
        "continuous", (RobotSpec("robot_0", *start, capability),), tuple(TargetSpec(x, y, 0.5) for x, y in targets)
    )


def every_sequence(start, ticks: int):
    """Positions [5^ticks, ticks + 1, 2] of a robot at rest at `start` under every sequence
    of the five actions (the world's own integrator, the arena's walls included)."""
    pos = torch.tensor(np.array([start]), dtype=torch.float32)
    vel = torch.zeros(1, 2)
    path = [pos]
    for _ in range(ticks):
        count = pos.shape[0]
        pos, vel = ContinuousDynamics.integrate(
            pos.repeat_interleave(5, 0), vel.repeat_interleave(5, 0), ACTIONS.repeat(count, 1)
        )
        path = [p.repeat_interleave(5, 0) for p in path] + [pos]
    return torch.stack(path, 1)


def fewest_ticks(start, targets, most: int = 8) -> int | None:
    """The fewest ticks in which some action sequence comes within the visit radius of each
    target in turn, in any order, one visit a tick (None: not within `most`)."""
    paths = every_sequence(start, most)  # [S, T + 1, 2]
    goal = torch.tensor(np.array(targets), dtype=torch.float32)
    near = (paths.unsqueeze(2) - goal.view(1, 1, -1, 2)).norm(dim=-1) < VISIT_RADIUS  # [S, T + 1, M]
    best = None
    for order in itertools.permutations(range(len(targets))):
        # earliest tick of each visit in order, strictly later than the one before
        t = torch.full((paths.shape[0],), -1)
        for j in order:
            later = torch.arange(most + 1).view(1, -1) > t.view(-1, 1)
            hit = near[:, :, j] & later
            t = torch.where(hit.any(1), hit.float().argmax(1), torch.full_like(t, most + 10))
        done = t[t <= most]
        if len(done):
            best = int(done.min()) if best is None else min(best, int(done.min()))
    return best


def test_reach_is_the_worlds_full_thrust():
    pos, vel = torch.full((1, 1, 2), -1.0), torch.zeros(1, 1, 2)
    for t in range(1, 12):  # 1.88 arena units, inside the far wall
        pos, vel = ContinuousDynamics.integrate(pos, vel, ACTIONS[1].view(1, 1, 2))
        assert float(pos[0, 0, 0]) + 1.0 == pytest.approx(float(reach(t)), abs=1e-5)
    assert ticks_from_rest(reach(7)) == 7 and ticks_from_rest(reach(7) + 1e-3) == 8


def test_distance_to_disk_is_the_nearest_point_of_the_disk():
    rng = np.random.default_rng(0)
    angles = np.linspace(0, 2 * np.pi, 20_001)
    for _ in range(30):
        offset, r = rng.uniform(-1, 1, 2), rng.uniform(0.05, 0.3)
        points = offset[None, :] + r * np.stack([np.cos(angles), np.sin(angles)], 1)  # the disk's rim
        inside = np.linalg.norm(offset) <= r
        for actions, order in (("discrete", 1), ("box", np.inf)):
            truth = 0.0 if inside else np.linalg.norm(points, ord=order, axis=1).min()
            assert float(distance_to_disk(offset, r, actions)) == pytest.approx(truth, abs=1e-4)
            assert float(distance_to_disk(torch.tensor(offset), r, actions)) == pytest.approx(truth, abs=1e-4)


@pytest.mark.parametrize("case", range(12))
def test_no_action_sequence_beats_the_lower_bound(case):
    rng = np.random.default_rng(case)
    start = rng.uniform(-0.3, 0.3, 2)
    targets = [start + rng.uniform(-0.25, 0.25, 2) for _ in range(1 + case % 2)]
    truth = fewest_ticks(start, targets)
    bound = lower_bound(one_robot(start, targets)).lower
    assert truth is not None and bound <= truth


def test_the_bound_is_exact_for_one_robot_along_an_axis():
    for distance in (0.05, 0.3, 0.5, 0.9):
        s = one_robot((-0.8, 0.1), [(-0.8 + distance, 0.1)])
        bound = lower_bound(s)
        assert bound.exact
        assert bound.lower == fewest_ticks((-0.8, 0.1), [(-0.8 + distance, 0.1)])
        assert int(upper_bound([s], [bound.routes])[0]) == bound.lower  # full thrust, no braking


def test_nested_problems_hold_only_targets_no_other_robot_can_do():
    rng = np.random.default_rng(3)
    caps, reqs = rng.uniform(0.3, 1.0, 6), rng.uniform(0.3, 0.9, 9)
    problems = list(nested_problems(caps, reqs))
    assert len(problems[-1][0]) == 6 and len(problems[-1][1]) == 9  # the whole problem last
    for rows, cols in problems:
        others = np.setdiff1d(np.arange(6), rows)
        assert all(not (caps[others] >= reqs[j]).any() for j in cols)


def test_every_policy_and_the_executed_plan_take_at_least_the_bound():
    for n, m, count in ((5, 5, 30), (3, 6, 15), (8, 8, 5)):
        scenarios = [generate_continuous(n, m, seed=70_000 + k) for k in range(count)]
        bounds = [lower_bound(s) for s in scenarios]
        lower = torch.tensor([b.lower for b in bounds])
        upper = upper_bound(scenarios, [b.routes for b in bounds])
        assert bool((upper >= lower).all())
        assert bool((upper <= 200).all())
        for name, values in (("greedy", {}), ("affordance", {}), ("mappo", {"checkpoint": _shipped()})):
            policy = make_policy(name, values)
            stats = rollout_batch(scenarios, policy.act, compact=True)
            assert bool((stats["steps"] >= lower).all()), name


def test_a_tighter_action_set_gives_a_tighter_bound():
    for k in range(10):
        s = generate_continuous(4, 4, seed=80_000 + k)
        assert lower_bound(s, actions="box").lower <= lower_bound(s).lower
    inst = scenario_instance(generate_continuous(4, 4, seed=1))
    assert (inst.d_rt >= 0).all() and (np.diag(inst.d_tt) == 0).all()


def test_the_route_follower_plays_its_routes():
    s = one_robot((-0.5, -0.5), [(0.5, -0.5), (0.5, 0.5)])
    world = make_world([s])
    follower = RouteFollower([[[1, 0]]])  # the far one first
    while not bool(world.done.all()):
        world.step(follower.act(world.view()))
    assert world.visit_tick[0, 1] < world.visit_tick[0, 0]


def _shipped() -> str:
    from pathlib import Path

    return str(Path(__file__).resolve().parents[1] / "policies" / "checkpoints" / "affordance_mappo.pt")
