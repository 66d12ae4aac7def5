"""The simulator's parts without ROS: the episode's ticks (stepping), when it starts
(start_gate, from a graph written out by hand), whose commands count (command_gate), and
the doorbell's count of a sender subscription. The ROS wiring is the teams' tests."""

from __future__ import annotations

import pytest

from sim_node.command_gate import CommandGate
from sim_node.links import Links
from sim_node.scenario import generate_continuous
from sim_node.sender_subscription import Rings
from sim_node.start_gate import LISTEN_GRACE_S, Endpoint, StartGate
from sim_node.stepping import Stepping

NAMES = ["robot_0", "robot_1", "robot_2"]


def stepping(lockstep=True, max_missed=2, late=(), delay=0) -> Stepping:
    s = Stepping(NAMES, lockstep, max_missed, late, Links(delay_ticks=delay, receiver="sim"))
    s.start(generate_continuous(3, 4, seed=1))
    return s


# (what happens at tick 0 once it is out, whether it steps at once, ...)
LOCKSTEP = [
    ("every robot answers: the last one completes the tick", [(0, 0), (1, 0), (2, 0)], [False, False, True]),
    ("a second answer and an answer to another tick change nothing", [(0, 0), (0, 0), (1, 3), (1, 0), (2, 0)],
     [False, False, False, False, True]),
]  # fmt: skip


@pytest.mark.parametrize("case, commands, completes", LOCKSTEP, ids=[c[0] for c in LOCKSTEP])
def test_a_lockstep_tick_steps_once_every_awaited_robot_answered(case, commands, completes):
    s = stepping()
    assert s.published() is False  # robots are awaited
    assert [s.command(i, tick, 1.0, 0.0) for i, tick in commands] == completes


def test_robots_that_miss_deadlines_are_lost_then_back_and_late_ones_join():
    s = stepping(max_missed=2, late=("robot_2",))
    for _ in range(2):  # robot_1 misses two deadlines in a row: lost
        s.published()
        s.command(0, s.tick, 0.0, 0.0)
        s.deadline()
        s.step()
    assert s.lost(1) and not s.lost(0) and s.lost(2)  # robot_2: late, not awaited until it answers
    s.published()
    assert s.awaited == [True, False, False]
    assert s.command(0, s.tick, 0.0, 0.0) is True  # nobody else to wait for
    s.command(1, s.tick, 0.0, 0.0)
    s.command(2, s.tick, 0.0, 0.0)
    assert [e[1:] for e in s.events] == [["robot_1", "lost"], ["robot_1", "back"], ["robot_2", "joined"]]
    assert s.missed_total == [0, 2, 0] and s.missed_at == {0: 1, 1: 1}
    assert [u[2] for u in s.unsaid] == ["lost", "back", "joined"]
    s.fell_back("robot_0", 2, "policy explodes raised ZeroDivisionError at tick 2; falling back to stay")
    assert s.result()["robot_events"][-1] == [2, "robot_0", "fell_back", "policy explodes raised ZeroDivisionError at tick 2; falling back to stay"]


def test_over_an_injected_delay_the_first_ticks_await_nobody_and_answers_act_late():
    s = stepping(delay=2)
    assert s.published() is True  # tick 0: no answer can have come yet
    s.command(0, 0, 1.0, 0.0)  # held by the link until tick 2
    s.step()
    assert s.published() is True
    s.step()
    assert s.published() is False  # tick 2 awaits the answers to tick 0; robot_0's is released now
    assert s.answered == [True, False, False] and s.commands[0, 0].tolist() == [1.0, 0.0]


def test_realtime_counts_a_robot_without_a_command_since_the_last_tick():
    s = stepping(lockstep=False)
    s.published()
    s.command(0, 0, 0.0, 1.0)
    s.rate()
    s.step()
    assert s.missed_total == [0, 1, 1] and s.answered == [False, False, False]


