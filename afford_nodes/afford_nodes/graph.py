"""Who is in the ROS graph, looked up once per process and period.

Nodes composed in one process share its DDS participant and so one graph: the same
answer for every robot node of a container. Listing the graph's topics costs about 4 ms
with 50 robots, so 50 composed robots looking every 0.2 s would spend the whole of a
core on it; here the first node to ask in a period looks, and the others take its answer.
"""

from __future__ import annotations

import time

from sim_node import topics

_CAPABILITY_TYPE = "std_msgs/msg/Float32"
_looked: dict[int, tuple[object, float, frozenset[str]]] = {}  # id(context) -> (context, when, robots)


def publishing_robots(node, max_age_s: float) -> frozenset[str]:
    """Names of the robots whose capability topic has a publisher (the node's own too),
    as seen at most max_age_s ago by a node of the same process and context."""
    key, now = id(node.context), time.monotonic()
    seen = _looked.get(key)
    if seen is not None and seen[0] is node.context and now - seen[1] < max_age_s:
        return seen[2]
    robots = set()
    for topic, types in node.get_topic_names_and_types():
        name = topics.CAPABILITY.robot_of(topic)
        if name and _CAPABILITY_TYPE in types and node.count_publishers(topic) > 0:
            robots.add(name)
    _looked[key] = (node.context, now, frozenset(robots))
    return _looked[key][2]
