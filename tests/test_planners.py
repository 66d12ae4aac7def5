"""Planners of Appendix E on the grid: path scores by hand, the exact MILP against brute
force, every heuristic against the exact optimum, SGA and CBBA conflict-free, CBBA equal
to SGA where diminishing marginal gain holds, CBBA's Table 1 rules, plans executed."""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest

from policies.cbba import CBBAAgent, Message, beats, cbba, comm_graph
from policies.exact import makespan_of, solve_exact
from policies.plans import NONE, Instance, PathScore, instance_of
from policies.registry import make_policy
from policies.sga import sga
from policies.team import TeamPolicy
from sim_node.episode import rollout
from sim_node.grid_patterns import generate_grid
from sim_node.world import make_world


def small(seed: int, n: int = 3, m: int = 5, pattern: str = "uniform", size=(9, 8)):
    return generate_grid(pattern, n, m, size[0], size[1], obstacles=0.15, seed=seed, max_steps=80)


def inst_of(scenario) -> Instance:
    return instance_of(make_world([scenario]).view(), 0)


def brute_force_makespan(inst: Instance) -> float:
    best = np.inf
    for owners in itertools.product(range(inst.n), repeat=inst.m):
        if not all(inst.eligible[i, j] for j, i in enumerate(owners)):
            continue
        worst = 0.0
        for i in range(inst.n):
            tasks = [j for j, o in enumerate(owners) if o == i]
            shortest = min(
                (inst.d_rt[i, p[0]] + sum(inst.d_tt[a, b] for a, b in zip(p, p[1:])) for p in itertools.permutations(tasks)),
            ) if tasks else 0.0  # fmt: skip
            worst = max(worst, shortest)
        best = min(best, worst)
    return best


def line_instance() -> Instance:
    """One robot at 0 on a line, tasks at 2, 5 and 9 (distances are |a - b|)."""
    pos = np.array([2.0, 5.0, 9.0])
    return Instance(
        robots=np.array([0]),
        tasks=np.arange(3),
        d_rt=np.abs(pos)[None, :],
        d_tt=np.abs(pos[:, None] - pos[None, :]),
        eligible=np.ones((1, 3), dtype=bool),
        positions=np.zeros((1, 2)),
    )


# --------------------------------------------------------------------------- scores


def test_insertion_scores_by_hand():
    inst = line_instance()
    tdr = PathScore("tdr", lam=0.5)
    # path [task at 2, task at 9]: arrivals 2, 9. Insert the task at 5:
    #   at 0: arrivals 5, 8, 15 -> 0.5^5 + 0.5^8 + 0.5^15 - (0.5^2 + 0.5^9)
    #   at 1: arrivals 2, 5, 9  -> gain 0.5^5 (no delay: 5 lies on the way)
    #   at 2: arrivals 2, 9, 13 -> gain 0.5^13
    gain, pos = tdr.insertions(inst, 0, [0, 2], np.array([1]))
    assert pos.tolist() == [1] and gain[0] == pytest.approx(0.5**5)
    assert tdr.path_value(inst, 0, [0, 1, 2]) - tdr.path_value(inst, 0, [0, 2]) == pytest.approx(0.5**5)
    # marginal path time: C - detour; the task at 5 costs nothing between 2 and 9, and
    # appending the task at 9 to [2] costs 7. C = 2 * 9 + 1.
    time = PathScore("time")
    gain, pos = time.insertions(inst, 0, [0, 2], np.array([1]))
    assert (pos.tolist(), gain.tolist()) == ([1], [19.0])
    gain, pos = time.insertions(inst, 0, [0], np.array([1, 2]))
    assert pos.tolist() == [1, 1] and gain.tolist() == [19.0 - 3, 19.0 - 7]