def gid(k: int) -> bytes:
    return bytes([k]) * 12 + bytes([0, 0, 0, k])


class FakeGraph:
    """A graph written out: publishers and subscribers by topic, subscriptions by node."""

    def __init__(self, pubs=None, subs=None, nodes=None):
        self.pubs, self.subs, self.nodes = pubs or {}, subs or {}, nodes or {}

    def publishers(self, topic):
        return self.pubs.get(topic, [])

    def subscribers(self, topic):
        return self.subs.get(topic, [])

    def subscriptions_of(self, node, namespace):
        return self.nodes.get((node, namespace))


def robot_graph(names, hears_mates=True, hub=False, missing=()) -> FakeGraph:
    """Robot nodes (one process each, or one container whose hub subscribes) as the graph
    shows them; `missing`: robots whose node is not there yet."""
    g = FakeGraph()
    hub_ep = Endpoint("team_hub_1_0", "/afford", gid(99))
    for k, n in enumerate(names):
        if n in missing:
            continue
        me = Endpoint("robot_node", f"/{n}", gid(99) if hub else gid(k))
        g.pubs.setdefault(f"/{n}/cmd_vel", []).append(me)
        listener = hub_ep if hub else me
        g.subs.setdefault(f"/{n}/pose", []).append(listener)
        g.subs.setdefault("/world/targets", []).append(listener)
        topics = {f"/{n}/pose", "/world/targets"}
        if hears_mates:
            for m in names:
                if m != n:
                    topics |= {f"/{m}/pose", f"/{m}/capability"}
                    if hub:
                        g.subs.setdefault(f"/{m}/pose", []).append(hub_ep)
                        g.subs.setdefault(f"/{m}/capability", []).append(hub_ep)
        g.nodes[("robot_node", f"/{n}")] = set() if hub else topics
    return g


START = [
    ("a team of robot nodes that hear each other", robot_graph(NAMES), 0.0, True, []),
    ("a container whose hub subscribes for its robots", robot_graph(NAMES, hub=True), 0.0, True, []),
    ("a robot not there yet", robot_graph(NAMES, missing=("robot_1",)), 0.0, False, ["robot_1 (no cmd_vel publisher)"]),
    ("robots hearing no teammate yet: a grace", robot_graph(NAMES, hears_mates=False), 0.0, False,
     [f"robot_{k} (hears no teammate yet)" for k in range(3)]),
    ("robots hearing no teammate after the grace: from the contract alone", robot_graph(NAMES, hears_mates=False),
     LISTEN_GRACE_S + 0.1, True, []),
]  # fmt: skip


@pytest.mark.parametrize("case, graph, after, starts, waits_for", START, ids=[c[0] for c in START])
def test_the_start_waits_for_the_team_as_the_graph_shows_it(case, graph, after, starts, waits_for):
    gate = StartGate(NAMES)
    assert StartGate(NAMES, late=("robot_1",)).missing(robot_graph(NAMES, missing=("robot_1",)), 0.0)[0] == []  # late: not awaited
    gate.missing(graph, 100.0)
    robots, nodes = gate.missing(graph, 100.0 + after)
    assert (not robots and not nodes) == starts and robots == waits_for


def test_a_robot_listening_to_some_teammates_is_waited_for_until_it_hears_all():
    g = robot_graph(NAMES)
    g.nodes[("robot_node", "/robot_0")] -= {"/robot_2/capability"}
    assert StartGate(NAMES).missing(g, 0.0)[0] == ["robot_0 (listens to teammates, not yet to /robot_2/capability)"]


