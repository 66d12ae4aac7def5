"""One subscription per teammate topic for all the robot nodes of a process.

Each robot hears every teammate, so a process that hosts K robots of an N-robot team
would hold K x 2N subscriptions and take K x N pose messages a tick (2,500 at 50
robots in one process: most of a core). A component container of robot nodes shares
them instead: the hub holds one subscription per teammate topic (on its own node,
/afford/team_hub_<pid>) and hands each message to every robot node of the process that
asked for the topic, in the order they asked. The robots still hear only what the
contract gives them: their teammates' pose and capability topics.

Its robots hear their own pose and the targets through it too, so every message of a tick
comes into the process once. A teammate's pose (for robots with no injected link fault)
is read once and set straight into the team table those robots share (`team_table`:
teammates.TeamTable, one for the robots that hear alike), and whether that makes robots
ready is asked once the messages queued with it are in (`take_poses`, `_settle`): a
container of K robots in an N-robot team took K x N poses a tick, each through a chain
of callbacks and its own readiness check (2,500 at 100 robots). The decisions a message
brings due (in lockstep, the last pose of a tick completes most robots' views at once)
are taken together at the end of its fan-out or of that check: their own-motion
evidence weighed in one batch (dead_reckoning.weigh), the motion of those that answer
from a predicted pose predicted in one batch
(dead_reckoning.reckon_together), then, for the robots whose policies allow it, their
views built and decided in one batch (Policy.stateless; batched_decisions.py): the same
actions, a fraction of the small-tensor overhead. Elsewhere (a wait that ran out) a robot
decides alone, at once. A decision that would answer a tick older than the newest one that
has reached the process is not taken (newest_tick.py): a process that fell behind catches
up instead of answering every tick that is over.

The hub also looks for teammates for all its robots at once (one graph look, then every
robot's refresh in the same callback), so when the hub subscribes to a teammate every
robot of the process has taken it into its team: the simulator's start check, which
counts a robot as listening to its teammates when the hub of its process (the same DDS
participant) subscribes to them, then holds for each of its robots, and a lockstep
episode starts with every robot knowing the whole team, as with a node per process.
"""

from __future__ import annotations

import itertools
import os
import time

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2

from sim_node import messages, ros_io, topics

from .batched_decisions import Decision, decide_together
from .dead_reckoning import reckon_together, weigh
from .newest_tick import NewestTick
from .shared_policies import SharedPolicies
from .teammates import TeamTable

_names = itertools.count()

SETTLE_S = 0.001  # a pose's readiness check waits this long: behind what is queued with it


