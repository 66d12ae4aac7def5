"""A robot's logic at brain level (afford_nodes.brain, decisions): messages in, decisions
out, no ROS. Each case is a script of what the robots hear and the answers that must come
of it; the ROS wiring around the brains is the lockstep teams' (test_ros_team, test_container)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from afford_nodes.brain import LOOK, WAIT, Brain
from afford_nodes.decisions import decide, prepare
from afford_nodes.settings import robot_options
from afford_nodes.teammates import TeamTable
from policies.base import Policy
from sim_node import messages
from sim_node.dynamics import ACTIONS
from sim_node.grid import GridMap
from sim_node.world_kinds import KINDS

TARGETS = [[0.5, 0.5], [-0.5, 0.2]]
REQUIREMENTS = [0.3, 0.4]


def targets(tick: int, visited=(False, False), positions=TARGETS, requirements=REQUIREMENTS) -> messages.Targets:
    return messages.cloud_to_targets(messages.targets_to_cloud(tick, positions, requirements, list(visited), [-1] * len(visited)))


class Log:
    def __init__(self):
        self.lines: list[tuple[str, str]] = []

    def info(self, text):
        self.lines.append(("info", text))

    def warning(self, text):
        self.lines.append(("warning", text))

    def error(self, text):
        self.lines.append(("error", text))


def settings(**values) -> dict:
    return {**{o.name: o.default for o in robot_options().values()}, "policy": "affordance", **values}


class Team:
    """Brains that hear what a script says, decided as a hub decides them: after each
    message, those it made ready, together."""

    def __init__(self, names=("robot_0",), shared: bool = False, capability: float = 0.8, **values):
        tables: dict = {}
        provider = (lambda hearing: tables.setdefault(hearing, TeamTable())) if shared else None
        self.log = Log()
        self.brains = {n: Brain(n, capability, settings(**values), tables=provider, log=self.log) for n in names}
        self.answers: list[tuple[str, int]] = []
        self.waiting: set[str] = set()
        self.batches: list[int] = []

    def meet(self):
        for b in self.brains.values():
            b.meet(frozenset(self.brains))
            for name in self.brains:
                if name != b.name:
                    b.hear_mate_capability(name, 0.8)

    def targets(self, tick: int, **kw):
        for b in self.brains.values():
            b.hear_targets(targets(tick, **kw))
        self.settle()

    def pose(self, name: str, tick: int, x: float = 0.0, y: float = 0.0):
        """`name`'s pose: its own to it, a teammate's to the others."""
        for b in self.brains.values():
            if b.name == name:
                b.hear_own_pose(tick, x, y)
            else:
                b.hear_mate_pose(name, tick, x, y)
        self.settle()

    def wait_over(self, name: str):
        self.brains[name].wait_over()
        self.settle()

    def settle(self):
        due = []
        for b in self.brains.values():
            tick = b.ready()
            if tick == LOOK:
                b.descriptions_looked_up(frozenset(), float("inf"))
                tick = b.ready()
            if tick == WAIT:
                self.waiting.add(b.name)
            elif tick is not None:
                self.waiting.discard(b.name)
                due.append(b)
        if due:
            pending, _ = prepare(due)
            answers = decide(pending)
            self.batches.append(len(answers))
            for a in answers:
                a.brain.command(a.tick, a.action)
                self.answers.append((a.brain.name, a.tick))


def test_it_answers_each_tick_once_its_pose_and_the_targets_are_in():
    team = Team()
    for tick in range(3):
        team.targets(tick)
        assert team.answers[-1:] != [("robot_0", tick)]
        team.pose("robot_0", tick, 0.1 * tick)
        team.pose("robot_0", tick, 0.1 * tick)  # the same pose again: answered once
    assert team.answers == [("robot_0", 0), ("robot_0", 1), ("robot_0", 2)]


def test_a_new_episodes_pose_before_its_targets_is_answered_for_tick_0():
    """At an episode boundary the simulator's pose and targets writers race: a robot that
    hears its new tick-0 pose while it still holds the old episode's last targets waits
    for the new targets and answers tick 0 (not the old last tick again)."""
    team = Team()
    for tick in range(3):
        team.targets(tick)
        team.pose("robot_0", tick, 0.1 * tick)
    team.pose("robot_0", 0, -0.3, 0.1)
    assert team.answers == [("robot_0", t) for t in (0, 1, 2)]
    team.targets(0)
    assert team.answers[-1] == ("robot_0", 0) and len(team.answers) == 4


# (what happens after tick 0's targets and robot_0's own pose, whom it waits for, answers)
WAITS = [
    ("a teammate's pose of the tick completes its view", [("pose", "robot_1", 0)], [("robot_0", 0), ("robot_1", 0)]),
    ("its wait running out, it decides with whom it heard", [("wait_over", "robot_0")], [("robot_0", 0)]),
    ("a pose of the tick before is not the tick's", [("pose", "robot_1", 5)], []),
]


@pytest.mark.parametrize("case, then, answers", WAITS, ids=[w[0] for w in WAITS])
def test_it_waits_for_its_teammates_poses_of_the_tick(case, then, answers):
    team = Team(("robot_0", "robot_1"))
    team.meet()
    team.targets(0)
    team.pose("robot_0", 0)
    assert team.answers == [] and team.waiting == {"robot_0"}
    for what, *args in then:
        getattr(team, what)(*args)
    assert sorted(team.answers) == answers


def test_a_teammate_silent_for_stale_ticks_is_not_waited_for():
    team = Team(("robot_0", "robot_1"), stale_ticks=2)
    team.meet()
    for tick in range(6):
        team.targets(tick)
        team.pose("robot_0", tick)
        if tick == 0:
            team.pose("robot_1", 0)
        elif tick <= 2:
            team.wait_over("robot_0")
    assert [t for r, t in team.answers if r == "robot_0"] == list(range(6))  # ticks 3 to 5: not waited for


def test_the_targets_of_an_episode_stay_put_and_ticks_do_not_go_back():
    b = Brain("robot_0", 0.8, settings())
    b.hear_targets(targets(3))
    for bad, text in [
        (targets(2), "tick 2 is older than tick 3"),
        (targets(4, positions=[[0.5, 0.5], [0.0, 0.0]]), "changed within the episode"),
        (targets(4, visited=(False,), positions=TARGETS[:1], requirements=REQUIREMENTS[:1]), "1 targets, but this episode has 2"),
    ]:
        with pytest.raises(messages.MessageError, match=text):
            b.hear_targets(bad)
    b.hear_targets(targets(0))  # a new episode starts at tick 0


def test_it_waits_for_a_published_world_description_and_looks_again_at_tick_0():
    grid = KINDS["grid"]
    b = Brain("robot_0", 0.8, settings())
    b.hear_targets(targets(0))
    b.hear_own_pose(0, 0.0, 0.0)
    assert b.ready() == LOOK  # tick 0: the graph may have changed since the last look
    b.descriptions_looked_up(frozenset({grid.description_topic}), float("inf"))
    assert b.ready() is None  # a grid's map is published: wait for it
    b.hear_description(grid, messages.map_to_msg(GridMap(np.zeros((4, 4), dtype=bool))))
    assert b.ready() == 0 and b.dynamics.name == "grid"


def test_a_robot_behind_a_slow_link_answers_from_where_it_will_be():
    """Its own pose comes two ticks late (an injected delay): it answers the targets' tick,
    predicting its pose, and its commands are remembered for the prediction."""
    team = Team(link_delay_ticks=2)
    b = team.brains["robot_0"]
    for tick in range(6):
        team.targets(tick)
        team.pose("robot_0", tick, 0.05 * tick)
    assert b.acts_at == 5 + 2
    answered = [t for _, t in team.answers]
    assert answered == [2, 3, 4, 5]  # the poses of ticks 0 to 3 came at ticks 2 to 5, each answering its targets' tick
    assert b.motion.sent and max(b.motion.sent) == 5


def test_evidence_against_a_teammate_that_stands_on_a_target_it_claims():
    team = Team(("robot_0", "robot_1"))
    team.meet()
    team.targets(0)
    team.pose("robot_1", 0, *TARGETS[1])  # on target 1 (requirement 0.4), claiming 0.8, not visiting it
    team.pose("robot_0", 0)
    assert ("robot_0", 0) in team.answers
    said = [text for level, text in team.log.lines if level == "warning"]
    assert any(t.startswith("robot_1 stood on a target it claims to afford") and "below 0.4" in t for t in said)
    assert team.brains["robot_0"].model.mates["robot_1"].believed < 0.4


class Counting(Policy):
    """The affordance heuristic's decisions, counting its calls and rows."""

    name = "counting"
    stateless = True
    calls: list[int] = []

    def __init__(self):
        from policies.heuristics import AffordanceHeuristic

        self.inner = AffordanceHeuristic()

    def act(self, view, egos=None):
        Counting.calls.append(view.positions.shape[0])
        return self.inner.act(view, egos)


