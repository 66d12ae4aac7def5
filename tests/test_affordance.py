"""Algorithm 1 (policies.affordance) on hand-worked cases, one branch per test, and the
two goal-choosing heuristics built on it (policies.heuristics).

Every expected value is computed by hand in the comment beside it. Most cases use two
targets: target 0 is the one the branch under test touches, target 1 is a reference the
branch leaves alone, so the normalised vector [a0, a1] / (a0 + a1) exposes the factor.
"""

from __future__ import annotations

import math

import pytest
import torch

from policies.affordance import DELTA, RHO, affordance
from policies.heuristics import AffordanceHeuristic, Greedy
from sim_node.world import TeamView

F64 = torch.float64


def aff(pos, cap, tpos, req, visited=None, **kw):
    """Batch-1 call; returns the [N, M] matrix (row i = ego i)."""
    m = len(req)
    visited = [False] * m if visited is None else visited
    out = affordance(
        torch.tensor([pos], dtype=F64),
        torch.tensor([cap], dtype=F64),
        torch.tensor([tpos], dtype=F64),
        torch.tensor([req], dtype=F64),
        torch.tensor([visited], dtype=torch.bool),
        **kw,
    )
    assert out.shape == (1, len(cap), m)
    return out[0]


def close(actual, expected):
    torch.testing.assert_close(actual, torch.tensor(expected, dtype=F64), rtol=1e-9, atol=1e-12)


def test_defaults():
    # rho defaults to the arena diagonal 2*sqrt(2), delta to the visit radius 0.1.
    assert pytest.approx(2 * math.sqrt(2)) == RHO
    assert pytest.approx(0.1) == DELTA


# --------------------------------------------------------------------------- ego terms


def test_base_affordance_and_normalisation_single_robot():
    # One robot at the origin, b = 0.6.
    # t0 at (0.5, 0),  a = 0.3: beta = 2, d = 0.5  -> alpha = 4
    # t1 at (0, 0.6),  a = 0.6: beta = 1, d = 0.6  -> alpha = 1/0.6 = 5/3
    # t2 at (-0.3, 0), a = 0.6: beta = 1, d = 0.3  -> alpha = 1/0.3 = 10/3
    # sum = 4 + 5/3 + 10/3 = 9  ->  [4/9, 5/27, 10/27]
    out = aff([[0, 0]], [0.6], [[0.5, 0], [0, 0.6], [-0.3, 0]], [0.3, 0.6, 0.6])
    close(out[0], [4 / 9, 5 / 27, 10 / 27])


def test_visited_target_is_zero():
    # Robot at origin, b = 0.8.
    # t0 at (0.5, 0),  a = 0.4: beta = 2, d = 0.5  -> alpha = 4
    # t1 at (0, 0.25), a = 0.8: beta = 1, d = 0.25 -> alpha = 4, unless visited
    unvisited = aff([[0, 0]], [0.8], [[0.5, 0], [0, 0.25]], [0.4, 0.8])
    close(unvisited[0], [0.5, 0.5])  # 4 / 8 each
    visited = aff([[0, 0]], [0.8], [[0.5, 0], [0, 0.25]], [0.4, 0.8], visited=[False, True])
    close(visited[0], [1.0, 0.0])  # [4, 0] / 4


def test_unaffordable_target_is_zero():
    # Robot at origin, b = 0.5.
    # t0 at (0.5, 0), a = 0.25: beta = 2, d = 0.5 -> alpha = 4
    # t1 at (0.2, 0), a = 0.6 > b: skipped (line 8) although it is closer -> 0
    out = aff([[0, 0]], [0.5], [[0.5, 0], [0.2, 0]], [0.25, 0.6])
    close(out[0], [1.0, 0.0])


