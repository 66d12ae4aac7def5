"""The ROS topic contract as one table: name (or pattern), type, writer and reader QoS,
who publishes. The simulator, robot nodes, recorder, replayer, renders and counterfactual
replay take names, types and QoS from here; README's topic table is this table rendered
(`python -m sim_node.topics` prints it, a test holds the two together).

QoS is plain data here (no rclpy): sim_node.ros_io turns a QoS into an rclpy profile.
Readers of the latched topics keep 10 samples although writers keep 1: a keyless topic's
reader history is shared by all its writers, so with depth 1 a stray publisher's message
arriving just after the simulator's (or a teammate's) would overwrite it before it is
taken. Late joiners still get only the last latched sample, all a depth-1 writer keeps.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

ROBOT = "{robot}"  # the robot name in a per-robot topic pattern
_NAME_TOKEN = r"[A-Za-z][A-Za-z0-9_]*"


@functools.cache
def _robot_pattern(pattern: str) -> re.Pattern:
    head, _, tail = pattern.partition(ROBOT)
    return re.compile(re.escape(head) + f"({_NAME_TOKEN})" + re.escape(tail))


@dataclass(frozen=True)
class QoS:
    depth: int
    reliable: bool = True
    latched: bool = False  # transient_local durability

    def text(self) -> str:
        parts = ["reliable" if self.reliable else "best_effort"]
        if self.latched:
            parts.append("transient_local")
        return ", ".join(parts + [f"depth {self.depth}"])


@functools.cache
def _instance(pattern: str, robot: str) -> str:
    """A per-robot topic's name for one robot, formed once (a robot node asks for each
    teammate's on every message it gets: thousands a tick in a 50-robot container)."""
    return pattern.replace(ROBOT, robot.strip("/"))


@dataclass(frozen=True)
class Topic:
    name: str  # "/clock", or a per-robot pattern "/{robot}/pose"
    type: str  # "rosgraph_msgs/msg/Clock"
    writer: QoS
    publisher: str  # who publishes it, as the README says
    doc: str = ""  # what follows the type in the README's table
    reader: QoS | None = None  # None: the writer's
    world: str | None = None  # only in this world kind ("grid"); None: every world
    talking_only: bool = False  # only teams with a policy that talks (CBBA) have it

    @property
    def reader_qos(self) -> QoS:
        return self.reader or self.writer

    @property
    def per_robot(self) -> bool:
        return ROBOT in self.name

    def path(self, robot: str | None = None) -> str:
        if self.per_robot:
            if not robot:
                raise ValueError(f"{self.name} needs a robot name")
            return _instance(self.name, robot)
        return self.name

    def robot_of(self, name: str) -> str | None:
        """The robot whose instance of this per-robot topic `name` is, or None."""
        if not self.per_robot:
            return None
        m = _robot_pattern(self.name).fullmatch(name)
        return m.group(1) if m else None

    def short_type(self) -> str:
        pkg, _, name = self.type.split("/")
        return f"{pkg}/{name}"

    def qos_text(self) -> str:
        text = self.writer.text()
        if self.reader is not None and self.reader != self.writer:
            text += f" (readers depth {self.reader.depth})"
        return text

    def readme_row(self) -> str:
        shown = self.name.replace(ROBOT, "<r>")
        return f"| `{shown}` | {self.short_type()}{self.doc} | {self.publisher} | {self.qos_text()} |"


_LATCHED = QoS(1, latched=True)
_LATCHED_READER = QoS(10, latched=True)

CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", QoS(1), "sim")
TARGETS = Topic(
    "/world/targets", "sensor_msgs/msg/PointCloud2", _LATCHED, "sim",
    ", float32 fields `x y z requirement visited visited_by` (visited 0/1, visited_by robot index or -1),"
    " frame `world`, stamped with the tick",
    reader=_LATCHED_READER,
)  # fmt: skip
POSE = Topic(
    "/{robot}/pose", "geometry_msgs/msg/PoseStamped", QoS(10), "sim", ", frame `world`, stamped with the tick"
)
CAPABILITY = Topic("/{robot}/capability", "std_msgs/msg/Float32", _LATCHED, "the robot node", reader=_LATCHED_READER)
CMD_VEL = Topic(
    "/{robot}/cmd_vel", "geometry_msgs/msg/TwistStamped", QoS(10), "robot",
    ", `linear.x`, `linear.y` in [-1, 1], stamped with the tick it answers",
)  # fmt: skip
AFFORDANCE = Topic("/{robot}/affordance", "std_msgs/msg/Float32MultiArray", QoS(10), "robot", ", one value per target")
DIAGNOSTICS = Topic(
    "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", QoS(10), "sim, robot nodes",
    ", status `afford/episode`: targets done, steps, makespan, credit and missed deadlines per robot, visits (JSON);"
    " a robot's `afford/policy` (ERROR): its policy raised, and what it fell back to",
)  # fmt: skip
MARKERS = Topic("/viz/markers", "visualization_msgs/msg/MarkerArray", QoS(1), "sim", " (RViz / Foxglove)")
MAP = Topic(
    "/world/map", "nav_msgs/msg/OccupancyGrid", _LATCHED, "sim",
    " (grid worlds): frame `world`, resolution 1, origin (-0.5, -0.5), row y = grid row y (y points down the map,"
    " as in MovingAI), 100 blocked, 0 free",
    reader=_LATCHED_READER, world="grid",
)  # fmt: skip
# The exchange of policies that talk (sim_node knows no policy: the name is CBBA's, the
# QoS every exchange's, see afford_nodes.exchange_link).
EXCHANGE_QOS = QoS(100)
BIDS = Topic(
    "/cbba/bids", "std_msgs/msg/String", EXCHANGE_QOS, "CBBA robot nodes only",
    ", one JSON object per CBBA agent and round: `robot`, `tick`, `round`, `agents`, `tasks`, `y` (bids),"
    ' `z` (winner names, "" for none), `s` (timestamps), `changed`',
    talking_only=True,
)  # fmt: skip
EXCHANGE_TYPE = BIDS.type

CONTRACT: tuple[Topic, ...] = (CLOCK, TARGETS, POSE, CAPABILITY, CMD_VEL, AFFORDANCE, DIAGNOSTICS, MARKERS, MAP, BIDS)


RELIABILITY = ("reliable", "best_effort")

# The node through which the robot nodes of one process (a container) hear their teammates
# (afford_nodes.team_hub): /afford/team_hub_<pid>_<k>.
HUB_NAMESPACE, HUB_PREFIX = "/afford", "team_hub_"


def pose_topic(reliability: str = "reliable") -> Topic:
    """/<r>/pose with the chosen reliability (`links: {pose: best_effort}` in a team YAML):
    best-effort suits a radio link, where a late pose is worth nothing and the next one
    supersedes it; readers then read best-effort too (a reliable reader would not match)."""
    if reliability not in RELIABILITY:
        raise ValueError(f"pose reliability: expected reliable or best_effort, got {reliability!r}")
    if reliability == "reliable":
        return POSE
    best = QoS(POSE.writer.depth, reliable=False)
    return Topic(POSE.name, POSE.type, best, POSE.publisher, POSE.doc, reader=best)


def team_topics(robots: list[str], world: str = "continuous") -> dict[str, Topic]:
    """Every contract topic a team of `robots` in `world` has from its start, by name
    (exchange topics are not here: their robots create them when they first talk)."""
    out: dict[str, Topic] = {}
    for t in CONTRACT:
        if t.talking_only or (t.world is not None and t.world != world):
            continue
        for name in robots if t.per_robot else [None]:
            out[t.path(name)] = t
    return out


def find(name: str) -> Topic | None:
    """The contract entry of a concrete topic name, if it has one."""
    for t in CONTRACT:
        if t.name == name or t.robot_of(name) is not None:
            return t
    return None


def robots_in(names) -> list[str]:
    """Robot names that have a `capability` topic among these topic names."""
    return sorted({r for r in (CAPABILITY.robot_of(n) for n in names) if r})


def readme_table() -> str:
    head = "| topic | type | publisher | QoS |\n|---|---|---|---|"
    return "\n".join([head, *(t.readme_row() for t in CONTRACT)])


if __name__ == "__main__":
    print(readme_table())