def test_brains_sharing_a_table_and_a_policy_decide_in_one_call_as_each_would_alone():
    names = ("robot_0", "robot_1", "robot_2", "robot_3")
    start = {"robot_0": (0.0, 0.0), "robot_1": (0.4, 0.1), "robot_2": (-0.3, 0.2), "robot_3": (0.1, -0.6)}
    shared_policy = Counting()
    runs = {}
    for shared in (True, False):
        team = Team(names, shared=shared)
        for b in team.brains.values():
            b.policy = shared_policy if shared else Counting()
        team.meet()
        Counting.calls.clear()
        for tick in range(4):
            team.targets(tick)
            for n in names:
                team.pose(n, tick, start[n][0] + 0.05 * tick, start[n][1])
        tables = {id(b.model.table) for b in team.brains.values()}
        assert len(tables) == (1 if shared else 4)  # a pose set once for all of them
        runs[shared] = (sorted(team.answers), [sorted(b.motion.sent.items()) for b in team.brains.values()], list(Counting.calls))
    assert runs[True][:2] == runs[False][:2]  # the same answers and commands
    # together: the last pose of a tick makes all four ready, one call of four rows a tick
    assert runs[True][2] == [4, 4, 4, 4] and runs[False][2] == [1] * 16


def test_a_decision_for_a_tick_that_is_over_is_not_taken_and_a_brain_due_twice_decides_once():
    team = Team()
    b = team.brains["robot_0"]
    b.hear_targets(targets(3))
    b.hear_own_pose(3, 0.0, 0.0)
    assert b.ready() == 3
    pending, over = prepare([b], over=lambda tick: tick < 5)  # tick 5 has reached the process
    assert pending == [] and over == 1
    b.hear_targets(targets(5))
    b.hear_own_pose(5, 0.1, 0.0)
    assert b.ready() == 5
    pending, over = prepare([b, b], over=lambda tick: tick < 5)
    assert [p.tick for p in pending] == [5] and over == 0