def test_sga_takes_the_best_pairs_in_order():
    # Two robots on a line at 0 and 10; tasks at 1, 4, 9. Marginal path time, C = 2*10+1.
    pos = np.array([1.0, 4.0, 9.0])
    starts = np.array([0.0, 10.0])
    inst = Instance(
        np.arange(2), np.arange(3), np.abs(starts[:, None] - pos[None, :]), np.abs(pos[:, None] - pos[None, :]),
        np.ones((2, 3), dtype=bool), np.zeros((2, 2)),
    )  # fmt: skip
    # robot 0 takes 1 (cost 1), robot 1 takes 9 (cost 1), then 4: robot 0 +3, robot 1 +5.
    assert sga(inst, PathScore("time")) == [[0, 1], [2]]


# --------------------------------------------------------------------------- exact


@pytest.mark.parametrize("seed", range(6))
def test_exact_equals_brute_force(seed):
    inst = inst_of(small(seed, n=2 + seed % 2, m=4 + seed % 2))
    result = solve_exact(inst, time_limit=30)
    assert result.optimal and result.gap == 0.0
    assert result.makespan == brute_force_makespan(inst)
    assert makespan_of(inst, result.paths) == result.makespan
    served = sorted(j for p in result.paths for j in p)
    assert served == list(range(inst.m))
    assert all(inst.eligible[i, j] for i, p in enumerate(result.paths) for j in p)


def test_exact_bound_and_gap_under_a_tiny_time_limit():
    inst = inst_of(small(3, n=5, m=12, size=(16, 16)))
    result = solve_exact(inst, time_limit=0.05)
    assert result.bound <= result.makespan
    assert result.gap == pytest.approx(0.0 if result.optimal else (result.makespan - result.bound) / result.makespan)
    assert result.makespan == makespan_of(inst, result.paths)
    assert sorted(j for p in result.paths for j in p) == list(range(inst.m))


@pytest.mark.parametrize("seed", range(8))
def test_no_heuristic_beats_the_exact_optimum_and_the_exact_plan_runs_as_predicted(seed):
    scenario = small(seed, n=3, m=5, pattern=("uniform", "clustered", "quadrant", "perimeter")[seed % 4])
    exact = make_policy("exact", {"time_limit": 30.0})
    exact.reset()
    result, _ = rollout(scenario, exact.act)
    first = exact.results[0]
    assert first.optimal
    assert result.targets_completed == result.targets_total
    assert result.makespan == first.makespan  # the executed plan takes what it predicted
    for name in ("greedy", "affordance", "sga", "cbba"):
        policy = make_policy(name)
        policy.reset()
        other, _ = rollout(scenario, policy.act)
        assert other.targets_completed == other.targets_total, name
        assert other.makespan >= first.makespan, name


# --------------------------------------------------------------------------- CBBA


def conflict_free(paths) -> bool:
    flat = [j for p in paths for j in p]
    return len(flat) == len(set(flat))


@pytest.mark.parametrize("seed", range(10))
def test_sga_and_cbba_are_conflict_free_and_agree_where_theory_says(seed):
    scenario = small(seed, n=4, m=8, pattern=("uniform", "clustered")[seed % 2], size=(12, 12))
    inst = inst_of(scenario)
    for kind in ("tdr", "time"):
        score = PathScore(kind)
        plain = sga(inst, score)
        assert conflict_free(plain)
        assert sorted(j for p in plain for j in p) == list(range(inst.m))  # all eligible are served
        res = cbba(inst, score)
        assert conflict_free(res.paths)
        winners = [a.z for a in res.agents]
        if res.converged:  # consensus: every agent holds the same winners
            assert all((w == winners[0]).all() for w in winners)
        # Diminishing marginal gain holds for one task per robot (a bid cannot depend on
        # a bundle): there CBBA must reach SGA's assignment (Choi et al. 2009).
        single = cbba(inst, score, bundle_limit=1)
        assert single.converged and single.paths == sga(inst, score, bundle_limit=1)
        # Bid warping makes the bids diminishing along every bundle: CBBA then converges.
        warped = cbba(inst, score, warp=True)
        assert warped.converged and conflict_free(warped.paths)
        assert res.messages == inst.n * res.rounds