def test_capability_equal_to_requirement_is_affordable():
    # b = a = 0.5 is not "b < a", so the target counts.
    # t0 at (0.5, 0), a = 0.25: beta = 2, d = 0.5  -> alpha = 4
    # t1 at (0.25, 0), a = 0.5: beta = 1, d = 0.25 -> alpha = 4   -> [0.5, 0.5]
    out = aff([[0, 0]], [0.5], [[0.5, 0], [0.25, 0]], [0.25, 0.5])
    close(out[0], [0.5, 0.5])


def test_delta_clamps_ego_distance():
    # Robot at origin, b = 1.
    # t0 at (0.05, 0), a = 0.5: beta = 2, d = 0.05 < delta -> d = 0.1, alpha = 20
    #   (unclamped it would be 40 and the result 40/42.5)
    # t1 at (0.4, 0),  a = 1.0: beta = 1, d = 0.4 -> alpha = 2.5
    # sum 22.5 -> [20/22.5, 2.5/22.5] = [8/9, 1/9]
    out = aff([[0, 0]], [1.0], [[0.05, 0], [0.4, 0]], [0.5, 1.0])
    close(out[0], [8 / 9, 1 / 9])


def test_delta_parameter_is_used():
    # Same case with delta = 0.2: t0 d = 0.05 -> 0.2, alpha = 2/0.2 = 10; t1 still 2.5
    # (0.4 > delta). sum 12.5 -> [0.8, 0.2]
    out = aff([[0, 0]], [1.0], [[0.05, 0], [0.4, 0]], [0.5, 1.0], delta=0.2)
    close(out[0], [0.8, 0.2])


def test_ego_on_target_is_finite():
    # d = 0 -> clamped to delta: t0 alpha = (1/0.5)/0.1 = 20, t1 at (0.4, 0) a = 1 -> 2.5
    out = aff([[0, 0]], [1.0], [[0, 0], [0.4, 0]], [0.5, 1.0])
    assert torch.isfinite(out).all()
    close(out[0], [8 / 9, 1 / 9])


# --------------------------------------------------------------------------- teammates


def test_better_suited_teammate_inside_rho_reduces_line_26():
    # rho = 1. Ego 0 at (0,0), b = 0.4; teammate 1 at (1, 0.5), b = 0.8.
    # t0 at (1, 0), a = 0.4: ego beta = 1, d = 1 -> alpha = 1.
    #   teammate: d_m0 = 0.5 < 1, b_m = 0.8 >= 0.4, beta_m = 2 > 1 -> line 26:
    #   factor (0.5/1) * (1/2) = 0.25 -> alpha0 = 0.25
    #   (line 28's formula would give 0.5 * (1 + (1-2)) = 0: a different answer)
    # t1 at (-0.5, 0), a = 0.4: ego beta = 1, d = 0.5 -> alpha = 2;
    #   teammate d_m1 = sqrt(1.5^2 + 0.5^2) = 1.58 >= 1: no effect.
    # sum 2.25 -> [1/9, 8/9]
    out = aff([[0, 0], [1, 0.5]], [0.4, 0.8], [[1, 0], [-0.5, 0]], [0.4, 0.4], rho=1.0)
    close(out[0], [1 / 9, 8 / 9])


def test_less_suited_teammate_inside_rho_adjusts_line_28():
    # rho = 1. Ego 0 at (0,0), b = 0.6; teammate 1 at (1, 0.25), b = 0.4. Both a = 0.2.
    # t0 at (1, 0): ego beta = 3, d = 1 -> alpha = 3.
    #   teammate: d_m0 = 0.25 < 1, 0.4 >= 0.2, beta_m = 2 <= 3 -> line 28:
    #   factor (0.25/1) * (1 + (3 - 2)) = 0.5 -> alpha0 = 1.5
    #   (line 26's formula would give 0.25 * 3/2 = 0.375: a different answer)
    # t1 at (-0.5, 0): ego beta = 3, d = 0.5 -> alpha = 6;
    #   teammate d_m1 = sqrt(1.5^2 + 0.25^2) = 1.52 >= 1: no effect.
    # sum 7.5 -> [0.2, 0.8]
    out = aff([[0, 0], [1, 0.25]], [0.6, 0.4], [[1, 0], [-0.5, 0]], [0.2, 0.2], rho=1.0)
    close(out[0], [0.2, 0.8])


