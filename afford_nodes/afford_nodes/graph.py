"""Who is in the ROS graph, looked up once per process and period.

Nodes composed in one process share its DDS participant and so one graph: the same
answer for every robot node of a container. Listing the graph's topics is costly in a
large team, so the first node to ask in a period looks, and the others take its answer.

While the answer does not change, the wait before the next look doubles, up to the
quiet period; a change brings it back to the short period. One process per robot makes N
processes list a graph of O(N^2) endpoints, which frequent looks make a large part of
a tick (docs/scale.md).
A teammate that comes or goes in a quiet graph is seen up to 1 + QUIET_SPREAD quiet
periods later.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass

from sim_node import topics
from sim_node.ros_io import count_publishers
from sim_node.world_kinds import KINDS

_CAPABILITY_TYPE = "std_msgs/msg/Float32"


@dataclass
class _Look:
    context: object
    when: float
    robots: frozenset[str]
    wait_s: float  # until the next look


_looked: dict[tuple, _Look] = {}  # by (id(context), the robots looked for)

# Containers started together would look in the same tick every quiet period; each
# quiet wait is drawn from [1, 1 + QUIET_SPREAD] quiet periods to spread their looks.
QUIET_SPREAD = 0.5
_spread = random.Random()


_FASTDDS_TRUE = ("TRUE", "true", "True", "1")  # what Fast DDS takes for ROS_SUPER_CLIENT


def discovery_server_warning(env, listed: bool = False) -> str | None:
    """Robots find teammates by listing the graph, unless `listed` (told their names). A
    Fast DDS discovery-server client is told only of the endpoints it matches, so it would
    hear a part of its team, silently (measured: 124 messages a tick at 30 robots against
    1,036); a super client is told of every endpoint. `env`: the process environment."""
    if not listed and env.get("ROS_DISCOVERY_SERVER") and env.get("ROS_SUPER_CLIENT", "") not in _FASTDDS_TRUE:
        return (
            "ROS_DISCOVERY_SERVER is set but ROS_SUPER_CLIENT is not TRUE: a discovery-server client sees "
            "only the endpoints it matches, and this robot finds its teammates in the graph, so it will "
            "hear only some of them; set ROS_SUPER_CLIENT=TRUE, or list them in the teammates parameter"
        )
    return None


def publishing_robots(
    node, period_s: float, quiet_period_s: float, among: frozenset[str] | None = None, now: float | None = None,
) -> frozenset[str]:  # fmt: skip
    """Names of the robots whose capability topic has a publisher (the node's own too),
    as seen by a node of the same process and context at most period_s / 2 ago, or up to
    quiet_period_s ago while the answer has not changed. `among`: only these robots,
    looked up by name (a discovery-server client knows only the endpoints it matches, so
    a node subscribes to their capability topics first); None: every robot in the graph.
    `now` (time.monotonic()'s): the same for every robot of a team hub's round, so that
    they all take the same answer (were the cached one to expire between two of them, one
    robot would take a teammate into its team a round later than the others; the
    simulator, which sees the hub subscribe, would start before it has)."""
    key = (id(node.context), among)
    now = time.monotonic() if now is None else now
    seen = _looked.get(key)
    if seen is not None and seen.context is not node.context:
        seen = None
    if seen is not None and now - seen.when < seen.wait_s:
        return seen.robots
    if among is not None:
        robots = {name for name in among if count_publishers(node, topics.CAPABILITY.path(name)) > 0}
    else:
        robots = set()
        for topic, types in node.get_topic_names_and_types():
            name = topics.CAPABILITY.robot_of(topic)
            if name and _CAPABILITY_TYPE in types and count_publishers(node, topic) > 0:
                robots.add(name)
    short = period_s / 2
    wait = min(max(short, quiet_period_s), 2 * seen.wait_s) if seen is not None and seen.robots == robots else short
    if wait >= quiet_period_s:  # quiet: a little later each time, so that processes do not look together
        wait = quiet_period_s * _spread.uniform(1.0, 1.0 + QUIET_SPREAD)
    _looked[key] = _Look(node.context, now, frozenset(robots), wait)
    return _looked[key].robots


_described: dict[int, tuple] = {}  # id(context) -> (context, topics, when looked)


def published_descriptions(node, since: float | None = None) -> tuple[frozenset[str], float]:
    """The world kinds' description topics (a grid's map) that have a publisher, and when
    that was looked up (time.monotonic()'s). `since`: an answer looked up at or after it
    will do. A team hub's round passes its start, so that one look serves all its robots;
    a robot about to act at tick 0 passes when its targets came, so that a container's
    robots take one look made since, not a look each."""
    seen = _described.get(id(node.context))
    if since is not None and seen is not None and seen[0] is node.context and seen[2] >= since:
        return seen[1], seen[2]
    found = frozenset(k.description_topic for k in KINDS.values() if k.description_topic and count_publishers(node, k.description_topic))
    _described[id(node.context)] = (node.context, found, time.monotonic())
    return found, _described[id(node.context)][2]
