"""The ears of a process's robot nodes: one subscription per topic, the teammates looked
for in the graph, and the decisions that fall due taken together (decisions.py).

A process hosting K robots of an N-robot team would otherwise hold K x 2N subscriptions
and take K x N poses a tick. The hub holds one per topic and hands each message to every
robot that asked for it, in the order they asked; a robot alone in its process has a hub
on its own node, a container's hub a node of its own (/afford/team_hub_<pid>).

A teammate's pose is read once and set into the team table that robots hearing alike
share (teammates.TeamTable; a robot with an injected link fault takes its own copy), and
readiness is asked once the burst of poses queued with it is in (`_settle`). The robots a
message makes ready decide together at the end of its fan-out; a decision for a tick older
than the newest that reached the process is not taken (newest_tick.py), so a process that
fell behind catches up. Teammates are looked for for all robots in one graph round, so the
simulator's start check, which counts a robot as listening once its process's hub
subscribes, holds for every robot of the process.
"""

from __future__ import annotations

import itertools
import os
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.time_source import TimeSource
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32

from sim_node import diagnostics, messages, ros_io, topics

from .decisions import decide, prepare
from .graph import published_descriptions, publishing_robots
from .newest_tick import NewestTick
from .shared_policies import SharedPolicies
from .teammates import TeamTable

_names = itertools.count()

SETTLE_S = 0.001  # a pose's readiness check waits this long: behind what is queued with it