def test_line_28_can_raise_affordance():
    # rho = 1. As above but teammate at (1, 0.75): factor (0.75/1) * (1 + 1) = 1.5 > 1
    # -> alpha0 = 3 * 1.5 = 4.5. t1: teammate d = sqrt(2.25 + 0.5625) = 1.68 >= 1 -> 6.
    # sum 10.5 -> [3/7, 4/7]
    out = aff([[0, 0], [1, 0.75]], [0.6, 0.4], [[1, 0], [-0.5, 0]], [0.2, 0.2], rho=1.0)
    close(out[0], [3 / 7, 4 / 7])


def test_teammate_outside_rho_has_no_effect():
    # The line-26 case with rho = 0.3: d_m0 = 0.5 >= 0.3, so ego keeps alpha0 = 1,
    # alpha1 = 2 -> [1/3, 2/3].
    out = aff([[0, 0], [1, 0.5]], [0.4, 0.8], [[1, 0], [-0.5, 0]], [0.4, 0.4], rho=0.3)
    close(out[0], [1 / 3, 2 / 3])


def test_teammate_exactly_at_rho_has_no_effect():
    # Line 22 is strict: d_m0 = 0.5 = rho is not a neighbour -> [1/3, 2/3] as above.
    out = aff([[0, 0], [1, 0.5]], [0.4, 0.8], [[1, 0], [-0.5, 0]], [0.4, 0.4], rho=0.5)
    close(out[0], [1 / 3, 2 / 3])


def test_teammate_inside_rho_that_cannot_afford_has_no_effect():
    # rho = 1. Ego 0 at (0,0), b = 0.8; teammate 1 at (1, 0.25), b = 0.3 < a = 0.4.
    # t0 at (1, 0): beta = 2, d = 1 -> alpha = 2; the teammate is near (0.25) but
    #   cannot afford it -> no factor (were it applied: 0.25 * (1 + 2 - 0.75) = 0.5625).
    # t1 at (-0.5, 0): beta = 2, d = 0.5 -> alpha = 4.   -> [1/3, 2/3]
    out = aff([[0, 0], [1, 0.25]], [0.8, 0.3], [[1, 0], [-0.5, 0]], [0.4, 0.4], rho=1.0)
    close(out[0], [1 / 3, 2 / 3])
    # The incapable teammate's own row is all zero (it can afford nothing).
    close(out[1], [0.0, 0.0])


def test_two_teammates_multiply():
    # rho = 1. Ego 0 at (0,0), b = 0.6; all a = 0.2, so beta_0 = 3.
    # t0 at (1, 0): ego d = 1 -> alpha = 3.
    #   teammate 1 at (1, 0.5),   b = 0.8, beta = 4 > 3: line 26, (0.5/1)*(3/4)   = 0.375
    #   teammate 2 at (1, -0.75), b = 0.4, beta = 2 <= 3: line 28, (0.75/1)*(1+1) = 1.5
    #   alpha0 = 3 * 0.375 * 1.5 = 1.6875
    # t1 at (-0.5, 0): ego d = 0.5 -> alpha = 6; teammates at 1.58 and 1.68 >= 1: none.
    # sum 7.6875 -> [1.6875, 6] / 7.6875
    out = aff(
        [[0, 0], [1, 0.5], [1, -0.75]],
        [0.6, 0.8, 0.4],
        [[1, 0], [-0.5, 0]],
        [0.2, 0.2],
        rho=1.0,
    )
    close(out[0], [1.6875 / 7.6875, 6 / 7.6875])


