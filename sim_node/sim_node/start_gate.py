"""When the simulator may start tick 0, from what the DDS graph says (no ROS here: the
simulator node hands in a Graph that answers from rclpy's).

Before tick 0 the simulator waits up to `start_timeout_s` for the whole team, saying whom
it waits for; then it starts with whoever is there. A robot is there when the contract's
minimum holds: a node publishes its cmd_vel and subscribes to its own pose and to
/world/targets (through its node, or its process's team hub: the same DDS participant).
A robot node that listens to teammates (subscribes to any teammate's pose or capability)
must listen to all of them first, so that it knows the whole team at tick 0 (what makes
a lockstep episode deterministic); one that needs no teammates, like a greedy robot
written from the contract alone, is waited for beyond the minimum only LISTEN_GRACE_S (a
robot node that has not looked for its teammates yet hears none either). Nodes named in
`await_subscribers` (a recorder, a user's node, the launcher's tick watch) must subscribe
to /clock, /world/targets and every pose first; if one never does, the run fails.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from . import topics

LISTEN_GRACE_S = 1.0  # how long a robot node that hears no teammate may take to start hearing them
WAIT_REPORT_S = 5.0  # how often to say whom the start still waits for
_HEARS_NONE = "-"


class Endpoint(NamedTuple):
    node: str
    namespace: str  # "" or "_NODE_NAMESPACE_UNKNOWN_" until the node is discovered
    gid: bytes  # the endpoint's 16-byte GID

    @property
    def participant(self) -> bytes:
        """Its DDS participant (Fast DDS: one a process and context): the GUID prefix."""
        return self.gid[:12]

    @property
    def known(self) -> bool:
        return self.namespace.startswith("/")


class Graph(Protocol):
    def publishers(self, topic: str) -> list[Endpoint]: ...
    def subscribers(self, topic: str) -> list[Endpoint]: ...
    def subscriptions_of(self, node: str, namespace: str) -> set[str] | None:
        """The topics a node subscribes to; None while it is not in the graph cache yet."""


class StartGate:
    def __init__(self, names: list[str], late=(), await_subscribers=(), timeout_s: float = 60.0):
        self.names, self.late, self.awaited = list(names), set(late), set(await_subscribers)
        self.timeout_s = timeout_s
        self.error: str | None = None  # why it will not start
        self._since: float | None = None  # since when it has waited
        self._reported: float | None = None
        self._quiet_since: float | None = None  # since when only robots hearing no teammate are missing

    def check(self, graph: Graph, now: float) -> tuple[bool, str | None]:
        """(start now, a line to say). A node awaited that never came sets `error`."""
        self._since = now if self._since is None else self._since
        self._reported = self._since if self._reported is None else self._reported
        robots, nodes = self.missing(graph, now)
        waited = now - self._since
        if robots or nodes:
            if waited < self.timeout_s:
                if now - self._reported >= WAIT_REPORT_S:
                    self._reported = now
                    return False, f"waiting {waited:.0f} s for: {', '.join(robots + nodes)}"
                return False, None
            if nodes:
                self.error = f"{', '.join(nodes)}: still missing after start_timeout_s = {self.timeout_s:g} s; not starting"
                return False, None
            return True, f"team incomplete after {waited:.0f} s ({', '.join(robots)}); starting with whoever is there"
        return True, None

    def missing(self, graph: Graph, now: float) -> tuple[list[str], list[str]]:
        """What the start still waits for: (robots, awaited nodes), each with the reason.
        About 3 graph queries per robot, so that a team of 100 checks cheaply."""
        robots, nodes, quiet = [], [], []
        hear_targets = _nodes(graph.subscribers(topics.TARGETS.path()))
        hubs: dict[str, set[bytes]] = {}  # topic -> participants whose team hub subscribes to it

        def hub_participants(topic):
            if topic not in hubs:
                hubs[topic] = {e.participant for e in graph.subscribers(topic) if _is_hub(e)}
            return hubs[topic]

        for n in self.names:
            if n in self.late:
                continue
            infos = graph.publishers(topics.CMD_VEL.path(n))
            commanders = _nodes(infos)
            if not commanders:
                robots.append(f"{n} (no cmd_vel publisher)")
                continue
            process_of = {(e.node, e.namespace): e.participant for e in infos}
            hear_pose = _nodes(graph.subscribers(topics.POSE.path(n)))

            def hears(node, topic, subscribers, process_of=process_of):  # through its node or its process's team hub
                return node in subscribers or process_of.get(node) in hub_participants(topic)

            ready = {
                c for c in commanders
                if hears(c, topics.POSE.path(n), hear_pose) and hears(c, topics.TARGETS.path(), hear_targets)
            }  # fmt: skip
            if not ready:
                robots.append(f"{n} (its node does not subscribe to {topics.POSE.path(n)} and {topics.TARGETS.path()} yet)")
                continue
            lacking = self._teammates_unheard(graph, n, ready, {process_of[c] for c in ready}, hub_participants)
            if lacking is _HEARS_NONE:
                quiet.append(n)
            elif lacking:
                robots.append(f"{n} (listens to teammates, not yet to {lacking})")
        # A node that hears no teammate may need none (a robot from the contract alone), or
        # not have looked yet: give it LISTEN_GRACE_S once all else is there.
        if quiet and not robots:
            self._quiet_since = self._quiet_since or now
            if now - self._quiet_since < LISTEN_GRACE_S:
                robots += [f"{n} (hears no teammate yet)" for n in quiet]
        else:
            self._quiet_since = None
        if self.awaited:
            for topic in (topics.CLOCK.path(), topics.TARGETS.path(), *(topics.POSE.path(n) for n in self.names)):
                subs = {e.node for e in graph.subscribers(topic)}
                nodes += [f"node {node} (not subscribed to {topic})" for node in sorted(self.awaited - subs)]
                if nodes:
                    break
        return robots, nodes

    def _teammates_unheard(self, graph: Graph, robot: str, its_nodes, processes, hub_participants) -> str | None:
        """A teammate topic the robot does not hear although it hears some (None: it hears
        them all or has none; _HEARS_NONE: it hears none of them). It hears a topic its
        node subscribes to, or the team hub of its process subscribes to."""
        mates = {t.path(m) for m in self.names if m != robot and m not in self.late for t in (topics.POSE, topics.CAPABILITY)}
        heard = set()
        for name, namespace in its_nodes:
            subscribed = graph.subscriptions_of(name, namespace)
            if subscribed is None:
                return "its own topics (not discovered yet)"
            heard |= subscribed & mates
        if not heard and mates:
            heard = {t for t in mates if processes & hub_participants(t)}
        if not heard and mates:
            return _HEARS_NONE
        if heard != mates:
            return sorted(mates - heard)[0]
        return None


def _nodes(endpoints: list[Endpoint]) -> set[tuple[str, str]]:
    """(name, namespace) of the endpoints' nodes, leaving out those whose node is not known
    yet (an endpoint can be discovered before its node's name)."""
    return {(e.node, e.namespace) for e in endpoints if e.known}


def _is_hub(e: Endpoint) -> bool:
    return e.namespace == topics.HUB_NAMESPACE and e.node.startswith(topics.HUB_PREFIX)