def test_cbba_over_a_range_limited_graph():
    scenario = generate_grid("perimeter", 6, 10, 16, 16, seed=4)
    inst = inst_of(scenario)
    adj, diameter = comm_graph(inst.positions, 6.0)
    hops = {(i, k) for i, k in zip(*np.nonzero(adj))}
    d = np.linalg.norm(inst.positions[:, None] - inst.positions[None], axis=-1)
    assert hops == {(i, k) for i in range(6) for k in range(6) if i != k and d[i, k] <= 6.0}
    full = cbba(inst, PathScore("tdr"))
    local = cbba(inst, PathScore("tdr"), comm_range=6.0)
    assert full.converged and local.converged
    if diameter > 1:
        assert local.rounds > full.rounds  # information needs more rounds to cross the graph
    _, complete = comm_graph(inst.positions, None)
    assert complete == 1


def agent_with(i, n, m, z, y, s):
    a = CBBAAgent(i, n, m)
    a.z, a.y, a.s = np.array(z), np.array(y, dtype=float), np.array(s, dtype=float)
    return a


@pytest.mark.parametrize(
    "sender_z, sender_y, receiver_z, receiver_y, s_k, s_i, expected",
    [
        # receiver i = 0, sender k = 1, third agents 2 and 3; one task
        (1, 5.0, 0, 4.0, [0, 0, 0, 0], [0, 0, 0, 0], (1, 5.0)),  # k wins with a higher bid: update
        (1, 3.0, 0, 4.0, [0, 0, 0, 0], [0, 0, 0, 0], (0, 4.0)),  # k bids lower: leave
        (1, 4.0, 0, 4.0, [0, 0, 0, 0], [0, 0, 0, 0], (0, 4.0)),  # tie: lower index (i = 0) keeps it
        (0, 4.0, 1, 3.0, [0, 0, 0, 0], [0, 0, 0, 0], (NONE, 0.0)),  # k says i wins, i says k: reset
        (2, 6.0, 0, 4.0, [0, 0, 3, 0], [0, 0, 1, 0], (2, 6.0)),  # m newer and higher: update
        (2, 6.0, 0, 4.0, [0, 0, 1, 0], [0, 0, 3, 0], (0, 4.0)),  # m's info older: leave
        (2, 6.0, 1, 3.0, [0, 0, 1, 0], [0, 0, 3, 0], (NONE, 0.0)),  # i says k, k says m (older): reset
        (2, 2.0, 3, 5.0, [0, 0, 4, 4], [0, 0, 1, 1], (2, 2.0)),  # both newer at k: update
        (2, 2.0, 3, 5.0, [0, 0, 1, 4], [0, 0, 3, 1], (NONE, 0.0)),  # n newer at k, m newer at i: reset
        (NONE, 0.0, 1, 3.0, [0, 0, 0, 0], [0, 0, 0, 0], (NONE, 0.0)),  # k says none, i says k: update
        (NONE, 0.0, 0, 3.0, [0, 0, 0, 0], [0, 0, 0, 0], (0, 3.0)),  # k says none, i wins: leave
    ],
)
def test_cbba_table1_rules(sender_z, sender_y, receiver_z, receiver_y, s_k, s_i, expected):
    receiver = agent_with(0, 4, 1, [receiver_z], [receiver_y], s_i)
    if receiver_z == 0:
        receiver.bundle, receiver.path = [0], [0]
    msg = Message(1, np.array([sender_y]), np.array([sender_z]), np.array(s_k, dtype=float))
    receiver.receive([msg], now=9.0)
    assert (int(receiver.z[0]), float(receiver.y[0])) == expected
    assert receiver.bundle == ([0] if expected[0] == 0 else [])
    # timestamps only after the rules: k's is now, the others the max of both
    assert receiver.s[1] == 9.0 and receiver.s[0] == 9.0
    assert receiver.s[2] == max(s_k[2], s_i[2]) and receiver.s[3] == max(s_k[3], s_i[3])


