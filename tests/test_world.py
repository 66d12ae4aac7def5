"""The batched continuous world (sim_node.world): MPE integrator values, the arena clamp,
tick-0 visits, per-environment time and termination, and the one-step steering."""

from __future__ import annotations

import pytest
import torch

from sim_node.dynamics import ACTIONS, ContinuousDynamics
from sim_node.scenario import generate_continuous
from sim_node.world import World

F32 = torch.float32
STAY, PX, NX, PY, NY = range(5)
FAR = [0.9, 0.9]  # a target position no test robot gets near


def world(pos, cap, tpos, req, max_steps=50, **kw):
    """A world from per-environment lists: pos [B][N][2], cap [B][N], tpos [B][M][2], req [B][M]."""
    return World(
        positions=torch.tensor(pos, dtype=F32),
        capabilities=torch.tensor(cap, dtype=F32),
        target_positions=torch.tensor(tpos, dtype=F32),
        requirements=torch.tensor(req, dtype=F32),
        max_steps=max_steps,
        **kw,
    )


def act(*rows):
    return torch.tensor(rows, dtype=torch.long)


def close(actual, expected):
    torch.testing.assert_close(actual, torch.tensor(expected, dtype=actual.dtype), rtol=0, atol=1e-6)


def assert_pos(w, expected):
    torch.testing.assert_close(w.positions, torch.tensor(expected, dtype=F32), rtol=0, atol=1e-6)


def test_action_table():
    assert ACTIONS.tolist() == [[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]]


def test_plus_x_from_rest_follows_mpe_integrator():
    w = world([[[0.0, 0.0]]], [[0.5]], [[FAR]], [[0.4]])
    # step 1, +x: vel = 0.75 * 0 + 5 * 1 * 0.1 = 0.5;   pos = 0 + 0.5 * 0.1 = 0.05
    w.step(act([PX]))
    assert_pos(w, [[[0.05, 0.0]]])
    torch.testing.assert_close(w.velocities, torch.tensor([[[0.5, 0.0]]]))
    # step 2, +x: vel = 0.75 * 0.5 + 0.5 = 0.875;       pos = 0.05 + 0.0875 = 0.1375
    w.step(act([PX]))
    assert_pos(w, [[[0.1375, 0.0]]])
    # step 3, stay: vel = 0.75 * 0.875 = 0.65625;       pos = 0.1375 + 0.065625 = 0.203125
    w.step(act([STAY]))
    assert_pos(w, [[[0.203125, 0.0]]])
    torch.testing.assert_close(w.prev_positions, torch.tensor([[[0.1375, 0.0]]]), rtol=0, atol=1e-6)


def test_commands_are_clamped_to_unit_range():
    # A command of (2, -3) acts like (1, -1): vel = (0.5, -0.5), pos = (0.05, -0.05).
    w = world([[[0.0, 0.0]]], [[0.5]], [[FAR]], [[0.4]])
    w.step(torch.tensor([[[2.0, -3.0]]]))
    assert_pos(w, [[[0.05, -0.05]]])


def test_arena_edge_clamps_position_and_zeroes_velocity_into_wall():
    # Robot 0 at (0.98, 0.2) pushes +x: 0.98 + 0.05 = 1.03 -> clamped to 1.0, vel.x -> 0.
    # Robot 1 at (0.3, -0.99) pushes -y: -0.99 - 0.05 = -1.04 -> clamped to -1.0, vel.y -> 0.
    w = world([[[0.98, 0.2], [0.3, -0.99]]], [[0.5, 0.5]], [[[-0.9, 0.9]]], [[0.4]])
    w.step(act([PX, NY]))
    assert_pos(w, [[[1.0, 0.2], [0.3, -1.0]]])
    assert w.velocities.tolist() == [[[0.0, 0.0], [0.0, 0.0]]]
    # Pushing on into the wall keeps it there.
    w.step(act([PX, NY]))
    assert_pos(w, [[[1.0, 0.2], [0.3, -1.0]]])
    # Moving away starts from zero velocity: vel = -0.5 -> x = 1.0 - 0.05 = 0.95
    # (had the velocity been kept, 0.75*0.5 - 0.5 = -0.125 -> 0.9875).
    w.step(act([NX, PY]))
    assert_pos(w, [[[0.95, 0.2], [0.3, -0.95]]])