class TeamHub:
    def __init__(self, node: Node | None = None, graph_period_s: float = 0.2):
        """`node`: the robot node it serves alone, or None for a container's hub, which
        makes a node of its own."""
        if node is None:
            node = _HubNode(f"{topics.HUB_PREFIX}{os.getpid()}_{next(_names)}", namespace=topics.HUB_NAMESPACE)
            node.hub = self
        self.node = node
        self._newest = NewestTick(self.node)  # what has come ahead of the executor's queue
        self.over = 0  # decisions not taken: they would have answered a tick that is over
        self.policies = SharedPolicies()  # one object per stateless policy and settings
        self._robots: list = []  # robot nodes, in the order they joined
        self._robot_of: dict[int, object] = {}  # id(brain) -> its robot node
        self._subscribed: dict[int, list] = {}  # id(robot) -> what unsubscribes its world topics
        self._mates: dict[int, dict[str, list]] = {}  # id(robot) -> teammate -> what unsubscribes it
        self._team_answer: dict[int, frozenset] = {}  # id(robot) -> the graph answer its team is from
        self._tables: dict[tuple, TeamTable] = {}  # the team tables its robots share, by how they hear
        self._poses: dict[tuple, _PoseTakers] = {}  # (topic, qos) -> the robots whose tables take its poses
        self._topics: dict[tuple, tuple[object, list]] = {}  # (topic, type, qos, raw) -> (subscription, callbacks)
        self._latched: dict[tuple, object] = {}  # latched topics: the last message, for robots that ask later
        self._fanning_out = 0  # fan-outs under way (a callback may subscribe, and a latched message fan out)
        self._acting: list = []  # robots the fan-out under way made ready to decide
        # its robots' reports (a policy that failed): one writer a process
        self.diagnostics = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.path(), ros_io.writer_qos(topics.DIAGNOSTICS))
        self._graph_timer = self.node.create_timer(graph_period_s, self.refresh, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._settle_alarm = ros_io.Alarm(self.node, SETTLE_S, self._settle)
        self._clock: TimeSource | None = None  # a container's one /clock reader, for its robots on sim time

    def team_table(self, hearing: tuple) -> TeamTable:
        """The team table of this process's robots that hear alike (`hearing`: the settings
        that change what a table holds: evidence, the teammates listed, pose QoS)."""
        if hearing not in self._tables:
            self._tables[hearing] = TeamTable()
        return self._tables[hearing]

    def join(self, robot) -> None:
        """A robot node of this process: its teammates are looked for with the others'."""
        self._robots.append(robot)
        self._robot_of[id(robot.brain)] = robot
        self._share_clock(robot)
        self.refresh()

    def _share_clock(self, robot) -> None:
        """A container's robot on sim time reads /clock through the hub's time source: one
        delivery a tick for the process instead of one a robot (its parameter still says
        use_sim_time; turning it off later takes its clock back to wall time)."""
        if robot is self.node or not robot.get_parameter("use_sim_time").value:
            return
        if self._clock is None:
            self._clock = TimeSource(node=self.node)
            self._clock.ros_time_is_active = True
        for sub in [s for s in robot.subscriptions if s.topic_name == "/clock"]:
            robot.destroy_subscription(sub)  # the one rclpy's time source made for this robot
        self._clock.attach_clock(robot.get_clock())

    def leave(self, robot) -> None:
        if robot in self._robots:
            self._robots.remove(robot)
        self._robot_of.pop(id(robot.brain), None)
        for unsubscribe in [*self._subscribed.pop(id(robot), []), *itertools.chain(*self._mates.pop(id(robot), {}).values())]:
            unsubscribe()
        robot.brain.forget_team()
        self._team_answer.pop(id(robot), None)

    def close(self) -> None:
        """Before its node goes."""
        if self.over:
            self.node.get_logger().info(f"{self.over} decisions not taken: they would have answered a tick that was over")
        self._newest.destroy()
        self.node.destroy_timer(self._graph_timer)
        self._settle_alarm.destroy(self.node)

    def say_failed(self, robot: str, tick: int, text: str) -> None:
        """Robot `robot`'s policy failed at `tick`: an ERROR status on /diagnostics."""
        self.diagnostics.publish(DiagnosticArray(status=[diagnostics.policy_failed(robot, tick, text)]))

    # ------------------------------------------------------------------ teammates

    def refresh(self) -> None:
        """Every robot's team from one graph round: the robots now publishing taken in,
        those gone let go of."""
        now = time.monotonic()  # one round: every robot takes the same graph answer
        for robot in tuple(self._robots):
            brain = robot.brain
            s = brain.settings
            looked = publishing_robots(self.node, s["graph_period_s"], s["graph_quiet_period_s"], brain.roster, now)
            if looked is not self._team_answer.get(id(robot)):  # (the answer kept from the last round changes nothing)
                self._team_answer[id(robot)] = looked
                joined, left = brain.meet(looked)
                mates = self._mates.setdefault(id(robot), {})
                for name in joined:
                    hear = [self._hear_mate_pose(robot, name)]
                    if brain.roster is None:
                        hear.append(self.subscribe_capability(robot, name))
                    mates[name] = hear
                for name in left:
                    for unsubscribe in mates.pop(name, []):
                        unsubscribe()
            brain.descriptions_looked_up(*published_descriptions(self.node, since=now))

    def subscribe_capability(self, robot, name: str):
        """Robot node `robot` hears teammate `name`'s capability; returns what unsubscribes it."""
        topic = topics.CAPABILITY.path(name)
        take = lambda msg: robot.brain.hear_mate_capability(name, messages.read_capability(msg))
        return self._subscribe(Float32, topic, robot.heard(topic, take), ros_io.reader_qos(topics.CAPABILITY))

    def _hear_mate_pose(self, robot, name: str):
        qos = ros_io.reader_qos(topics.pose_topic(robot.brain.settings["pose_reliability"]))
        if robot.brain.radio.active:  # its own copy of each pose, through its brain's radio
            topic = topics.POSE.path(name)
            take = lambda data: robot.brain.hear_mate_pose(name, *ros_io.read_raw_pose_once(data))
            return self._subscribe(PoseStamped, topic, robot.heard(topic, take), qos, raw=True)
        key = (topics.POSE.path(name), _qos_key(qos))
        takers = self._poses.get(key)
        if takers is None:
            takers = self._poses[key] = _PoseTakers(name, key[0], self._settle_soon)
            takers.unsubscribe = self._subscribe(PoseStamped, key[0], takers, qos, raw=True)
        takers.join(robot)

        def stop():
            takers.leave(robot)
            if not takers.robots and self._poses.get(key) is takers:
                del self._poses[key]
                takers.unsubscribe()

        return stop

    # ------------------------------------------------------------------ topics

    def subscribe(self, robot, msg_type, topic: str, callback, qos, raw: bool = False) -> None:
        """Have callback(msg) called for every message on `topic` for robot node `robot`
        (until it leaves)."""
        self._subscribed.setdefault(id(robot), []).append(self._subscribe(msg_type, topic, callback, qos, raw))

    def _subscribe(self, msg_type, topic: str, callback, qos, raw: bool = False):
        key = (topic, msg_type, _qos_key(qos), raw)
        if key not in self._topics:
            latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
            # the robots' targets clouds are what the newest tick is weighed against
            heard = self._newest.heard if (topic, msg_type, raw) == (topics.TARGETS.path(), PointCloud2, False) else None
            sub = self.node.create_subscription(msg_type, topic, lambda msg: self._fan_out(key, msg, latched, heard), qos, raw=raw)
            self._topics[key] = (sub, [])
        callbacks = self._topics[key][1]
        callbacks.append(callback)
        if key in self._latched:  # what a subscription of its own would have been sent on joining
            callback(self._latched[key])

        def unsubscribe():
            if callback in callbacks:
                callbacks.remove(callback)
            if not callbacks and self._topics.get(key, (None, None))[1] is callbacks:  # not a newer one's
                self.node.destroy_subscription(self._topics.pop(key)[0])
                self._latched.pop(key, None)

        return unsubscribe

    def _fan_out(self, key: tuple, msg, latched: bool, heard=None) -> None:
        if latched:
            self._latched[key] = msg
        if heard is not None:
            heard(msg)
        callbacks = tuple(self._topics[key][1]) if key in self._topics else ()  # one may unsubscribe on the way
        self._together(lambda: [callback(msg) for callback in callbacks])

    # ------------------------------------------------------------------ deciding

    def _settle_soon(self) -> None:
        if len(self._robots) == 1:
            self._settle()  # (one robot: nothing to gather)
        else:
            self._settle_alarm.start()

    def _settle(self) -> None:
        """The robots whose teammates' poses came: those it makes ready decide together. The
        events executor queues a timer's callback behind the messages that came before it
        fired, so one check follows a burst of poses, not each of them."""
        self._settle_alarm.stop()
        self._together(lambda: [robot.try_act() for robot in tuple(self._robots)])

    def due(self, robot) -> None:
        """Robot node `robot` is ready to decide: at the end of the fan-out under way, with
        the others it makes ready; at once outside one."""
        self._acting.append(robot)
        if not self._fanning_out:
            self._decide_due()

    def _together(self, deliver) -> None:
        """deliver(); the robots it made ready decide at its end, together, or with those
        the readiness check under way makes ready (the last pose of a tick is a teammate's
        to all but its own robot, which it makes ready at once)."""
        self._fanning_out += 1
        try:
            deliver()
        finally:
            self._fanning_out -= 1
        if not self._fanning_out and self._acting and not self._settle_alarm.running:
            self._decide_due()

    def _decide_due(self) -> None:
        acting, self._acting = [r for r in self._acting if r in self._robots], []  # not one that left
        self._newest.poll()
        pending, over = prepare([r.brain for r in acting], self._newest.over)
        self.over += over
        plain = []
        for p in pending:
            robot = self._robot_of[id(p.brain)]
            link = robot.links.of(p.brain.policy)
            exchange = None if link is None else p.brain.start_exchange(p, link.talking())
            if exchange is None:
                plain.append(p)
            else:  # a policy that talks: it answers once the exchange is over
                link.run(p.tick, exchange, lambda p=p, robot=robot: [robot.answer(a) for a in decide([p])])
        for answer in decide(plain):
            self._robot_of[id(answer.brain)].answer(answer)


class _PoseTakers:
    """The subscription callback of one teammate's pose topic for the robots whose team
    tables take it straight in."""

    def __init__(self, name: str, topic: str, settle_soon):
        self.name, self.topic, self._settle_soon = name, topic, settle_soon
        self.robots: list = []
        self._tables: tuple = ()  # their brains' team tables, each once
        self.unsubscribe = None

    def join(self, robot) -> None:
        self.robots.append(robot)
        self._tables_of_robots()

    def leave(self, robot) -> None:
        if robot in self.robots:
            self.robots.remove(robot)
        self._tables_of_robots()

    def _tables_of_robots(self) -> None:
        self._tables = tuple({id(r.brain.model.table): r.brain.model.table for r in self.robots}.values())

    def __call__(self, data: bytes) -> None:
        try:
            tick, x, y = ros_io.read_raw_pose_once(data)
        except messages.MessageError as exc:
            for robot in self.robots:
                robot.dropped(self.topic, str(exc))
            return
        name = self.name
        for table in self._tables:
            table.set_pose(name, tick, x, y)
        self._settle_soon()


class _HubNode(Node):
    """A container's hub node; the hub is closed before it goes."""

    hub: TeamHub | None = None

    def destroy_node(self) -> None:
        hub, self.hub = self.hub, None
        if hub is not None:
            hub.close()
        super().destroy_node()


def _qos_key(qos) -> tuple:
    return (qos.history, qos.depth, qos.reliability, qos.durability)