def test_cbba_outbid_releases_the_rest_of_the_bundle():
    a = agent_with(0, 2, 3, [0, 0, 0], [5.0, 4.0, 3.0], [0, 0])
    a.bundle, a.path = [0, 1, 2], [1, 0, 2]
    msg = Message(1, np.array([0.0, 4.5, 0.0]), np.array([NONE, 1, NONE]), np.zeros(2))
    a.receive([msg], now=1.0)
    assert a.bundle == [0] and a.path == [0]
    assert a.z.tolist() == [0, 1, NONE] and a.y.tolist() == [5.0, 4.5, 0.0]


def test_winners_start_as_none_and_ties_go_to_the_lower_index():
    a = CBBAAgent(3, 4, 2)
    assert a.z.tolist() == [NONE, NONE] and a.y.tolist() == [0.0, 0.0]
    assert beats(1.0, 2, 1.0, 3) and not beats(1.0, 3, 1.0, 2) and beats(0.1, 3, 0.0, NONE)


def test_mixed_team_planners_plan_only_for_their_robots():
    scenario = small(2, n=4, m=6, size=(12, 10))
    cb = make_policy("cbba")
    team = TeamPolicy([cb, make_policy("greedy"), cb, make_policy("greedy")])
    team.reset()
    result, _ = rollout(scenario, team.act)
    assert cb.members == [0, 2]
    assert result.targets_completed == result.targets_total
    assert len(cb.last.paths) == 2  # two CBBA agents
    assert set(cb.routes(0)) == {0, 2}


# --------------------------------------------------------------------------- lns


@pytest.mark.parametrize("seed", range(6))
def test_subset_dp_equals_brute_force(seed):
    from policies.subset_dp import solve as dp_solve

    inst = inst_of(small(seed, n=2 + seed % 3, m=4 + seed % 3))
    value, routes = dp_solve(inst.d_rt, inst.d_tt, inst.eligible)
    assert value == brute_force_makespan(inst) == makespan_of(inst, routes)
    assert sorted(j for r in routes for j in r) == list(range(inst.m))
    assert all(inst.eligible[i, j] for i, r in enumerate(routes) for j in r)


@pytest.mark.parametrize("n, m, seed", [(5, 14, 0), (6, 15, 1), (10, 15, 2)])
def test_lns_search_reaches_the_milp_optimum_and_is_deterministic(n, m, seed):
    """Instances past the exact dynamic programme (the search proper): within the default
    effort it finds the MILP's proven optimum, and the same inputs give the same routes."""
    from policies.lns_search import search

    inst = inst_of(generate_grid(("uniform", "clustered", "quadrant")[seed], n, m, 24, 24, obstacles=0.1, seed=seed))
    optimum = solve_exact(inst, time_limit=60)
    first = search(inst, 40000)
    assert not first.exact and first.rounds > 0
    assert optimum.optimal and first.makespan == optimum.makespan
    assert makespan_of(inst, first.routes) == first.makespan
    assert sorted(j for r in first.routes for j in r) == list(range(inst.m))
    assert search(inst, 40000).routes == first.routes
    assert search(inst, 2000).work < first.work  # the budget is work: less of it, less done


@pytest.mark.parametrize("seed", range(6))
def test_lns_runs_the_optimum_on_small_instances(seed):
    """3-6 robots, 4-8 targets: the executed makespan is the exact optimum (each robot
    walks its part of the team's plan; every robot plans the same)."""
    scenario = small(seed, n=3 + seed % 4, m=4 + 2 * (seed % 3), pattern=("uniform", "clustered", "corridor")[seed % 3], size=(14, 12))
    best = solve_exact(inst_of(scenario), time_limit=30)
    assert best.optimal
    lns = make_policy("lns")
    lns.reset()
    result, _ = rollout(scenario, lns.act)
    assert result.targets_completed == result.targets_total
    assert result.makespan == best.makespan