class TeamHub:
    def __init__(self, context=None, graph_period_s: float = 0.2):
        from rclpy.clock import Clock, ClockType

        name = f"{topics.HUB_PREFIX}{os.getpid()}_{next(_names)}"
        self.node = _HubNode(name, namespace=topics.HUB_NAMESPACE, context=context)
        self._newest = NewestTick(self.node)  # what has come ahead of the executor's queue
        self.node.before_destroy += [self._say_over, self._newest.destroy]
        self.over = 0  # decisions not taken: they would have answered a tick that is over
        self._robots: list = []  # robot nodes, in the order they joined
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.node.create_timer(graph_period_s, self.refresh, clock=steady)
        self._poses: dict[tuple, _PoseTakers] = {}  # (topic, qos) -> the robots whose models take its poses
        self._settle_timer = self.node.create_timer(SETTLE_S, self._settle, clock=steady, autostart=False)
        self._settling = False  # the settle timer runs
        self._topics: dict[tuple, tuple[object, list]] = {}  # (topic, type, qos, raw) -> (subscription, callbacks)
        self._latched: dict[tuple, object] = {}  # latched topics: the last message, for robots that ask later
        self._fanning_out = 0  # fan-outs under way (a callback may subscribe, and a latched message fan out)
        self._acting: list[tuple] = []  # (robot, tick): robots the fan-out under way made ready to act
        self._due: list[Decision] = []  # their decisions, to take together
        self._on_sim_time: set = set()  # robot nodes whose clocks the hub's /clock sets
        self._clock_sub = None
        self._tables: dict[tuple, TeamTable] = {}  # the team tables its robots share, by how they hear
        self.policies = SharedPolicies()  # one object per stateless policy and settings

    def team_table(self, hearing: tuple) -> TeamTable:
        """The team table of this process's robots that take teammates' poses through the
        hub (no injected link fault) and hear alike (`hearing`: the settings that change
        what a table holds: whether evidence lowers beliefs, the teammates listed)."""
        if hearing not in self._tables:
            self._tables[hearing] = TeamTable()
        return self._tables[hearing]

    def _say_over(self) -> None:
        if self.over:
            self.node.get_logger().info(f"{self.over} decisions not taken: they would have answered a tick that was over")

    def join(self, robot) -> None:
        """A robot node of this process: its teammates are looked for with the others', and
        on sim time its clock is set from the hub's /clock subscription."""
        self._robots.append(robot)
        self._take_clock(robot)

    def leave(self, robot) -> None:
        if robot in self._robots:
            self._robots.remove(robot)
        self._on_sim_time.discard(robot)

    def _take_clock(self, robot) -> None:
        """Each robot node on sim time (use_sim_time, as the launcher sets it) subscribed to
        /clock for its own clock: in a container of 25, every tick's clock came in 25 times,
        and at 100 robots the simulator's /clock writer had 100 readers. Its own time source's
        subscription goes (rclpy's, `Node._time_source`: no public handle), its clock stays
        on ROS time and is set from the hub's one subscription, as that time source would."""
        source = robot._time_source
        if not source.ros_time_is_active:
            return
        source.detach_node()  # (its parameter callback stays: use_sim_time set later still turns the clock)
        self._on_sim_time.add(robot)
        if self._clock_sub is None:
            qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # the time source's own
            self._clock_sub = self.node.create_subscription(ClockMsg, topics.CLOCK.path(), self._on_clock, qos)

    def _on_clock(self, msg) -> None:
        now = Time.from_msg(msg.clock)
        for robot in self._on_sim_time:
            robot.get_clock().set_ros_time_override(now)

    def refresh(self) -> None:
        now = time.monotonic()  # one round: every robot takes the same graph answer
        for robot in tuple(self._robots):
            robot.refresh_team(now)

    def subscribe(self, msg_type, topic: str, callback, qos, raw: bool = False):
        """Have callback(msg) called for every message on `topic`; returns the function
        that stops it (the subscription goes when its last user does)."""
        key = (topic, msg_type, _qos_key(qos), raw)
        if key not in self._topics:
            callbacks: list = []
            latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
            # the robots' targets clouds are what the newest tick is weighed against
            heard = self._newest.heard if (topic, msg_type, raw) == (topics.TARGETS.path(), PointCloud2, False) else None
            sub = self.node.create_subscription(msg_type, topic, lambda msg: self._fan_out(key, msg, latched, heard), qos, raw=raw)
            self._topics[key] = (sub, callbacks)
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

    def take_poses(self, robot, name: str, qos):
        """Teammate `name`'s poses into robot.model's team table (teammates.TeamTable), read
        once and set once into each table for all robots of the process that take them
        (their models share the table of team_table()); `robot` is asked whether it is
        ready (robot.recheck()) once the messages queued with a pose are in (_settle). For
        a robot with no injected link fault (the radio would delay or drop each robot's
        copy on its own). Returns the function that stops it."""
        key = (topics.POSE.path(name), _qos_key(qos))
        takers = self._poses.get(key)
        if takers is None:
            takers = self._poses[key] = _PoseTakers(name, key[0], self._settle_soon)
            takers.unsubscribe = self.subscribe(PoseStamped, key[0], takers, qos, raw=True)
        takers.join(robot)

        def stop():
            takers.leave(robot)
            if not takers.robots and self._poses.get(key) is takers:
                del self._poses[key]
                takers.unsubscribe()

        return stop

    def _settle_soon(self) -> None:
        if not self._settling:  # (a flag: the timer's own check costs more, on every message)
            self._settling = True
            self._settle_timer.reset()

    def _settle(self) -> None:
        """The robots whose teammates' poses came: those it makes ready act together. The
        events executor queues a timer's callback behind the messages that came before it
        fired, so one check follows a burst of poses, not each of them."""
        self._settle_timer.cancel()
        self._settling = False
        self._together(lambda: [robot.recheck() for robot in tuple(self._robots)])

    def act(self, robot, tick: int) -> None:
        """Robot node `robot` is ready to act at `tick`: at the end of the fan-out under way,
        with the others it makes ready; at once outside one."""
        self._acting.append((robot, tick))
        if not self._fanning_out:
            self._act_due()

    def decide(self, robot, tick: int, heard) -> None:
        """Robot node `robot` (of a stateless policy), acting in _act_due, is to
        answer `tick` from what it heard (view.Heard): taken with the others once all have
        acted."""
        self._due.append(Decision(robot, tick, heard))

    def _fan_out(self, key: tuple, msg, latched: bool, heard=None) -> None:
        if latched:
            self._latched[key] = msg
        if heard is not None:
            heard(msg)
        callbacks = tuple(self._topics[key][1]) if key in self._topics else ()  # one may unsubscribe on the way
        self._together(lambda: [callback(msg) for callback in callbacks])

    def _together(self, deliver) -> None:
        """deliver(); the robots it made ready act at its end, together (a delivery may
        subscribe, and a latched message then fan out within it), or with those the
        readiness check under way makes ready: the last pose of a tick is a teammate's to
        all but its own robot, which it makes ready at once (a batch of one a tick, in
        the container of the robot the simulator publishes last)."""
        self._fanning_out += 1
        try:
            deliver()
        finally:
            self._fanning_out -= 1
        if not self._fanning_out and self._acting and not self._settling:
            self._act_due()

    def _act_due(self) -> None:
        # not one that left; a robot ready for two ticks (its executor behind) acts once, on
        # what it has now: the newer tick
        present = list({id(r): (r, t) for r, t in self._acting if r in self._robots}.values())
        self._acting = []
        self._newest.poll()
        acting = [(r, t) for r, t in present if not r.answers_a_tick_over(self._newest)]
        self.over += len(present) - len(acting)
        weigh([r.motion for r, _ in acting])
        asked = [(r, r.reckoning()) for r, _ in acting]
        asked = [(r, q) for r, q in asked if q is not None]  # robots behind: they predict together
        reckoned = dict(zip((id(r) for r, _ in asked), reckon_together([(r.motion, *q) for r, q in asked])))
        for robot, tick in acting:
            robot.act(tick, reckoned.pop(id(robot), None))  # a decision that can be taken together joins _due
        due, self._due = self._due, []
        decide_together(due)


class _PoseTakers:
    """The subscription callback of one teammate's pose topic for the robots that take it
    straight into their models (TeamHub.take_poses)."""

    def __init__(self, name: str, topic: str, settle_soon):
        self.name, self.topic, self._settle_soon = name, topic, settle_soon
        self.robots: list = []
        self._tables: tuple = ()  # their models' team tables, each once
        self.unsubscribe = None

    def join(self, robot) -> None:
        self.robots.append(robot)
        self._tables_of_robots()

    def leave(self, robot) -> None:
        if robot in self.robots:
            self.robots.remove(robot)
        self._tables_of_robots()

    def _tables_of_robots(self) -> None:
        self._tables = tuple({id(r.model.table): r.model.table for r in self.robots}.values())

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
    """The hub's node; what its readers outside the executor need done before it goes."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.before_destroy: list = []

    def destroy_node(self) -> None:
        for destroy in self.before_destroy:
            destroy()
        super().destroy_node()


def _qos_key(qos) -> tuple:
    return (qos.history, qos.depth, qos.reliability, qos.durability)