def test_teammate_distance_is_not_clamped_teammate_on_target_zeroes():
    # Docstring reading: the delta clamp is for the ego only, so a capable teammate
    # standing on t0 (d_m0 = 0) gives factor 0 -> alpha0 = 0; t1 keeps its value.
    # Ego at (0,0), b = 0.4; teammate at t0 = (1, 0), b = 0.8; t1 at (-0.5, 0), rho = 1:
    # teammate to t1 = 1.5 >= 1 -> alpha1 = 1/0.5 = 2 -> [0, 1]
    out = aff([[0, 0], [1, 0]], [0.4, 0.8], [[1, 0], [-0.5, 0]], [0.4, 0.4], rho=1.0)
    close(out[0], [0.0, 1.0])


def test_teammate_rows_use_their_own_perspective():
    # Row 1 of the line-26 case (rho = 1): ego is robot 1 at (1, 0.5), b = 0.8.
    # t0 at (1, 0): beta = 2, d = 0.5 -> alpha = 4; robot 0 is at d = 1 = rho: no effect.
    # t1 at (-0.5, 0): beta = 2, d = sqrt(2.5) -> alpha = 2/sqrt(2.5);
    #   robot 0: d = 0.5 < 1, able, beta 1 <= 2 -> line 28 (0.5)*(1 + 1) = 1 -> unchanged.
    out = aff([[0, 0], [1, 0.5]], [0.4, 0.8], [[1, 0], [-0.5, 0]], [0.4, 0.4], rho=1.0)
    a1 = 2 / math.sqrt(2.5)
    close(out[1], [4 / (4 + a1), a1 / (4 + a1)])


def test_distances_argument_replaces_euclidean():
    # Everyone at the origin, but the given distances say: ego 0 is 0.5 from t0 and 0.25
    # from t1; teammate 1 (b = 0.8) is 0.5 from t0 and 3 from t1. rho = 1, a = 0.4.
    # ego: t0 beta 1 / 0.5 = 2, teammate line 26 (0.5)*(1/2) = 0.25 -> 0.5
    #      t1 beta 1 / 0.25 = 4, teammate at 3 >= 1 -> 4.   -> [0.5, 4] / 4.5 = [1/9, 8/9]
    dist = torch.tensor([[[0.5, 0.25], [0.5, 3.0]]], dtype=F64)
    zeros = torch.zeros(1, 2, 2, dtype=F64)
    out = affordance(
        zeros,
        torch.tensor([[0.4, 0.8]], dtype=F64),
        zeros,
        torch.tensor([[0.4, 0.4]], dtype=F64),
        torch.zeros(1, 2, dtype=torch.bool),
        rho=1.0,
        distances=dist,
    )
    close(out[0, 0], [1 / 9, 8 / 9])


# --------------------------------------------------------------------------- normalisation


def test_rows_sum_to_one_when_positive_and_all_zero_row_stays_zero():
    # Robot 0 (b = 0.3) affords nothing (a = 0.5, 0.6): its row stays exactly zero, no NaN.
    # Robot 1 (b = 0.9) affords both: its row sums to 1.
    out = aff([[0, 0], [0.3, 0.2]], [0.3, 0.9], [[0.5, 0.5], [-0.4, 0.1]], [0.5, 0.6])
    assert torch.equal(out[0], torch.zeros(2, dtype=F64))
    assert out[1].sum().item() == pytest.approx(1.0)
    assert (out[1] > 0).all()


def test_all_visited_gives_zero_vector():
    out = aff([[0, 0], [0.3, 0.2]], [0.7, 0.9], [[0.5, 0.5], [-0.4, 0.1]], [0.5, 0.6], visited=[True, True])
    assert torch.equal(out, torch.zeros(2, 2, dtype=F64))