class Explodes(Policy):
    name = "explodes"

    def act(self, view, egos=None):
        raise ZeroDivisionError("no targets to divide by\nsecond line")


def test_a_policy_that_raises_falls_back_and_the_robot_plays_on():
    team = Team()
    b = team.brains["robot_0"]
    team.targets(0)
    team.pose("robot_0", 0)
    assert b.check({"policy": "greedy"}) is None and b.apply({"policy": "greedy"}) == "policy is now greedy"
    b.policy, b.policy_name = Explodes(), "explodes"  # what a swap to it would make, had it not been tried
    for tick in (1, 2):
        team.targets(tick)
        team.pose("robot_0", tick, 0.1 * tick)
    assert team.answers == [("robot_0", t) for t in (0, 1, 2)]  # it never stopped answering
    assert b.policy_name == "affordance"  # the policy before the one that raised
    (tick, text), = b.events
    assert tick == 1 and re.fullmatch(
        r"policy explodes raised ZeroDivisionError: no targets to divide by \(test_brain.py:\d+, in act\) at tick 1;"
        r" falling back to affordance", text), text  # what, and where in the user's module  # fmt: skip
    assert ("error", b.events[0][1]) in team.log.lines
    alone = Team()  # a robot whose first policy raises: nothing to fall back to but standing still
    b = alone.brains["robot_0"]
    b.policy, b.policy_name = Explodes(), "explodes"
    alone.targets(0)
    alone.pose("robot_0", 0, 0.3)
    assert b.policy_name == "stay" and alone.answers == [("robot_0", 0)] and b.motion.sent[0] == (0.0, 0.0)


def test_a_live_swap_is_built_tried_and_refused_with_its_reason(monkeypatch):
    import sys
    import types

    b = Brain("robot_0", 0.8, settings())
    module = types.ModuleType("exploding_policies")
    module.Explodes = Explodes
    monkeypatch.setitem(sys.modules, "exploding_policies", module)
    assert b.check({"policy": "exploding_policies:Explodes"}) is None  # nothing to try it on yet
    b.hear_targets(targets(0))
    b.hear_own_pose(0, 0.0, 0.0)
    for changed, text in [
        ({"policy": "nonsense"}, "unknown policy 'nonsense'"),
        ({"policy": "mappo", "checkpoint": "/nonexistent.pt"}, "no such file"),
        ({"rho": -1.0}, "rho: must be positive"),
        ({"policy": "exploding_policies:Explodes"}, "fails on this robot's view: ZeroDivisionError: no targets to divide by"),
    ]:
        reason = b.check(changed)
        assert reason is not None and text in reason, (changed, reason)
        assert b.apply({}) is None and b.policy_name == "affordance"
    assert b.check({"policy": "greedy"}) is None and b.apply({"policy": "greedy"}) == "policy is now greedy"


