"""Who is in the ROS graph, as robot nodes look it up (afford_nodes.graph): listed
teammates by name, one answer per hub round, quiet looks spread out."""

from __future__ import annotations


class _GraphOf:
    """A fake node's graph: `publishers` by topic, counted as ros_io.count_publishers asks."""

    publishers: dict = {}

    def count_publishers(self, topic):
        return self.publishers.get(topic, 0)


def test_listed_teammates_are_looked_up_by_name():
    from afford_nodes import graph

    class Node(_GraphOf):  # what publishing_robots asks of a node
        context = object()
        publishers = {"/robot_1/capability": 1, "/robot_2/capability": 0, "/robot_9/capability": 1}

        def get_topic_names_and_types(self):
            raise AssertionError("a listed team is not looked for in the graph")

    listed = frozenset({"robot_0", "robot_1", "robot_2"})
    assert graph.publishing_robots(Node(), 0.2, 1.0, listed) == {"robot_1"}  # robot_9 publishes but is not listed


def test_a_hubs_round_gives_every_robot_the_same_graph_answer():
    """The robots of a container look for teammates in one round of the hub, at one `now`:
    a cached answer that would expire between two of them by the clock does not, so none
    takes a new teammate a round after the others (the simulator, which sees the hub
    subscribe, once started before one of them had: a flaky lockstep episode)."""
    from afford_nodes import graph

    class Node(_GraphOf):
        context = object()
        publishers = {"/robot_1/capability": 1}

    listed, t = frozenset({"robot_0", "robot_1", "robot_2"}), 1000.0
    first = graph.publishing_robots(Node(), 0.2, 1.0, listed, now=t)
    assert first == {"robot_1"}
    Node.publishers["/robot_2/capability"] = 1  # robot_2 comes while the round goes on
    assert graph.publishing_robots(Node(), 0.2, 1.0, listed, now=t) == first  # the round's answer
    assert graph.publishing_robots(Node(), 0.2, 1.0, listed, now=t + 0.1) == {"robot_1", "robot_2"}  # the next round


def test_quiet_graph_looks_are_spread_so_that_processes_do_not_look_together():
    """While the answer does not change the wait grows to the quiet period, and from there
    each wait is drawn from [1, 1 + QUIET_SPREAD] quiet periods: the containers of a team,
    started together, do not look in the same tick every second."""
    from afford_nodes import graph

    class Node(_GraphOf):
        context = object()
        publishers = {"/robot_1/capability": 1}
        looks: list = []

        def count_publishers(self, topic):  # one call per look: the team is one listed robot
            self.looks.append(now)
            return super().count_publishers(topic)

    node, listed, now = Node(), frozenset({"robot_1"}), 5000.0
    while len(Node.looks) < 41:  # the clock in steps of 1 ms; when did it look?
        graph.publishing_robots(node, 0.2, 1.0, listed, now=now)
        now += 0.001
    waits = [round(b - a, 3) for a, b in zip(Node.looks, Node.looks[1:])]
    quiet = waits[5:]
    assert waits[:4] == [0.1, 0.2, 0.4, 0.8] and all(1.0 <= w <= 1.0 + graph.QUIET_SPREAD + 0.001 for w in quiet), waits
    assert max(quiet) - min(quiet) > 0.1  # drawn, not one fixed period