def test_random_instances_normalised_and_nonnegative():
    g = torch.Generator().manual_seed(0)
    b, n, m = 64, 5, 7
    pos = torch.rand(b, n, 2, generator=g) * 2 - 1
    cap = 0.3 + 0.7 * torch.rand(b, n, generator=g)
    tpos = torch.rand(b, m, 2, generator=g) * 2 - 1
    req = 0.3 + 0.7 * torch.rand(b, m, generator=g)
    visited = torch.rand(b, m, generator=g) < 0.3
    out = affordance(pos, cap, tpos, req, visited)
    assert (out >= 0).all() and torch.isfinite(out).all()
    able = (cap.unsqueeze(-1) >= req.unsqueeze(1)) & ~visited.unsqueeze(1)
    assert torch.equal(out > 0, able)  # positive exactly where affordable and unvisited
    sums = out.sum(-1)
    has = able.any(-1)
    torch.testing.assert_close(sums[has], torch.ones_like(sums[has]))
    assert torch.equal(sums[~has], torch.zeros_like(sums[~has]))


@pytest.mark.parametrize("case", ["underflow", "overflow"])
def test_a_hundred_teammates_factors_stay_in_float32_range(case, monkeypatch):
    """With ~100 robots the float32 product of the teammates' factors leaves the float
    range: far teammates' factors are below 1 (a product under 1e-45: an all-zero vector
    for an able robot), much less suited ones' up to 1 + beta (a product over 3e38: inf,
    then NaN). Those rows are summed in logs: positive exactly where affordable and open,
    and equal to the float64 product, which stays in range here."""
    import policies.affordance as algorithm_1
    from sim_node.scenario import generate_continuous

    if case == "underflow":
        s = generate_continuous(100, 200, seed=1003)
        pos, cap = [[[r.x, r.y] for r in s.robots]], [[r.capability for r in s.robots]]
        tpos, req = [[[t.x, t.y] for t in s.targets]], [[t.requirement for t in s.targets]]
    else:  # robot 0 (b = 1) near two targets, among 99 teammates of b = 0.12 far from them
        g = torch.Generator().manual_seed(5)
        angle = torch.rand(100, generator=g) * 2 * math.pi
        radius = torch.cat([torch.tensor([0.3]), 1.5 + 0.5 * torch.rand(99, generator=g)])
        pos, cap = [torch.stack([radius * angle.cos(), radius * angle.sin()], -1).tolist()], [[1.0] + [0.12] * 99]
        tpos, req = [[[0.0, 0.0], [0.05, 0.0]]], [[0.1, 0.1]]
    visited = torch.rand(1, len(req[0]), generator=torch.Generator().manual_seed(1)) < 0.3
    f32, f64 = ([torch.tensor(x, dtype=dt) for x in (pos, cap, tpos, req)] for dt in (torch.float32, F64))
    able = (f64[1].unsqueeze(-1) >= f64[3].unsqueeze(1)) & ~visited.unsqueeze(1)
    exact = affordance(*f64, visited)
    assert torch.isfinite(exact).all() and torch.equal(exact > 0, able)  # float64: in range here

    out = affordance(*f32, visited)
    assert torch.isfinite(out).all() and torch.equal(out > 0, able)
    torch.testing.assert_close(out.double(), exact, rtol=1e-4, atol=1e-5)
    # Compiled (the training world, afford bench env), the product is taken in float64 instead:
    # one graph, the same vectors (the eager backend traces the compiled path without codegen).
    compiled = torch.compile(affordance, backend="eager", fullgraph=True, dynamic=False)(*f32, visited)
    assert compiled.dtype == torch.float32 and torch.isfinite(compiled).all() and torch.equal(compiled > 0, able)
    torch.testing.assert_close(compiled.double(), exact, rtol=1e-4, atol=1e-5)

    monkeypatch.setattr(algorithm_1, "_out_of_range", lambda alpha, open_: torch.zeros_like(open_[..., :1]))  # the plain product
    plain = affordance(*f32, visited)
    lost = ~torch.isfinite(plain).all(-1) | ((plain.sum(-1) == 0) & able.any(-1))
    assert int(lost.sum()) >= (10 if case == "underflow" else 1)  # what the logs are for