def test_a_listed_teammates_capability_heard_before_it_is_seen_counts_once_it_is():
    b = Brain("robot_0", 0.8, settings(teammates="robot_0, robot_1"))
    b.hear_mate_capability("robot_1", 0.6)
    assert b.model.mates == {}
    joined, left = b.meet(frozenset({"robot_0", "robot_1"}))
    assert (joined, left) == (["robot_1"], [])
    assert b.model.mates["robot_1"].capability == 0.6
    assert b.meet(frozenset({"robot_0"})) == ([], ["robot_1"])
    assert b.capabilities == {"robot_1": 0.6}  # listed: still known for when it comes back


def test_decisions_are_the_in_process_rows():
    """A team of brains in lockstep decides what the in-process rollout decides."""
    from policies.registry import make_policy
    from sim_node.scenario import generate_continuous
    from sim_node.world import make_world

    scenario = generate_continuous(4, 6, seed=5)
    world = make_world([scenario])
    team = Team(tuple(scenario.robot_names))
    for r in scenario.robots:
        team.brains[r.name].capability = r.capability
    team.meet()
    for b in team.brains.values():
        for r in scenario.robots:
            if r.name != b.name:
                b.hear_mate_capability(r.name, r.capability)
    reference = make_policy("affordance")
    for _ in range(8):
        tick = int(world.t[0])
        t = world.target_positions[0].tolist()
        cloud = messages.targets_to_cloud(tick, t, world.requirements[0].tolist(), world.visited[0].tolist(), world.visited_by[0].tolist())
        for b in team.brains.values():
            b.hear_targets(messages.cloud_to_targets(cloud))
        for name, (x, y) in zip(scenario.robot_names, world.positions[0].tolist()):
            team.pose(name, tick, x, y)
        mine = dict(team.answers[-4:])
        want = reference.act(world.view())[0].tolist()
        got = [list(team.brains[n].motion.sent[tick]) for n in scenario.robot_names]
        assert got == [ACTIONS[a].tolist() for a in want] and all(mine[n] == tick for n in scenario.robot_names)
        world.step(torch.tensor([[ACTIONS[a].tolist() for a in want]]))


# ---------------------------------------------------------------- a team wired to the stepping
# (tests/wired.py: what a ROS team does, tick by tick, without ROS)


@pytest.mark.parametrize("shared", [True, False], ids=["one table (a container)", "a table each"])
def test_a_lockstep_team_of_brains_plays_the_in_process_episode(shared):
    from wired import play

    from policies.registry import make_policy
    from policies.team import TeamPolicy
    from sim_node.episode import rollout
    from sim_node.scenario import generate_continuous

    for seed in range(3):
        scenario = generate_continuous(5, 8, seed=20 + seed)
        mixed = {"robot_1": "greedy", "robot_3": "greedy"}
        result = play(scenario, policies=mixed, shared=shared)
        team = TeamPolicy([make_policy(mixed.get(n, "affordance")) for n in scenario.robot_names])
        expected, _ = rollout(scenario, team.act)
        assert (result["visits"], result["steps"]) == (expected.visits, expected.steps)
        assert sum(result["missed_deadlines"].values()) == 0 and result["robot_events"] == []


LINK_FAULTS = [
    ("10% lost, lockstep: a dropped command costs a deadline", True, {"link_drop": 0.1, "link_seed": 4}),
    ("2 ticks late, lockstep: the answer at tick t is the one to t - 2", True, {"link_delay_ticks": 2, "link_seed": 4}),
    ("20% lost and 2 ticks late, realtime", False, {"link_drop": 0.2, "link_delay_ticks": 2, "link_seed": 4}),
]


@pytest.mark.parametrize("case, lockstep, links", LINK_FAULTS, ids=[c[0] for c in LINK_FAULTS])
def test_a_team_behind_a_lossy_late_link_finishes(case, lockstep, links):
    from wired import play

    from sim_node.scenario import generate_continuous

    result = play(generate_continuous(3, 5, seed=2, max_steps=300), lockstep=lockstep, links=links)
    assert result["targets_completed"] == result["targets_total"], result
    missed = sum(result["missed_deadlines"].values())
    if "link_drop" in links:
        assert missed > 0  # losses cost ticks
    elif lockstep:
        assert missed == 2 * 3  # only the answers to ticks 0 and 1, which no robot can give


def test_a_robot_that_starts_late_joins_and_takes_up_the_targets_it_alone_can_do():
    from wired import play

    from sim_node.scenario import generate_continuous

    scenario = generate_continuous(3, 6, seed=0, max_steps=400)
    strongest = max(scenario.robots, key=lambda r: r.capability).name
    result = play(scenario, lockstep=False, late={strongest: 5})
    assert [e[1:] for e in result["robot_events"]] == [[strongest, "joined"]]
    assert result["targets_completed"] == 6