def test_an_awaited_node_that_never_subscribes_fails_the_start_and_an_incomplete_team_starts():
    g = robot_graph(NAMES)
    gate = StartGate(NAMES, await_subscribers=["recorder"], timeout_s=10.0)
    assert gate.check(g, 0.0) == (False, None)
    assert gate.check(g, 5.0) == (False, "waiting 5 s for: node recorder (not subscribed to /clock)")
    assert gate.check(g, 11.0) == (False, None) and "node recorder (not subscribed to /clock): still missing" in gate.error
    partial = StartGate(NAMES, timeout_s=10.0)
    half = robot_graph(NAMES, missing=("robot_2",))
    partial.check(half, 0.0)
    start, said = partial.check(half, 11.0)
    assert start and said.startswith("team incomplete after 11 s (robot_2 (no cmd_vel publisher))")


def test_a_robot_is_commanded_by_its_own_node_and_an_intruder_is_reported_once():
    own, other = Endpoint("robot_node", "/robot_0", gid(1)), Endpoint("garbage", "/", gid(2))
    g = FakeGraph(pubs={"/robot_0/cmd_vel": [own, other]})
    gate = CommandGate(NAMES)
    assert gate.accepts(g, "robot_0", gid(1), lost=False, now=0.0)
    assert not gate.accepts(g, "robot_0", gid(2), lost=False, now=0.0)
    assert [r[1] for r in gate.reports] == ["/garbage"]
    assert "which robot_0's node /robot_0/robot_node commands: its commands are ignored" in gate.reports[0][2]
    gate.reports.clear()
    assert not gate.accepts(g, "robot_0", gid(2), lost=False, now=1.0)
    assert gate.reports == []  # reported once
    # robot_0 lost (its node restarted): a new publisher in its namespace takes over
    restarted = Endpoint("robot_node", "/robot_0", gid(3))
    g.pubs["/robot_0/cmd_vel"] = [restarted, other]
    assert gate.accepts(g, "robot_0", gid(3), lost=True, now=2.0) and gate.owners["robot_0"] == gid(3)
    assert gate.notes == ["robot_0: taking its commands from a new publisher in /robot_0 (its node restarted?)"]


def test_the_only_publisher_of_a_robot_commands_it_once_its_node_is_known():
    gate = CommandGate(NAMES)
    unknown = Endpoint("_NODE_NAME_UNKNOWN_", "_NODE_NAMESPACE_UNKNOWN_", gid(4))
    assert gate.commander(FakeGraph(pubs={"/robot_1/cmd_vel": [unknown]}), "robot_1", lost=False) is None
    hand = Endpoint("greedy_by_hand", "/elsewhere", gid(4))
    assert gate.commander(FakeGraph(pubs={"/robot_1/cmd_vel": [hand]}), "robot_1", lost=False) == gid(4)


# (what the doorbell and the reader do, in order; what is owed after each; whether to retry)
RINGS = [
    ("the message is in the reader at the ring", [("ring", 0.0), ("took", 1, 0.0)], [1, 0], False),
    ("the reader's copy comes later: retried until it is", [("ring", 0.0), ("took", 0, 0.0)], [1, 1], True),
    ("a take got a message whose ring is still to come", [("ring", 0.0), ("took", 2, 0.0), ("ring", 0.1), ("took", 0, 0.1)],
     [1, -1, 0, 0], False),
    ("a ring that never comes is let go of", [("ring", 0.0), ("took", 2, 0.0), ("ring", 5.0), ("took", 0, 5.0)],
     [1, -1, 1, 1], True),
]  # fmt: skip


@pytest.mark.parametrize("case, steps, owed, behind", RINGS, ids=[r[0] for r in RINGS])
def test_a_sender_subscription_counts_the_rings_its_reader_owes(case, steps, owed, behind):
    rings, seen = Rings(), []
    for what, *args in steps:
        getattr(rings, what)(*args)
        seen.append(rings.owed)
    assert seen == owed and rings.behind(steps[-1][-1]) == behind


def test_a_ring_owed_too_long_is_given_up():
    rings = Rings()
    rings.ring(0.0)
    rings.took(0, 0.0)
    assert rings.behind(0.0)
    assert not rings.retried(0.5) and rings.owed == 1
    assert rings.retried(Rings.GIVE_UP_S + 0.1) and rings.owed == 0