def test_clamp_keeps_the_tangential_velocity():
    # Robot at (0.99, 0) moving +x and +y for one step with the command (1, 1):
    # x: 0.99 + 0.05 -> 1.0 (vel.x = 0); y: 0 + 0.05 (vel.y = 0.5 kept).
    w = world([[[0.99, 0.0]]], [[0.5]], [[[-0.9, 0.9]]], [[0.4]])
    w.step(torch.tensor([[[1.0, 1.0]]]))
    assert_pos(w, [[[1.0, 0.05]]])
    torch.testing.assert_close(w.velocities, torch.tensor([[[0.0, 0.5]]]))


def test_tick_zero_visit_under_a_start_position():
    # Robot 0 starts 0.02 from t0 (affordable): visited at construction, tick 0, by robot 0.
    # Robot 1 starts on t1 but cannot afford it (b = 0.3 < 0.6): t1 stays open.
    w = world([[[0.5, 0.5], [-0.5, -0.5]]], [[0.8, 0.3]], [[[0.52, 0.5], [-0.5, -0.5], FAR]], [[0.4, 0.6, 0.4]])
    assert w.visited.tolist() == [[True, False, False]]
    assert w.visited_by.tolist() == [[0, -1, -1]]
    assert w.visit_tick.tolist() == [[0, -1, -1]]
    assert w.credit.tolist() == [[1, 0]]
    assert w.t.tolist() == [0] and w.done.tolist() == [False]
    # No completion reward is ever paid for it: staying on it is a revisit (-0.1).
    res = w.step(act([STAY, STAY]))
    close(res.rewards, [[-0.1, -0.05]])
    assert res.winner.tolist() == [[-1, -1, -1]]
    assert w.visit_tick.tolist() == [[0, -1, -1]]


def test_visit_tick_records_the_step():
    # Robot at (0, 0) with t0 at (0.13, 0): step 1 -> 0.05 (d 0.08 < 0.1) -> visit at tick 1.
    w = world([[[0.0, 0.0]]], [[0.5]], [[[0.13, 0.0], FAR]], [[0.4, 0.4]])
    res = w.step(act([PX]))
    assert res.rewards.tolist() == [[10.0]]
    assert res.winner.tolist() == [[0, -1]]
    assert w.visit_tick.tolist() == [[1, -1]]
    assert w.visited_by.tolist() == [[0, -1]]
    assert res.done.tolist() == [False]


def test_all_visited_at_tick_zero_is_done_and_frozen():
    w = world([[[0.2, 0.2]]], [[0.5]], [[[0.2, 0.25]]], [[0.4]])
    assert w.done.tolist() == [True]
    res = w.step(act([PX]))
    assert res.rewards.tolist() == [[0.0]]
    assert w.t.tolist() == [0]
    assert_pos(w, [[[0.2, 0.2]]])


def test_done_at_max_steps():
    w = world([[[0.0, 0.0]]], [[0.5]], [[FAR]], [[0.4]], max_steps=3)
    for expected in (False, False, True):
        res = w.step(act([STAY]))
        assert res.done.tolist() == [expected]
        close(res.rewards, [[-0.05]])
    assert w.t.tolist() == [3]
    # A further step does nothing: time, position and velocity frozen, reward 0.
    res = w.step(act([PX]))
    assert w.t.tolist() == [3]
    assert res.rewards.tolist() == [[0.0]]
    assert_pos(w, [[[0.0, 0.0]]])
    assert w.velocities.tolist() == [[[0.0, 0.0]]]


def test_done_environment_freezes_while_others_continue():
    # Env 0: robot at (0, 0), its only target at (0.12, 0): step 1 -> 0.05, d 0.07 -> done.
    # Env 1: same robot, target far -> runs on.
    w = world([[[0.0, 0.0]], [[0.0, 0.0]]], [[0.5], [0.5]], [[[0.12, 0.0]], [FAR]], [[0.4], [0.4]])
    res = w.step(act([PX], [PX]))
    assert res.done.tolist() == [True, False]
    close(res.rewards, [[10.0], [-0.05]])
    res = w.step(act([PX], [PX]))
    assert res.done.tolist() == [True, False]
    close(res.rewards, [[0.0], [-0.05]])
    assert res.winner.tolist() == [[-1], [-1]]
    assert w.t.tolist() == [1, 2]
    # Env 0 frozen at 0.05 with its velocity 0.5; env 1 moved on to 0.1375.
    assert_pos(w, [[[0.05, 0.0]], [[0.1375, 0.0]]])
    torch.testing.assert_close(w.velocities[0], torch.tensor([[0.5, 0.0]]))
    torch.testing.assert_close(w.prev_positions[0], torch.tensor([[0.0, 0.0]]))