def test_lns_predicts_teammates_of_other_policies():
    """In a team with a greedy and an affordance robot, the lns robots tell from the moves
    which policy each runs: a robot whose moves miss the plan six times in a row and fit
    the affordance heuristic is predicted by it; a robot whose moves the plan takes in
    (its heading counts each time the plan is made again) stays in the plan; the lns robots
    are planners throughout, and every target is done."""
    scenario = generate_grid("uniform", 5, 9, 20, 20, obstacles=0.1, seed=5, max_steps=200)
    lns = make_policy("lns")
    team = TeamPolicy([lns, make_policy("greedy"), lns, make_policy("affordance"), lns])
    team.reset()
    result, _ = rollout(scenario, team.act)
    assert result.targets_completed == result.targets_total
    beliefs = lns._envs[0].beliefs
    assert beliefs[3][0] == "affordance" and beliefs[1][0] in ("plan", "greedy")
    assert all(beliefs[r][0] == "plan" for r in (0, 2, 4))


def test_lns_robots_that_see_differently_lose_no_target():
    """Each robot on its own view (as robot nodes): teammates' poses a tick late 30% of the
    time, or one robot unseen by the others for its first five ticks. Every target is still
    done, at a few steps' cost at most; with shared views the plans never differ."""
    from policies.disagreement import play_apart

    scenario = generate_grid("clustered", 5, 8, 16, 16, obstacles=0.1, seed=3, max_steps=200)
    lns = functools.partial(make_policy, "lns")
    shared = play_apart(scenario, lns)
    assert shared.differ == 0 and shared.result.targets_completed == 8
    for kw in ({"stale": 0.3, "seed": 1}, {"hidden": 2, "hidden_ticks": 5}):
        apart = play_apart(scenario, lns, **kw)
        assert apart.result.targets_completed == 8 and apart.undone == 0, kw
        assert apart.result.makespan <= shared.result.makespan + 5, kw


def test_lns_covers_the_targets_of_a_teammate_lost_on_the_way():
    """A robot that stops and leaves every view at tick 3 (the strong one here): the others
    plan again without it (the team changed) and do every target they can complete,
    though some targets are then nobody's."""
    from policies.disagreement import play_apart

    scenario = generate_grid("uniform", 4, 8, 16, 16, obstacles=0.1, seed=6, max_steps=200)
    run = play_apart(scenario, functools.partial(make_policy, "lns"), lost=1, lost_at=3)
    before = {j for t, j, r in run.result.visits if r == 1}
    inst = instance_of(make_world([scenario]).view(), 0, [0, 2, 3])
    theirs = {int(j) for j in np.nonzero(inst.eligible.any(0))[0]} - before
    assert theirs and {j for _, j, r in run.result.visits if r != 1} == theirs
    assert run.undone == 0 and run.result.targets_completed < 8  # only the lost robot's own targets stay undone


def test_path_and_straight_line_disagree_more_on_a_maze_than_on_an_empty_map():
    """The maps suite's measure of where the two distances part: on an empty 4-connected
    grid a path is the Manhattan length, 4/pi times the straight line on average over
    directions, and the two rarely order two targets differently; a maze's corridors
    make paths far longer and reverse many of those orders."""
    from afford_bringup.bench.planner_suite import path_vs_straight

    empty, maze = path_vs_straight("empty-32-32"), path_vs_straight("maze-32-32-2")
    assert empty["detour"] == pytest.approx(4 / np.pi, abs=0.03)
    assert empty["disagree"] < 0.1 and maze["disagree"] > 2 * empty["disagree"]
    assert maze["detour"] > 2 * empty["detour"]