# --------------------------------------------------------------------------- batching


def test_batch_equals_each_instance_alone():
    g = torch.Generator().manual_seed(1)
    n, m = 3, 3
    inst = []
    for _ in range(2):
        inst.append(
            (
                torch.rand(1, n, 2, generator=g, dtype=F64) * 2 - 1,
                0.3 + 0.7 * torch.rand(1, n, generator=g, dtype=F64),
                torch.rand(1, m, 2, generator=g, dtype=F64) * 2 - 1,
                0.3 + 0.5 * torch.rand(1, m, generator=g, dtype=F64),
                torch.rand(1, m, generator=g) < 0.3,
            )
        )
    alone = [affordance(*x, rho=1.0) for x in inst]
    assert not torch.allclose(alone[0], alone[1])  # two genuinely different instances
    batched = affordance(*(torch.cat(parts) for parts in zip(*inst)), rho=1.0)
    torch.testing.assert_close(batched[0], alone[0][0], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(batched[1], alone[1][0], rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- heuristics


def view(pos, cap, tpos, req, visited=None, prev=None):
    m = len(req)
    p = torch.tensor([pos], dtype=torch.float32)
    return TeamView(
        positions=p,
        prev_positions=p.clone() if prev is None else torch.tensor([prev], dtype=torch.float32),
        capabilities=torch.tensor([cap], dtype=torch.float32),
        target_positions=torch.tensor([tpos], dtype=torch.float32),
        requirements=torch.tensor([req], dtype=torch.float32),
        visited=torch.tensor([[False] * m if visited is None else visited]),
    )


def test_greedy_picks_closest_affordable_unvisited():
    # Robot 0 (b = 0.5) at origin: t0 (0.1, 0) is visited, t1 (0.2, 0) needs 0.9 (too much),
    # t2 (0.6, 0) is affordable, t3 (0.4, 0) is affordable and closer -> t3.
    # Robot 1 (b = 0.2) can afford nothing -> -1.
    v = view(
        [[0, 0], [0, 0.5]],
        [0.5, 0.2],
        [[0.1, 0], [0.2, 0], [0.6, 0], [0.4, 0]],
        [0.3, 0.9, 0.5, 0.4],
        visited=[True, False, False, False],
    )
    assert Greedy().goals(v).tolist() == [[3, -1]]


def test_affordance_heuristic_yields_to_better_suited_teammate():
    # Ego 0 at (0,0), b = 0.4; teammate 1 at (0.35, 0), b = 0.8; default rho = 2.83.
    # t0 (0.3, 0), a = 0.4: ego alpha = 1/0.3 = 3.33, teammate d 0.05, line 26 factor
    #   (0.05/2.83)*(1/2) = 0.0088 -> 0.029.
    # t1 (-0.5, 0), a = 0.4: ego alpha = 1/0.5 = 2, teammate d 0.85, factor
    #   (0.85/2.83)*(1/2) = 0.150 -> 0.30.  Ego picks t1, while greedy picks the closer t0.
    # The teammate picks t0 under both (it is on it and better suited).
    v = view([[0, 0], [0.35, 0]], [0.4, 0.8], [[0.3, 0], [-0.5, 0]], [0.4, 0.4])
    assert Greedy().goals(v).tolist() == [[0, 0]]
    assert AffordanceHeuristic().goals(v).tolist() == [[1, 0]]


def test_affordance_heuristic_no_goal_when_nothing_affordable():
    # Robot 1 (b = 0.3) affords nothing, robot 0's only affordable target is visited.
    v = view([[0, 0], [0.5, 0.5]], [0.6, 0.3], [[0.3, 0], [0, 0.3]], [0.5, 0.9], visited=[True, False])
    assert AffordanceHeuristic().goals(v).tolist() == [[-1, -1]]
    assert Greedy().goals(v).tolist() == [[-1, -1]]
    # Without a goal a robot stays (action 0).
    assert AffordanceHeuristic().act(v).tolist() == [[0, 0]]


def test_heuristic_act_steers_toward_goal():
    # Robot at rest at the origin, its only target straight up at (0, 0.5): action +y (3).
    # Robot 1 at rest, its only affordable target to its left: action -x (2).
    v = view([[0, 0], [0.5, -0.5]], [0.5, 0.9], [[0, 0.5], [-0.2, -0.5]], [0.5, 0.8])
    assert Greedy().act(v).tolist() == [[3, 2]]
    assert AffordanceHeuristic().act(v).tolist() == [[3, 2]]


def _factors_by_where(beta_e, beta, distances, able, itself, rho):
    """Lines 16-28's factors chosen the plain way (torch.where, masked_fill), as before the
    arithmetic selection of policies.affordance: the reference it must equal bit for bit."""
    beta_i, beta_m, d_m = beta_e.unsqueeze(2), beta.unsqueeze(1), distances.unsqueeze(1)
    factor = torch.where(beta_m > beta_i, beta_i / beta_m, (beta_i - beta_m) + 1.0) * (d_m / rho)
    return factor.masked_fill(~((d_m < rho) & able.unsqueeze(1)), 1.0).masked_fill(itself, 1.0)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_the_factors_are_chosen_bit_for_bit_as_by_where(dtype, monkeypatch):
    """The affordance of random teams (robots of capability 0, teammates on a target, rho
    below and above the arena) equals, bit for bit, the one whose factors torch.where and
    masked_fill choose."""
    got, want = [], []
    real_prod = torch.Tensor.prod

    def product_of(record):
        def prod(factor, dim):
            record.append(factor.clone())
            return real_prod(factor, dim=dim)

        return prod

    g = torch.Generator().manual_seed(3)
    for _ in range(40):
        b, n, m = (int(v) for v in torch.randint(1, 4, (1,), generator=g).tolist() + torch.randint(1, 30, (2,), generator=g).tolist())
        pos = (torch.rand(b, n, 2, generator=g) * 2 - 1).to(dtype)
        cap = (torch.rand(b, n, generator=g) * torch.randint(0, 3, (b, n), generator=g)).to(dtype)  # some 0
        tpos = (torch.rand(b, m, 2, generator=g) * 2 - 1).to(dtype)
        tpos[:, 0] = pos[:, 0]  # a robot on a target: d = 0
        req = (0.05 + 0.9 * torch.rand(b, m, generator=g)).to(dtype)
        visited = torch.rand(b, m, generator=g) < 0.2
        rho = float(torch.rand(1, generator=g)) * 3
        egos = torch.randperm(n, generator=g)[: max(1, n // 2)]
        for kw in ({}, {"egos": egos}):
            monkeypatch.setattr(torch.Tensor, "prod", product_of(got))
            out = affordance(pos, cap, tpos, req, visited, rho=rho, **kw)
            monkeypatch.undo()
            cap_, req_ = cap.unsqueeze(-1), req.unsqueeze(1)
            able, beta = cap_ >= req_, cap_ / req_
            rows = kw.get("egos", torch.arange(n))
            itself = (rows.view(-1, 1) == torch.arange(n).view(1, -1)).view(1, -1, n, 1)
            dist = torch.hypot(pos[:, :, None, 0] - tpos[:, None, :, 0], pos[:, :, None, 1] - tpos[:, None, :, 1])
            want.append(_factors_by_where(beta[:, rows], beta, dist, able, itself, rho))
            assert torch.isfinite(out).all()
    assert len(got) == len(want) == 80
    for mine, reference in zip(got, want):
        assert torch.equal(mine, reference)