def test_per_environment_max_steps():
    w = world([[[0.0, 0.0]], [[0.0, 0.0]]], [[0.5], [0.5]], [[FAR], [FAR]], [[0.4], [0.4]],
              max_steps=torch.tensor([1, 3]))
    dones = [w.step(act([STAY], [STAY])).done.tolist() for _ in range(4)]
    assert dones == [[True, False], [True, False], [True, True], [True, True]]
    assert w.t.tolist() == [1, 3]


def test_index_actions_and_float_commands_are_identical():
    sc = generate_continuous(4, 4, seed=11, max_steps=30)
    a = World.from_scenarios([sc, generate_continuous(4, 4, seed=12, max_steps=30)])
    b = World.from_scenarios([sc, generate_continuous(4, 4, seed=12, max_steps=30)])
    c = World.from_scenarios([sc, generate_continuous(4, 4, seed=12, max_steps=30)])
    g = torch.Generator().manual_seed(0)
    total = torch.zeros(2, 4)
    for _ in range(30):
        idx = torch.randint(0, 5, (2, 4), generator=g)
        ra = a.step(idx)
        rb = b.step(ACTIONS[idx])
        rc = c.step(idx.to(torch.int32))
        for r in (rb, rc):
            assert torch.equal(ra.rewards, r.rewards)
            assert torch.equal(ra.winner, r.winner)
            assert torch.equal(ra.done, r.done)
        total += ra.rewards
    for other in (b, c):
        assert torch.equal(a.positions, other.positions)
        assert torch.equal(a.velocities, other.velocities)
        assert torch.equal(a.visited, other.visited)
        assert torch.equal(a.credit, other.credit)
    # The robots did move (the comparison is not between two idle worlds).
    start = World.from_scenarios([sc, generate_continuous(4, 4, seed=12)]).positions
    assert not torch.allclose(a.positions, start)


def test_from_scenarios_copies_the_scenario_and_rejects_mixed_shapes():
    sc = generate_continuous(3, 2, seed=5, max_steps=17)
    w = World.from_scenarios([sc])
    close(w.positions[0], [[r.x, r.y] for r in sc.robots])
    close(w.capabilities[0], [r.capability for r in sc.robots])
    close(w.target_positions[0], [[t.x, t.y] for t in sc.targets])
    close(w.requirements[0], [t.requirement for t in sc.targets])
    assert w.max_steps.tolist() == [17]
    with pytest.raises(ValueError, match="one team and target count"):
        World.from_scenarios([sc, generate_continuous(3, 3, seed=5)])


# --------------------------------------------------------------------------- steering


def steer(pos, prev, goal, has_goal=True):
    return ContinuousDynamics.steer(
        torch.tensor([[pos]], dtype=F32),
        torch.tensor([[prev]], dtype=F32),
        torch.tensor([[goal]], dtype=F32),
        torch.tensor([[has_goal]]),
    ).item()


def test_steer_from_rest_moves_toward_goal():
    assert steer([0, 0], [0, 0], [0, 0.5]) == PY
    assert steer([0, 0], [0, 0], [-0.5, 0.1]) == NX
    assert steer([0, 0], [0, 0], [0.3, -0.6]) == NY


def test_steer_brakes_instead_of_overshooting():
    # Robot at 0 moving +x at 1.0 (it came from -0.1 last tick); goal at x = 0.04, ahead.
    # Next x for each action (vel' = 0.75 * 1 + 0.5 * u, x' = 0.1 * vel'):
    #   stay 0.075 (|.-0.04| = 0.035), +x 0.125 (0.085), -x 0.025 (0.015),
    #   +y/-y x 0.075 with y +-0.05 (0.061)  -> -x although the goal lies in +x.
    assert steer([0, 0], [-0.1, 0], [0.04, 0]) == NX


def test_steer_coasts_when_velocity_carries_it_to_goal():
    # Same motion, goal at x = 0.075: stay lands on it (0), -x at 0.025 (0.05), +x 0.125.
    assert steer([0, 0], [-0.1, 0], [0.075, 0]) == STAY


def test_steer_without_goal_stays():
    assert steer([0, 0], [0, 0], [0.5, 0], has_goal=False) == STAY


def test_steer_batched_rows_are_independent():
    pos = torch.tensor([[[0.0, 0.0], [0.0, 0.0]]])
    prev = torch.tensor([[[-0.1, 0.0], [0.0, 0.0]]])
    goals = torch.tensor([[[0.04, 0.0], [0.0, -0.5]]])
    out = ContinuousDynamics.steer(pos, prev, goals, torch.tensor([[True, True]]))
    assert out.tolist() == [[NX, NY]]
